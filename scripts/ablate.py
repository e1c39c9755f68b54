"""Train and evaluate memory ablations; print a table in the paper's format (issue 5, Tables 2-5).

    python scripts/ablate.py configs/ablation/buffer_*.yaml --steps 300
    python scripts/ablate.py configs/ablation/k*.yaml --steps 300 --out runs/ablation_k \
        --set data.synthetic.eval_frames=20 train.batch_size=1

Each ablation file is a 1-3 key delta under ``model.memory``. For every file the config is
``--base`` (a training preset) <- the ablation <- ``--eval-config`` <- ``--set`` overrides; it is
trained with :func:`ppmstereo.training.run_training` into ``<out>/<ablation name>`` (re-running
resumes, and a finished run is not retrained), then evaluated with
:func:`ppmstereo.evaluation.evaluator.run_evaluation` on its ``checkpoints/last.pt``. Parameter
count and inference time per frame are measured on a random clip with the evaluation protocol
(windowed inference, ``eval.iters``). The markdown table and a JSON of all rows go to
``<out>/ablation.md`` and ``<out>/ablation.json``; every run keeps its own directory.

Columns follow the paper's Sintel tables: δ3px (% of pixels with EPE > 3), TEPE, δt1px and
δt3px (% of temporal errors > 1 / 3 px), plus EPE so that TEPE is never read alone, and the
TEPE of an all-zero prediction as a reference row (DESIGN.md §5).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from omegaconf import DictConfig, OmegaConf

from ppmstereo.config import load_config

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BASE = REPO / "configs" / "train" / "synthetic.yaml"
DEFAULT_EVAL = REPO / "configs" / "eval" / "synthetic.yaml"

# (column, metric key, format) in the paper's order; EPE added as the guard against TEPE alone.
METRIC_COLUMNS = (
    ("δ3px", "disp_epe_bad_3px", "{:.2f}"),
    ("TEPE", "disp_temp_epe_mean", "{:.3f}"),
    ("δt1px", "disp_temp_epe_bad_1px", "{:.2f}"),
    ("δt3px", "disp_temp_epe_bad_3px", "{:.2f}"),
    ("EPE", "disp_epe_mean", "{:.3f}"),
)


def compose_config(
    ablation: Path,
    *,
    base: Path,
    eval_config: Optional[Path],
    out_dir: Path,
    steps: int,
    overrides: Sequence[str] = (),
    extra: Sequence[str] = (),
) -> DictConfig:
    """The resolved config of one ablation run: base <- ablation <- eval preset <- overrides."""
    files = [base.resolve(), ablation.resolve()] + ([eval_config.resolve()] if eval_config else [])
    with tempfile.TemporaryDirectory() as tmp:
        combo = Path(tmp) / f"{ablation.stem}.yaml"
        combo.write_text("base: [" + ", ".join(json.dumps(str(f)) for f in files) + "]\n")
        fixed = [
            f"run.dir={out_dir}",
            f"run.name={ablation.stem}",
            f"train.steps={steps}",
            "eval.baselines=false",  # the SGBM/zero baselines are the same for every row
        ]
        return load_config(str(combo), [*fixed, *overrides, *extra])


def _device(name: str) -> torch.device:
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    return torch.device("cuda")


def measure_model(checkpoint: Path, cfg: DictConfig, frames: int, height: int, width: int) -> dict[str, float]:
    """Parameter count (M) and windowed-inference time per frame (ms) on a random clip."""
    from ppmstereo.evaluation.inference import windowed_inference
    from ppmstereo.checkpoint import build_model_from_checkpoint

    device = _device(cfg.eval.device)
    model, _ = build_model_from_checkpoint(checkpoint, device)
    params = sum(p.numel() for p in model.parameters()) / 1e6
    gen = torch.Generator().manual_seed(0)
    left = (torch.rand(frames, 3, height, width, generator=gen) * 255).to(device)
    right = torch.roll(left, shifts=-4, dims=-1)
    ev = cfg.eval

    def infer(n: int) -> None:
        windowed_inference(model, left[:n], right[:n], kernel_size=ev.kernel_size, stride=ev.stride,
                           iters=ev.iters, amp=ev.amp)
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    infer(min(frames, 2))  # warm-up (allocator, kernels)
    start = time.perf_counter()
    infer(frames)
    return {"params_m": params, "ms_per_frame": 1e3 * (time.perf_counter() - start) / frames}


def run_ablation(cfg: DictConfig, timing_shape: Sequence[int], command: list[str]) -> dict[str, Any]:
    """Train, evaluate and time one config; returns its table row."""
    from ppmstereo.evaluation.evaluator import run_evaluation
    from ppmstereo.training import run_training

    run_dir = Path(run_training(cfg, command=command))
    checkpoint = run_dir / "checkpoints" / "last.pt"
    eval_cfg = OmegaConf.merge(
        cfg, OmegaConf.from_dotlist([f"checkpoint={checkpoint}", f"eval.output_dir={run_dir / 'eval'}"])
    )
    summary = run_evaluation(eval_cfg)
    row: dict[str, Any] = {
        "name": cfg.run.name,
        "run_dir": str(run_dir),
        "memory": OmegaConf.to_container(cfg.model.memory),
        "metrics": dict(summary["aggregate"]),
        "zero_tepe": summary.get("zero_tepe"),
    }
    row.update(measure_model(checkpoint, cfg, *timing_shape))
    return row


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


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ablations", nargs="+", type=Path, help="configs/ablation/*.yaml files")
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
    return p.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    missing = [str(a) for a in args.ablations if not a.is_file()]
    if missing:
        raise SystemExit(f"ablation config(s) not found: {missing}")
    out = args.out.resolve()
    cfgs = [
        compose_config(a, base=args.base, eval_config=args.eval_config, out_dir=out, steps=args.steps,
                       overrides=args.overrides)
        for a in args.ablations
    ]
    if args.dry_run:
        for cfg in cfgs:
            print(f"# {cfg.run.name}\n{OmegaConf.to_yaml(cfg.model.memory)}")
        return []
    rows = []
    for ablation, cfg in zip(args.ablations, cfgs):
        syn = cfg.data.synthetic
        shape = args.timing_shape or (syn.eval_frames, syn.height, syn.width)
        command = ["python", "scripts/ablate.py", str(ablation), "--steps", str(args.steps)]
        command += ["--set", *args.overrides] if args.overrides else []
        rows.append(run_ablation(cfg, shape, command))
        out.mkdir(parents=True, exist_ok=True)
        (out / "ablation.json").write_text(json.dumps(rows, indent=2, default=str))
    zero = next((r["zero_tepe"] for r in rows if r.get("zero_tepe") is not None), None)
    table = format_table(rows, zero)
    (out / "ablation.md").write_text(table + "\n")
    print(table)
    print(f"\nwrote {out / 'ablation.md'} and {out / 'ablation.json'}")
    return rows


if __name__ == "__main__":
    main()
