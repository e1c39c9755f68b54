"""Train and evaluate memory ablations; print a table in the paper's format (Tables 2-5).

    python scripts/ablate.py configs/ablation/buffer_*.yaml --steps 300
    python scripts/ablate.py configs/ablation/k*.yaml --steps 300 --out runs/ablation_k \
        --set data.synthetic.eval_frames=20 train.batch_size=1
    python scripts/ablate.py configs/ablation/buffer_{none,ppm}.yaml --steps 200 --seeds 3 \
        --data-config configs/data/synthetic_memory.yaml --out runs/ablation_seeded

Each ablation file is a 1-3 key delta under ``model.memory``. For every file the config is
``--base`` (a training preset) <- the ablation <- ``--eval-config`` <- ``--data-config`` <-
``--set`` overrides; it is trained with :func:`ppmstereo.training.run_training` into
``<out>/<ablation name>`` (re-running resumes, and a finished run is not retrained), then
evaluated with :func:`ppmstereo.evaluation.evaluator.run_evaluation` on its
``checkpoints/last.pt``. Parameter count and inference time per frame are measured on a random
clip with the evaluation protocol (windowed inference, ``eval.iters``). The markdown table and a
JSON of all rows go to ``<out>/ablation.md`` and ``<out>/ablation.json``; every run keeps its own
directory.

``--seed S`` with ``--seeds N`` trains seed S alone, as the full run would (``tools/gpu_probe.py``
runs the seeds as parallel processes this way and combines them).

``--seeds N`` (N > 1) trains every config N times, with ``train.seed`` = 0 .. N-1 (model
initialisation and data order), into ``<out>/<ablation name>_seed<s>``, and reports mean ± std
(sample standard deviation over the seeds) per config. It also reports the EPE on the frames the
synthetic data degraded on purpose, α of each scale at the end of training, and, against
``--reference`` (default ``buffer_none``), whether each config's mean is lower on TEPE and on the
degraded-frame EPE by more than twice the larger of the two configs' seed standard deviations,
and per seed the paired difference with a 95 % Student-t interval. On the dropout probe it adds
the dropped frames' EPE and TEPE, the clean frames' EPE and their difference (``drop. − clean``).
Time per frame is measured once per config (seed 0). ``--combine DIR ...`` trains nothing and
makes one seeded table (and criterion) from the ``ablation.json`` of earlier ``--out`` dirs, e.g.
of configs split over two processes that ran side by side; with ``--reevaluate`` it first scores
every run's checkpoint again with the current evaluator.

Columns follow the paper's Sintel tables: δ3px (% of pixels with EPE > 3), TEPE, δt1px and
δt3px (% of temporal errors > 1 / 3 px), plus EPE so that TEPE is never read alone, and the
TEPE of an all-zero prediction as a reference row (docs/protocol.md).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from omegaconf import DictConfig, OmegaConf

from ppmstereo.config import load_config
from ppmstereo.runtime import resolve_device

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BASE = REPO / "configs" / "train" / "synthetic.yaml"
DEFAULT_EVAL = REPO / "configs" / "eval" / "synthetic_protocol.yaml"  # the paper's 20-frame windows

# (column, metric key, format) in the paper's order; EPE added as the guard against TEPE alone.
METRIC_COLUMNS = (
    ("δ3px", "disp_epe_bad_3px", "{:.2f}"),
    ("TEPE", "disp_temp_epe_mean", "{:.3f}"),
    ("δt1px", "disp_temp_epe_bad_1px", "{:.2f}"),
    ("δt3px", "disp_temp_epe_bad_3px", "{:.2f}"),
    ("EPE", "disp_epe_mean", "{:.3f}"),
)


SEEDED_COLUMNS = (
    ("EPE", "disp_epe_mean", "{:.3f}"),
    ("EPE deg.", "disp_epe_degraded_mean", "{:.3f}"),
    ("TEPE", "disp_temp_epe_mean", "{:.3f}"),
    ("δt1px", "disp_temp_epe_bad_1px", "{:.2f}"),
    ("δ3px", "disp_epe_bad_3px", "{:.2f}"),
    ("δt3px", "disp_temp_epe_bad_3px", "{:.2f}"),
    ("EPE drop.", "disp_epe_dropout_mean", "{:.3f}"),  # the dropout probe only (shown when present)
    ("TEPE drop.", "disp_temp_epe_dropout_mean", "{:.3f}"),
    ("EPE clean", "disp_epe_clean_mean", "{:.3f}"),
    ("drop. − clean", "disp_epe_dropout_gap", "{:+.3f}"),
)
#: what losing a frame's own stereo signal costs a run: EPE drop. minus EPE clean (the probe); the
#: part of a dropped frame's answer the other frames did not bring back
GAP_KEY = "disp_epe_dropout_gap"
#: the dropout probe's columns, shown only where some config has them
PROBE_KEYS = ("disp_epe_dropout_mean", "disp_temp_epe_dropout_mean", "disp_epe_clean_mean", GAP_KEY)
#: the goal of the seeded ablation (docs/results.md): lower than the reference on these by more
#: than twice the larger seed std (the dropout keys where the data has dropout frames)
CRITERION_KEYS = (("TEPE", "disp_temp_epe_mean"), ("EPE deg.", "disp_epe_degraded_mean"),
                  ("EPE drop.", "disp_epe_dropout_mean"), ("TEPE drop.", "disp_temp_epe_dropout_mean"),
                  ("drop. − clean", GAP_KEY))


def with_gap(metrics: dict[str, float]) -> dict[str, float]:
    """``metrics`` plus :data:`GAP_KEY` where the run has both the dropout and the clean EPE."""
    drop, clean = metrics.get("disp_epe_dropout_mean"), metrics.get("disp_epe_clean_mean")
    if drop is None or clean is None:
        return dict(metrics)
    return {**metrics, GAP_KEY: drop - clean}


def compose_config(
    ablation: Path,
    *,
    base: Path,
    eval_config: Optional[Path],
    out_dir: Path,
    steps: int,
    overrides: Sequence[str] = (),
    extra: Sequence[str] = (),
    data_config: Optional[Path] = None,
    name: Optional[str] = None,
) -> DictConfig:
    """The resolved config of one ablation run: base <- ablation <- eval preset <- data <- overrides.

    ``data_config`` comes after the eval preset, which includes the default data config itself.
    ``name`` is the run name (default: the ablation file's stem).
    """
    files = [base.resolve(), ablation.resolve()] + ([eval_config.resolve()] if eval_config else [])
    files += [data_config.resolve()] if data_config else []
    with tempfile.TemporaryDirectory() as tmp:
        combo = Path(tmp) / f"{ablation.stem}.yaml"
        combo.write_text("base: [" + ", ".join(json.dumps(str(f)) for f in files) + "]\n")
        fixed = [
            f"run.dir={out_dir}",
            f"run.name={name or ablation.stem}",
            f"train.steps={steps}",
            "eval.baselines=false",  # the SGBM/zero baselines are the same for every row
        ]
        return load_config(str(combo), [*fixed, *overrides, *extra])


def measure_model(checkpoint: Path, cfg: DictConfig, frames: int, height: int, width: int) -> dict[str, float]:
    """Parameter count (M) and windowed-inference time per frame (ms) on a random clip."""
    from ppmstereo.evaluation.inference import windowed_inference
    from ppmstereo.model_loading import build_model_from_checkpoint

    device = resolve_device(cfg.eval.device, option="eval.device")
    model, _ = build_model_from_checkpoint(checkpoint, device)
    params = sum(p.numel() for p in model.parameters()) / 1e6
    gen = torch.Generator().manual_seed(0)
    left = (torch.rand(frames, 3, height, width, generator=gen) * 255).to(device)
    right = torch.roll(left, shifts=-4, dims=-1)
    ev = cfg.eval

    def infer(n: int) -> None:
        windowed_inference(model, left[:n], right[:n], kernel_size=ev.kernel_size, stride=ev.stride,
                           iters=ev.iters, amp=ev.amp, windows=ev.windows)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    infer(min(frames, 2))  # warm-up (allocator, kernels)
    start = time.perf_counter()
    infer(frames)
    return {"params_m": params, "ms_per_frame": 1e3 * (time.perf_counter() - start) / frames}


def run_ablation(
    cfg: DictConfig, timing_shape: Sequence[int], command: list[str], timed: bool = True
) -> dict[str, Any]:
    """Train, evaluate and (if ``timed``) time one config; returns its table row."""
    from ppmstereo.training import run_training

    run_dir = Path(run_training(cfg, command=command))
    checkpoint = run_dir / "checkpoints" / "last.pt"
    records = require_finished(checkpoint, int(cfg.train.steps))
    summary = evaluate_run(cfg, run_dir)
    row: dict[str, Any] = {
        "name": cfg.run.name,
        "run_dir": str(run_dir),
        "memory": OmegaConf.to_container(cfg.model.memory),
        "metrics": with_gap(summary["aggregate"]),
        "zero_tepe": summary.get("zero_tepe"),
        "memory_eval": summary.get("memory", {}),
        "seed": int(cfg.train.seed),
        "steps": int(cfg.train.steps),
    }
    row["alpha_grad"] = alpha_grad_consistency(records)
    if timed:
        row.update(measure_model(checkpoint, cfg, *timing_shape))
    return row


def evaluate_run(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Evaluate ``<run_dir>/checkpoints/last.pt`` with ``cfg``'s eval and data sections into
    ``<run_dir>/eval``; returns the evaluator's summary."""
    from ppmstereo.evaluation.evaluator import run_evaluation

    checkpoint = run_dir / "checkpoints" / "last.pt"
    overrides = OmegaConf.from_dotlist([f"checkpoint={checkpoint}", f"eval.output_dir={run_dir / 'eval'}",
                                        "eval.overwrite=true"])  # the run's own evaluation, redone
    return run_evaluation(OmegaConf.merge(cfg, overrides))


def reevaluate_runs(rows: Sequence[dict[str, Any]]) -> None:
    """Evaluate every row's finished run again with this code's evaluator (the config stored in its
    checkpoint, migrated: the data and eval settings it was trained and scored with), in place:
    its ``eval/`` and the row's metrics and read-out statistics are replaced."""
    from ppmstereo.config import config_from_dict

    for row in rows:
        run_dir = Path(row["run_dir"])
        payload = require_finished(run_dir / "checkpoints" / "last.pt", int(row["steps"]))
        summary = evaluate_run(config_from_dict(payload["config"]), run_dir)
        row["metrics"] = with_gap(summary["aggregate"])
        row["memory_eval"] = summary.get("memory", {})


def require_finished(checkpoint: Path, steps: int) -> dict[str, Any]:
    """The checkpoint's payload (weights mapped, not read), unless the run stopped before
    ``steps``: a stop signal (SIGTERM, SIGUSR1) makes training save and return early, and a row
    of a half-trained model must not enter the table."""
    from ppmstereo.checkpoint import load_checkpoint

    payload = load_checkpoint(checkpoint, map_location="cpu", mmap=True)
    check_finished(payload, checkpoint, steps)
    return payload


def check_finished(payload: dict[str, Any], checkpoint: Path, steps: int) -> None:
    """Refuse a checkpoint payload that stopped before ``steps`` (see :func:`require_finished`)."""
    done = int(payload.get("step", 0))
    if done < steps:
        raise SystemExit(f"{checkpoint} stopped at step {done} of {steps} (a stop signal?); "
                         "rerun the same command to resume it")


def alpha_grad_consistency(payload: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Per scale, the sign consistency of α's gradient over the run (ppmstereo.training.alpha_signs)."""
    from ppmstereo.training.alpha_signs import sign_consistency

    return sign_consistency(payload.get("alpha_grad_signs") or {})


def _fmt(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return spec.format(value)


def format_table(rows: Sequence[dict[str, Any]], zero_tepe: Optional[float] = None) -> str:
    """Markdown table: one row per ablation (metrics in %, px; params in M; ms per frame)."""
    head = ["config", *(c for c, _, _ in METRIC_COLUMNS), "params (M)", "ms / frame"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for row in rows:
        cells = [row["name"]]
        cells += [_fmt(row["metrics"].get(key), spec) for _, key, spec in METRIC_COLUMNS]
        cells += [_fmt(row.get("params_m"), "{:.3f}"), _fmt(row.get("ms_per_frame"), "{:.0f}")]
        lines.append("| " + " | ".join(cells) + " |")
    if zero_tepe is not None:
        cells = ["zero prediction"] + ["–"] * len(METRIC_COLUMNS) + ["–", "–"]
        cells[1 + [c for c, _, _ in METRIC_COLUMNS].index("TEPE")] = _fmt(zero_tepe, "{:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Seeds: mean ± std
# --------------------------------------------------------------------------------------------


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value); NaN mean for none."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return float("nan"), float("nan")
    return statistics.fmean(vals), (statistics.stdev(vals) if len(vals) > 1 else 0.0)


def group_seeds(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per config (``row["config"]``, in first-seen order): per-key mean/std over seeds."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["config"], []).append(row)
    out = []
    for name, runs in groups.items():
        keys = sorted({k for r in runs for k in r["metrics"]})
        stats = {k: mean_std([r["metrics"].get(k) for r in runs]) for k in keys}
        scales = sorted({s for r in runs for s in r.get("memory_eval", {})}, key=_scale_order)
        memory = {
            s: {k: mean_std([r.get("memory_eval", {}).get(s, {}).get(k) for r in runs])
                for k in ("alpha", "share", "entropy")}
            for s in scales
        }
        grad_scales = sorted({s for r in runs for s in r.get("alpha_grad") or {}}, key=_scale_order)
        alpha_grad = {s: mean_std([(r.get("alpha_grad") or {}).get(s, {}).get("consistency") for r in runs])
                      for s in grad_scales}
        timed = [r for r in runs if r.get("ms_per_frame") is not None]
        out.append({
            "config": name, "seeds": [r["seed"] for r in runs], "stats": stats, "memory": memory,
            "alpha_grad": alpha_grad,
            "params_m": timed[0]["params_m"] if timed else None,
            "ms_per_frame": timed[0]["ms_per_frame"] if timed else None,
        })
    return out


def _scale_order(name: str) -> float:
    try:
        return 1.0 / float(name.split("/")[1])  # coarse to fine: 1/16, 1/8, 1/4
    except (IndexError, ValueError):
        return 0.0


def _pm(stat: tuple[float, float], spec: str) -> str:
    mean, std = stat
    if mean is None or math.isnan(mean):
        return "–"
    return f"{spec.format(mean)} ± {spec.replace('+', '').format(std)}"  # a signed mean, an unsigned std


def format_seeded_table(groups: Sequence[dict[str, Any]], zero_tepe: Optional[float] = None) -> str:
    """Markdown: mean ± std over seeds per config; α per scale (1/16, 1/8, 1/4) at the end, and the
    sign consistency of its gradient over training (when recorded). The dropout probe's columns
    are left out where no config has them (ordinary data)."""
    columns = [c for c in SEEDED_COLUMNS if c[1] not in PROBE_KEYS or any(c[1] in g["stats"] for g in groups)]
    with_grad = any(g.get("alpha_grad") for g in groups)
    head = ["config", "seeds", *(c for c, _, _ in columns), "α (1/16, 1/8, 1/4)"]
    head += ["α-grad sign consistency"] if with_grad else []
    head += ["share 1/4", "ms / frame"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for g in groups:
        cells = [g["config"], str(len(g["seeds"]))]
        cells += [_pm(g["stats"].get(key, (float("nan"), 0.0)), spec) for _, key, spec in columns]
        mem = g["memory"]
        cells.append(", ".join(f"{mem[s]['alpha'][0]:.3f}" for s in mem) if mem else "–")
        if with_grad:
            grad = g.get("alpha_grad") or {}
            cells.append(", ".join(f"{grad[s][0]:.2f}" for s in grad) if grad else "–")
        quarter = mem.get("1/4", {}).get("share")
        cells.append(_pm(quarter, "{:.3f}") if quarter else "–")
        cells.append(_fmt(g.get("ms_per_frame"), "{:.0f}"))
        lines.append("| " + " | ".join(cells) + " |")
    if zero_tepe is not None:
        cells = ["zero prediction"] + ["–"] * (len(head) - 1)
        cells[2 + [c for c, _, _ in columns].index("TEPE")] = _fmt(zero_tepe, "{:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def criterion(groups: Sequence[dict[str, Any]], reference: str) -> list[dict[str, Any]]:
    """Per config vs ``reference``: mean(ref) - mean(config) against 2 x the larger seed std."""
    ref = next((g for g in groups if g["config"] == reference), None)
    if ref is None:
        return []
    out = []
    for g in groups:
        if g is ref:
            continue
        for label, key in CRITERION_KEYS:
            if key not in ref["stats"] or key not in g["stats"]:
                continue
            (m_ref, s_ref), (m, s) = ref["stats"][key], g["stats"][key]
            gain, bar = m_ref - m, 2.0 * max(s_ref, s)
            out.append({"config": g["config"], "reference": reference, "metric": label, "gain": gain,
                        "twice_max_std": bar, "passes": bool(gain > bar)})
    return out


def format_criterion(checks: Sequence[dict[str, Any]]) -> str:
    lines = []
    for c in checks:
        verdict = "yes" if c["passes"] else "no"
        lines.append(
            f"- {c['config']} vs {c['reference']}, {c['metric']}: lower by {c['gain']:+.3f} "
            f"(needs > 2·max std = {c['twice_max_std']:.3f}): {verdict}"
        )
    return "\n".join(lines)


def paired_t_interval(differences: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean of per-seed paired differences and its two-sided Student-t interval (n - 1 dof).

    Returns ``(mean, low, high)``; the interval is NaN with fewer than two differences.
    """
    from scipy.stats import t as student_t

    d = [float(x) for x in differences]
    if not d:
        return math.nan, math.nan, math.nan
    mean = statistics.fmean(d)
    if len(d) < 2:
        return mean, math.nan, math.nan
    half = float(student_t.ppf(0.5 + level / 2, len(d) - 1)) * statistics.stdev(d) / math.sqrt(len(d))
    return mean, mean - half, mean + half


def paired_differences(rows: Sequence[dict[str, Any]], reference: str) -> list[dict[str, Any]]:
    """Per config and metric: reference minus config on each seed both ran (positive = config lower),
    with the mean and a 95 % paired t-interval (:func:`paired_t_interval`)."""
    by_config: dict[str, dict[int, dict[str, Any]]] = {}
    for row in rows:
        by_config.setdefault(row["config"], {})[int(row["seed"])] = row["metrics"]
    ref = by_config.get(reference)
    if ref is None:
        return []
    out = []
    for name, seeds in by_config.items():
        if name == reference:
            continue
        common = sorted(set(seeds) & set(ref))
        for label, key in CRITERION_KEYS:
            pairs = [(ref[s].get(key), seeds[s].get(key)) for s in common]
            diffs = [a - b for a, b in pairs if a is not None and b is not None]
            if not diffs:  # a metric this data does not have (e.g. dropout keys on ordinary data)
                continue
            mean, low, high = paired_t_interval(diffs)
            out.append({"config": name, "reference": reference, "metric": label, "differences": diffs,
                        "mean": mean, "low": low, "high": high,
                        "excludes_zero": bool(low > 0 or high < 0) if not math.isnan(low) else False})
    return out


def format_paired(checks: Sequence[dict[str, Any]]) -> str:
    lines = ["Paired per seed (reference − config; > 0: the config is lower), 95 % Student-t interval:"]
    for c in checks:
        lines.append(
            f"- {c['config']} vs {c['reference']}, {c['metric']}: {c['mean']:+.4f} "
            f"[{c['low']:+.4f}, {c['high']:+.4f}], n = {len(c['differences'])}; "
            f"excludes 0: {'yes' if c['excludes_zero'] else 'no'}"
        )
    return "\n".join(lines)


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ablations", nargs="*", type=Path, help="configs/ablation/*.yaml files")
    p.add_argument("--base", type=Path, default=DEFAULT_BASE, help="training preset (default: %(default)s)")
    p.add_argument("--eval-config", type=Path, default=DEFAULT_EVAL,
                   help="evaluation preset merged after the ablation (default: %(default)s)")
    p.add_argument("--steps", type=int, default=300, help="training steps per run (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("runs") / "ablation", help="parent of the run dirs")
    p.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides applied to every run")
    p.add_argument("--timing-shape", type=int, nargs=3, default=None, metavar=("T", "H", "W"),
                   help="clip for the time per frame (default: data.synthetic eval_frames, height, width)")
    p.add_argument("--dry-run", action="store_true", help="print each run's memory config and exit")
    p.add_argument("--seeds", type=int, default=1,
                   help="train each config with train.seed = 0..N-1 and report mean ± std (default: %(default)s)")
    p.add_argument("--seed", type=int, default=None,
                   help="with --seeds N: train only this one of the N seeds (named and seeded as in the "
                        "full run), so that seeds can run as parallel processes and be --combine'd")
    p.add_argument("--data-config", type=Path, default=None,
                   help="a data config merged after the eval preset (an ablation's own data)")
    p.add_argument("--reference", default="buffer_none",
                   help="with --seeds: the config the others are compared with (default: %(default)s)")
    p.add_argument("--combine", nargs="+", type=Path, default=None, metavar="DIR",
                   help="train nothing: one seeded table from the ablation.json of earlier --out dirs "
                        "(e.g. runs split over two processes), written to --out")
    p.add_argument("--collect", nargs="+", type=Path, default=None, metavar="RUN_DIR",
                   help="train nothing: one seeded table from run directories of train.py (one per row and "
                        "seed, named <config>_seed<S>) that evaluate.py scored, written to --out")
    p.add_argument("--preset", default=None, help="with --collect: the evaluation preset to read (eval.name)")
    p.add_argument("--reevaluate", action="store_true",
                   help="with --combine: evaluate every run's checkpoint again first, with this code's "
                        "evaluator and the config stored in the checkpoint (e.g. after a metric was added)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    if not args.ablations and not args.combine and not args.collect:
        p.error("give ablation configs, or --combine DIR ..., or --collect RUN_DIR ...")
    if args.seed is not None and not 0 <= args.seed < args.seeds:
        p.error(f"--seed must be one of 0..{args.seeds - 1} (--seeds {args.seeds})")
    if args.reevaluate and not args.combine:
        p.error("--reevaluate goes with --combine DIR ...")
    return args


def combine_runs(dirs: Sequence[Path]) -> list[dict[str, Any]]:
    """The rows of ``<dir>/ablation.json`` for every dir, in order (a missing file is an error).

    A row's metrics and read-out statistics are re-read from its run's ``eval/result_eval.json``
    where that exists, so that a run evaluated again (``--reevaluate``, or ``evaluate.py ...
    eval.output_dir=<run>/eval``) updates the table without retraining."""
    rows: list[dict[str, Any]] = []
    for d in dirs:
        path = d / "ablation.json"
        if not path.is_file():
            raise SystemExit(f"--combine: {path} not found (an --out dir of an earlier ablate.py run)")
        for row in json.loads(path.read_text()):
            result = Path(row.get("run_dir", "")) / "eval" / "result_eval.json"
            if row.get("run_dir") and result.is_file():
                saved = json.loads(result.read_text())
                row["metrics"], row["memory_eval"] = saved["aggregate"], saved.get("memory", {})
            row["metrics"] = with_gap(row["metrics"])
            rows.append(row)
    return rows


def collect_runs(run_dirs: Sequence[Path], preset: Optional[str] = None) -> list[dict[str, Any]]:
    """Rows from run directories that ``train.py`` trained and ``evaluate.py`` scored (one job
    per row on a cluster, docs/memory.md): the config name is the run name without its
    ``_seed<S>`` suffix, the seed and steps come from the checkpoint's config, the metrics from
    ``<run>/eval/last/<preset>/result_eval.json`` (``preset`` may be left out when there is one)."""
    import re

    from ppmstereo.checkpoint import load_checkpoint, stored_config

    rows: list[dict[str, Any]] = []
    for run in run_dirs:
        checkpoint = run / "checkpoints" / "last.pt"
        if not checkpoint.is_file():
            raise SystemExit(f"--collect: {checkpoint} not found (a run directory of train.py)")
        payload = load_checkpoint(checkpoint, map_location="cpu", mmap=True)
        cfg = stored_config(payload, checkpoint)
        check_finished(payload, checkpoint, int(cfg.train.steps))  # the steps its own config asked for
        results = sorted((run / "eval" / "last").glob(f"{preset or '*'}/result_eval.json"))
        if len(results) != 1:
            found = [str(r.parent.name) for r in results] or "none"
            raise SystemExit(f"--collect: {run}: expected one evaluation under eval/last/"
                             f"{preset or '<preset>'}/ (evaluate.py checkpoint={checkpoint}), found {found}; "
                             "--preset NAME picks one")
        saved = json.loads(results[0].read_text())
        rows.append({
            "name": cfg.run.name, "run_dir": str(run), "config": re.sub(r"_seed\d+$", "", cfg.run.name),
            "memory": OmegaConf.to_container(cfg.model.memory), "metrics": with_gap(saved["aggregate"]),
            "zero_tepe": saved.get("zero_tepe"), "memory_eval": saved.get("memory", {}),
            "seed": int(cfg.train.seed), "steps": int(cfg.train.steps),
            "alpha_grad": alpha_grad_consistency(payload),
        })
    return rows


def write_report(rows: Sequence[dict[str, Any]], out: Path, seeded: bool, reference: str,
                 steps: Optional[int], seeds: Optional[int]) -> str:
    """The markdown table (mean ± std and the criterion when ``seeded``) into ``out``; returns it."""
    zero = next((r["zero_tepe"] for r in rows if r.get("zero_tepe") is not None), None)
    out.mkdir(parents=True, exist_ok=True)
    if not seeded:
        table = format_table(rows, zero)
    else:
        groups = group_seeds(rows)
        checks = criterion(groups, reference)
        paired = paired_differences(rows, reference)
        table = format_seeded_table(groups, zero)
        if checks:
            table += "\n\n" + format_criterion(checks)
        if paired:
            table += "\n\n" + format_paired(paired)
        (out / "ablation_seeds.json").write_text(
            json.dumps({"groups": groups, "criterion": checks, "paired": paired, "steps": steps,
                        "seeds": seeds}, indent=2, default=str)
        )
    (out / "ablation.md").write_text(table + "\n")
    return table


def main(argv: Optional[Sequence[str]] = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    if args.combine or args.collect:
        rows = combine_runs(args.combine) if args.combine else collect_runs(args.collect, args.preset)
        if args.reevaluate:
            reevaluate_runs(rows)
        steps = sorted({r.get("steps") for r in rows})
        seeds = max(sum(1 for r in rows if r.get("config") == c) for c in {r.get("config") for r in rows})
        table = write_report(rows, args.out.resolve(), True, args.reference,
                             steps[0] if len(steps) == 1 else None, seeds)
        print(table)
        print(f"\nwrote {args.out.resolve() / 'ablation.md'}")
        return rows
    missing = [str(a) for a in args.ablations if not a.is_file()]
    if missing:
        raise SystemExit(f"ablation config(s) not found: {missing}")
    out = args.out.resolve()
    runs = []  # (ablation file, seed, config)
    for a in args.ablations:
        for seed in range(args.seeds) if args.seed is None else [args.seed]:
            seeded = args.seeds > 1
            cfg = compose_config(
                a, base=args.base, eval_config=args.eval_config, out_dir=out, steps=args.steps,
                overrides=args.overrides, data_config=args.data_config,
                extra=[f"train.seed={seed}"] if seeded else [],
                name=f"{a.stem}_seed{seed}" if seeded else None,
            )
            runs.append((a, seed, cfg))
    if args.dry_run:
        for _, _, cfg in runs:
            print(f"# {cfg.run.name} (train.seed={cfg.train.seed})\n{OmegaConf.to_yaml(cfg.model.memory)}")
        return []
    rows = []
    for ablation, seed, cfg in runs:
        syn = cfg.data.synthetic
        shape = args.timing_shape or (syn.eval_frames, syn.height, syn.width)
        command = ["python", "scripts/ablate.py", str(ablation), "--steps", str(args.steps)]
        command += ["--seeds", str(args.seeds)] if args.seeds > 1 else []
        command += ["--seed", str(args.seed)] if args.seed is not None else []
        command += ["--data-config", str(args.data_config)] if args.data_config else []
        command += ["--set", *args.overrides] if args.overrides else []
        row = run_ablation(cfg, shape, command, timed=seed == 0)
        row["config"] = ablation.stem
        rows.append(row)
        out.mkdir(parents=True, exist_ok=True)
        (out / "ablation.json").write_text(json.dumps(rows, indent=2, default=str))
    table = write_report(rows, out, args.seeds > 1, args.reference, args.steps, args.seeds)
    print(table)
    print(f"\nwrote {out / 'ablation.md'} and {out / 'ablation.json'}")
    return rows


if __name__ == "__main__":
    main()
