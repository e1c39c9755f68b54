"""The evaluation's output: ``result_eval.json`` (per-sequence and aggregate metrics, counts,
protocol), ``results.md`` (the paper's columns as markdown tables), and the baselines'
``comparison.md`` / ``comparison.json``; where a result is written."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

from omegaconf import DictConfig, OmegaConf

from ppmstereo.evaluation.baselines import BASELINES, METHOD_LABELS
from ppmstereo.evaluation.inference import resolve_stride
from ppmstereo.evaluation.metrics import (
    CLEAN_EPE_PREFIX,
    DEGRADED_EPE_PREFIX,
    DROPOUT_EPE_PREFIX,
    DROPOUT_TEPE_PREFIX,
    EPE_PREFIX,
    TEPE_ABS_PREFIX,
    TEPE_PREFIX,
    aggregate,
    bad_key,
)
from ppmstereo.evaluation.scoring import SUBSETS, SequenceResult


#: Table columns by name (``eval.columns``): label and metric key. The temporal ones follow
#: ``eval.tepe`` (the magnitude-only variant is tagged ``|·|``, ``both`` shows both groups).
COLUMNS: dict[str, tuple[str, str]] = {
    "epe": ("EPE", f"{EPE_PREFIX}_mean"),
    "epe_degraded": ("EPE deg.", f"{DEGRADED_EPE_PREFIX}_mean"),  # synthetic frames degraded on purpose
    "bad_1px": ("δ1px", bad_key(EPE_PREFIX, 1.0)),
    "bad_3px": ("δ3px", bad_key(EPE_PREFIX, 3.0)),
    "tepe": ("TEPE", "{prefix}_mean"),
    "temp_bad_1px": ("δt1px", "{prefix}_bad_1px"),
    "temp_bad_3px": ("δt3px", "{prefix}_bad_3px"),
}


TEMPORAL_COLUMNS = ("tepe", "temp_bad_1px", "temp_bad_3px")


#: added after the spatial columns when the data has dropout frames (the dropout probe)
DROPOUT_COLUMNS = [("EPE clean", f"{CLEAN_EPE_PREFIX}_mean"), ("EPE drop.", f"{DROPOUT_EPE_PREFIX}_mean"),
                   ("TEPE drop.", f"{DROPOUT_TEPE_PREFIX}_mean")]


def eval_columns(names: Sequence[str], tepe: str = "signed", dropout: bool = False) -> list[tuple[str, str]]:
    """``(label, key)`` columns of ``eval.columns`` (each eval preset lists the paper's columns for
    its data: Sintel δ3px, Dynamic Replica δ1px; docs/protocol.md): the spatial ones in their
    order, the dropout probe's when ``dropout``, then the temporal ones per ``eval.tepe`` mode."""
    unknown = [n for n in names if n not in COLUMNS]
    if unknown:
        raise ValueError(f"eval.columns: unknown {unknown}; choose from {sorted(COLUMNS)}")
    cols = [COLUMNS[n] for n in names if n not in TEMPORAL_COLUMNS]
    cols += DROPOUT_COLUMNS if dropout else []
    groups = {"signed": [("", TEPE_PREFIX)], "abs": [("|·|", TEPE_ABS_PREFIX)]}
    groups["both"] = groups["signed"] + groups["abs"]
    for tag, prefix in groups[tepe]:
        cols += [(label + tag, key.format(prefix=prefix)) for n in names if n in TEMPORAL_COLUMNS
                 for label, key in [COLUMNS[n]]]
    return cols


def _fmt(value: Optional[float]) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.4f}" if abs(value) < 10 else f"{value:.2f}"


def markdown_table(
    rows: Iterable[tuple[str, Optional[int], dict[str, float]]],
    columns: Sequence[tuple[str, str]],
    first: str = "sequence",
) -> str:
    """A markdown table with one row per ``(label, frames, metrics)``."""
    head = f"| {first} | frames | " + " | ".join(label for label, _ in columns) + " |"
    sep = "|" + "---|" * (len(columns) + 2)
    lines = [head, sep]
    for label, frames, metrics in rows:
        cells = [_fmt(metrics.get(key)) for _, key in columns]
        frames_cell = "—" if frames is None else str(frames)
        lines.append(f"| {label} | {frames_cell} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _preset_name(cfg: DictConfig) -> str:
    if cfg.eval.name:
        return str(cfg.eval.name)
    return "+".join(f"{spec.name}_{spec.split}" for spec in cfg.data.test) or "eval"


def default_output_dir(cfg: DictConfig, checkpoint: Optional[Path]) -> Path:
    """``eval.output_dir`` as given, else ``<run_dir>/eval/<checkpoint stem>/<preset>/`` (model;
    ``run_dir`` is the folder above ``checkpoints/``, or the checkpoint's own folder), so that two
    checkpoints or presets never share one; else ``<run.dir>/eval/<preset>/<method>/`` (baselines
    without a checkpoint)."""
    if cfg.eval.output_dir:
        return Path(cfg.eval.output_dir)
    name = _preset_name(cfg)
    if checkpoint is not None:
        run_dir = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
        return run_dir / "eval" / checkpoint.stem / name
    return Path(cfg.run.dir) / "eval" / name / cfg.eval.method


def summarize(
    cfg: DictConfig,
    results: Sequence[SequenceResult],
    num_available: int,
    out_dir: Path,
    checkpoint: Optional[Path],
    columns: Sequence[tuple[str, str]],
    label: Optional[str] = None,
) -> dict[str, Any]:
    """The ``result_eval.json`` content: per-sequence and aggregate metrics, counts, protocol;
    ``label`` names the row (default: the checkpoint's label, read from it, or the method's)."""
    ev = cfg.eval
    scored = [r for r in results if r.metrics]
    zero_agg = aggregate((r.zero_metrics, r.frames) for r in scored)
    tepe_key = f"{TEPE_ABS_PREFIX if ev.tepe == 'abs' else TEPE_PREFIX}_mean"
    agg = aggregate((r.metrics, r.frames) for r in scored)
    # Flagged-frame metrics: weighted by each sequence's number of flagged frames (a frame mean;
    # dropout TEPE too, whose pairs number about twice the dropout frames).
    counts = {flag: sum(r.flag_frames.get(flag, 0) for r in scored) for flag in SUBSETS}
    for flag in SUBSETS:
        agg.update(aggregate((r.flag_metrics[flag], r.flag_frames[flag]) for r in scored if r.flag_frames.get(flag)))
    oracle = aggregate((r.oracle_metrics, r.flag_frames["dropout"]) for r in scored if r.oracle_metrics)
    memory = _memory_aggregate(results)
    return {
        "method": ev.method,
        "label": label or _label(ev.method, checkpoint, ev.use_ema),
        "preset": _preset_name(cfg),
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "sequences": [r.to_json() for r in results],
        "aggregate": agg,
        **({"memory": memory} if memory else {}),
        "num_degraded_frames": counts["degraded"],
        **({"num_dropout_frames": counts["dropout"], "oracle_aggregate": oracle} if counts["dropout"] else {}),
        "zero_tepe": zero_agg.get(tepe_key),
        "zero_aggregate": zero_agg,
        "num_sequences": len(results),
        "num_frames": sum(r.frames for r in results),
        "num_without_gt": len(results) - len(scored),
        "num_available": num_available,
        "output_dir": str(out_dir),
        "columns": [label for label, _ in columns],
        "protocol": {
            "kernel_size": ev.kernel_size,
            "stride": resolve_stride(ev.kernel_size, ev.stride),
            "windows": ev.windows,
            "abs_disparity": ev.abs_disparity,
            "iters": ev.iters,
            "amp": ev.amp,
            "tepe": ev.tepe,
            "inference": ev.inference,
            "datasets": [OmegaConf.to_container(spec) for spec in cfg.data.test],
        },
    }


def _memory_aggregate(results: Sequence[SequenceResult]) -> dict[str, dict[str, float]]:
    """Per-scale read-out diagnostics averaged over the sequences (empty when none recorded)."""
    from ppmstereo.memory.stats import mean_summaries

    return mean_summaries([r.memory for r in results if r.memory])


def counts_line(summary: dict[str, Any]) -> str:
    """How many sequences and frames were evaluated, and why any were not scored."""
    text = f"Evaluated {summary['num_sequences']} sequences, {summary['num_frames']} frames"
    if summary["num_without_gt"]:
        text += f" ({summary['num_without_gt']} without ground truth: predictions only)"
    if summary["num_sequences"] < summary["num_available"]:
        text += (
            f"; limited to the first {summary['num_sequences']} of {summary['num_available']} "
            "by eval.max_sequences"
        )
    return text + "."


def _label(method: str, checkpoint: Optional[Path], use_average: bool = True) -> str:
    """The row label: the model's network and where its weights come from, or the baseline's name."""
    if method == "model" and checkpoint is not None:
        from ppmstereo.model_loading import checkpoint_label

        return checkpoint_label(checkpoint, use_average)
    return METHOD_LABELS.get(method, method)


def format_report(
    summary: dict[str, Any], results: Sequence[SequenceResult], columns: Sequence[tuple[str, str]]
) -> str:
    """Markdown: counts, per-sequence table, aggregate and zero-prediction rows."""
    label = summary.get("label") or METHOD_LABELS.get(summary["method"], summary["method"])
    lines = [f"## {label} — {summary['preset']}", "", counts_line(summary), ""]
    scored = [r for r in results if r.metrics]
    if scored:
        rows = [(r.name, r.frames, {**r.metrics, **r.subset_metrics}) for r in scored]
        lines += [markdown_table(rows, columns), ""]
        frames = sum(r.frames for r in scored)
        agg_rows = [
            (label, frames, summary["aggregate"]),
            ("zero prediction (TEPE reference)", frames, summary["zero_aggregate"]),
        ]
        if summary.get("oracle_aggregate"):
            agg_rows.append(("oracle: previous clean frame's GT", frames, summary["oracle_aggregate"]))
        lines += ["Aggregate (frame-weighted):", "", markdown_table(agg_rows, columns, "method"), ""]
    if summary.get("memory"):
        lines += ["Memory read-out (mean over windows and iterations):", "", memory_table(summary["memory"]), ""]
    return "\n".join(lines)


def memory_table(memory: dict[str, dict[str, float]]) -> str:
    """Markdown: per scale alpha, attention entropy / log(#keys), read-out share, self mass, pick |m - t|."""
    cols = [("α", "alpha"), ("entropy", "entropy"), ("logit std", "logit_std"), ("share", "share"),
            ("self mass", "self_mass"), ("pick |m−t|", "pick_distance")]
    lines = ["| scale | " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for name, values in memory.items():
        lines.append(f"| {name} | " + " | ".join(_fmt(values.get(k)) for _, k in cols) + " |")
    return "\n".join(lines)


def write_results(out_dir: Path, summary: dict[str, Any], report: str) -> None:
    """``result_eval.json`` and ``results.md`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "result_eval.json").write_text(json.dumps(_json_safe(summary), indent=2) + "\n")
    (out_dir / "results.md").write_text(report + "\n")


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def format_comparison(out: dict[str, Any], columns: Sequence[tuple[str, str]]) -> str:
    """Markdown: one aggregate row per method, then the zero prediction as TEPE reference."""
    model = out["model"]
    rows = [(out[m].get("label") or METHOD_LABELS[m], out[m]["num_frames"], out[m]["aggregate"])
            for m in ("model", *BASELINES)]
    rows.append((f"{METHOD_LABELS['zero']} (TEPE reference)", model["num_frames"], model["zero_aggregate"]))
    header = (
        f"## Comparison — {model['preset']} ({model['num_sequences']} sequences, "
        f"{model['num_frames']} frames)"
    )
    return f"{header}\n\n{markdown_table(rows, columns, 'method')}\n"


def write_comparison(model_dir: Path, out: dict[str, Any]) -> None:
    """``comparison.md`` and ``comparison.json`` (aggregates per method) into ``model_dir``."""
    aggregates = {m: out[m]["aggregate"] for m in ("model", *BASELINES)}
    aggregates["zero"] = out["model"]["zero_aggregate"]
    (model_dir / "comparison.md").write_text(out["comparison"])
    (model_dir / "comparison.json").write_text(json.dumps(_json_safe(aggregates), indent=2) + "\n")
    print(f"wrote {model_dir / 'comparison.md'} and {model_dir / 'comparison.json'}")


__all__ = ["COLUMNS", "default_output_dir", "eval_columns", "format_comparison", "format_report", "markdown_table",
           "memory_table", "summarize", "write_comparison", "write_results"]
