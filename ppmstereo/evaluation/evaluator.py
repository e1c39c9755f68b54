"""Run one method over the test datasets, print the paper's columns, write the results.

Every method (the learned model, SGBM fair/plain, the all-zero prediction) is a *predictor*
``(T, 3, H, W), (T, 3, H, W) -> (T, 1, H, W)`` and goes through the same loop
(:func:`evaluate_predictor`), so baselines and the model are measured identically. For each
sequence with ground truth the loop also scores the zero prediction, the reference TEPE must be
read against (docs/protocol.md).

Outputs in the output directory: ``result_eval.json`` (per-sequence and aggregate metrics) and
``results.md`` (the same as markdown tables). :func:`evaluate_with_baselines` adds the
baselines and a ``comparison.md`` / ``comparison.json`` next to the model's results.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from ppmstereo.config import with_updates
from ppmstereo.data.base import FRAME_FLAGS
from ppmstereo.errors import UserError
from ppmstereo.runtime import computes_on_cpu, newest_checkpoint, resolve_device
from ppmstereo.evaluation.inference import (
    Predictor,
    resolve_stride,
    streaming_inference,
    windowed_inference,
    windowed_inference_with_states,
)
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
    frame_subset_metrics,
    previous_frame_oracle,
    sequence_metrics,
    transition_subset_metrics,
    zero_prediction_metrics,
)
from ppmstereo.evaluation.sgbm import SGBMBaseline
from ppmstereo.runtime import flush_denormals

from ppmstereo.spec.choices import METHODS  # noqa: E402  (one table of every config choice)
BASELINES = ("sgbm", "sgbm_plain")
METHOD_LABELS = {
    "model": "model",  # a checkpoint's own label comes from ppmstereo.model_loading.checkpoint_label
    "sgbm": "SGBM (fair)",
    "sgbm_plain": "SGBM (plain)",
    "zero": "zero prediction",
}


# --------------------------------------------------------------------------------------------
# Predictors
# --------------------------------------------------------------------------------------------


def resolve_checkpoint(cfg: DictConfig) -> Path:
    """``cfg.checkpoint`` (which must exist) or, when unset, the newest run's ``last.pt``."""
    if cfg.checkpoint is None:
        return newest_checkpoint(cfg.run.dir)
    path = Path(cfg.checkpoint)
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    return path


def load_evaluated_model(cfg: DictConfig, device: torch.device, checkpoint: Path, model_keys: Sequence[str] = (),
                         payload: Optional[dict] = None) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The checkpoint's model, rebuilt from its stored config, with the given ``model.*`` keys
    applied (:mod:`ppmstereo.evaluation.model_keys`); returns it and the keys applied.
    ``payload``: the checkpoint already read (else it is read here)."""
    from ppmstereo.checkpoint import load_checkpoint
    from ppmstereo.evaluation.model_keys import apply_model_keys
    from ppmstereo.model_loading import model_from_payload

    payload = load_checkpoint(checkpoint) if payload is None else payload
    model, stored = model_from_payload(payload, checkpoint, device, use_average=cfg.eval.use_ema)
    return apply_model_keys(model, stored, cfg, model_keys, checkpoint, device)


def build_predictor(cfg: DictConfig, device: torch.device, checkpoint: Optional[Path],
                    model: Optional[torch.nn.Module] = None) -> Predictor:
    """The video predictor for ``cfg.eval.method`` (model weights from ``checkpoint`` unless the
    ``model`` is given)."""
    ev = cfg.eval
    method = ev.method
    if method == "model":
        if model is None:
            model, _ = load_evaluated_model(cfg, device, checkpoint)
        if ev.inference == "streaming":
            return lambda left, right: streaming_inference(
                model, left, right, kernel_size=ev.kernel_size, iters=ev.iters, amp=ev.amp
            )
        if ev.memory_stats:
            return MemoryStatsPredictor(model, ev)
        return lambda left, right: windowed_inference(
            model, left, right, kernel_size=ev.kernel_size, stride=ev.stride, iters=ev.iters, amp=ev.amp,
            windows=ev.windows,
        )
    if method in BASELINES:
        return SGBMBaseline(
            num_disparities=ev.sgbm_num_disparities,
            block_size=ev.sgbm_block_size,
            fair=method == "sgbm",
        )
    if method == "zero":
        return lambda left, right: torch.zeros(
            left.shape[0], 1, *left.shape[-2:], dtype=torch.float32, device=left.device
        )
    raise UserError(f"eval.method must be one of {METHODS}, got {method!r}")


class MemoryStatsPredictor:
    """Windowed inference that also records the memory's read-out diagnostics.

    The predictions are those of :func:`windowed_inference`; :meth:`pop_memory` returns the
    per-scale summary (``ppmstereo.memory.stats.summarize_states``, averaged over the windows) of
    the sequences predicted since the last call.
    """

    def __init__(self, model: torch.nn.Module, ev: Any) -> None:
        self.model, self.ev = model, ev
        self._windows: list = []

    def __call__(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        ev = self.ev
        disp, windows = windowed_inference_with_states(
            self.model, left, right, kernel_size=ev.kernel_size, stride=ev.stride, iters=ev.iters,
            amp=ev.amp, windows=ev.windows,
        )
        self._windows += windows
        return disp

    def pop_memory(self) -> dict[str, dict[str, float]]:
        from ppmstereo.memory.stats import mean_summaries, summarize_states
        from ppmstereo.model import SCALE_NAMES

        windows, self._windows = self._windows, []
        return mean_summaries([summarize_states(states, SCALE_NAMES) for _, states in windows])


def validate_eval_config(cfg: DictConfig) -> None:
    """Reject impossible eval settings up front, with one-line messages (the choices were checked
    where the config was read, ``load_config``)."""
    ev = cfg.eval
    if ev.iters < 1:
        raise UserError(f"eval.iters must be >= 1, got {ev.iters}")
    try:
        resolve_stride(ev.kernel_size, ev.stride)
    except ValueError as exc:
        raise UserError(f"eval.kernel_size/eval.stride: {exc}") from None


# --------------------------------------------------------------------------------------------
# The evaluation loop
# --------------------------------------------------------------------------------------------


@dataclass
class SequenceResult:
    """Metrics of one sequence (empty when it has no ground truth)."""

    name: str
    frames: int
    metrics: dict[str, float] = field(default_factory=dict)
    zero_metrics: dict[str, float] = field(default_factory=dict)
    flag_frames: dict[str, int] = field(default_factory=dict)  # per subset (SUBSETS): frames in it
    flag_metrics: dict[str, dict[str, float]] = field(default_factory=dict)  # per subset: metrics on them
    oracle_metrics: dict[str, float] = field(default_factory=dict)  # dropout keys of the neighbour oracle
    memory: dict[str, dict[str, float]] = field(default_factory=dict)  # read-out diagnostics

    @property
    def subset_metrics(self) -> dict[str, float]:
        """Every flag's metrics in one dict (their keys are distinct)."""
        return {k: v for metrics in self.flag_metrics.values() for k, v in metrics.items()}

    def to_json(self) -> dict[str, Any]:
        out = {"name": self.name, "frames": self.frames, "metrics": {**self.metrics, **self.subset_metrics}}
        for flag, count in self.flag_frames.items():
            if count:
                out[f"{flag}_frames"] = count
        if self.oracle_metrics:
            out["oracle_metrics"] = self.oracle_metrics
        if self.memory:
            out["memory"] = self.memory
        return out


def sequence_name(sample: dict, index: int) -> str:
    """``<dataset>/<sequence>`` from the sample's ``meta``; ``sequence_<index>`` without one."""
    meta = sample.get("meta") or {}
    dataset, seq = meta.get("dataset"), meta.get("sequence")
    if seq is None:
        return f"sequence_{index:04d}"
    return f"{dataset}/{seq}" if dataset else str(seq)


def check_sample(sample: dict, name: str) -> None:
    """Turn a malformed video into a one-line :class:`UserError` naming the sequence."""
    left, right = sample["left"], sample["right"]
    if left.shape != right.shape:
        raise UserError(
            f"sequence {name}: left and right video sizes differ: {tuple(left.shape)} vs "
            f"{tuple(right.shape)}"
        )
    if left.dim() != 4 or left.shape[1] != 3:
        raise UserError(f"sequence {name}: expected (T, 3, H, W) frames, got {tuple(left.shape)}")
    if "disparity" in sample and sample["disparity"].shape[-2:] != left.shape[-2:]:
        raise UserError(
            f"sequence {name}: disparity {tuple(sample['disparity'].shape)} does not match the "
            f"images {tuple(left.shape)}"
        )


def evaluate_predictor(
    predictor: Predictor,
    dataset: Any,
    tepe: str = "signed",
    max_sequences: int = -1,
    prediction_dir: Optional[Path] = None,
    save_all: bool = False,
    desc: str = "eval",
    abs_disparity: bool = False,
) -> list[SequenceResult]:
    """Run ``predictor`` over every sequence of ``dataset`` and score it.

    Args:
        predictor: ``(T, 3, H, W), (T, 3, H, W) -> (T, 1, H, W)``.
        dataset: indexable samples with ``left``, ``right`` and optionally ``disparity``,
            ``valid``, ``meta`` (docs/data.md).
        tepe: passed to :func:`sequence_metrics`.
        max_sequences: evaluate only the first n sequences (-1 = all).
        prediction_dir: where predictions are saved as ``<name>.npy`` (float16, ``(T, H, W)``):
            those of sequences without ground truth always, all of them with ``save_all``.
        abs_disparity: score (and save) ``|prediction|``, as the releases' test loops do.
    """
    total = len(dataset)
    count = total if max_sequences < 0 else min(total, max_sequences)
    bar = tqdm(range(count), desc=desc, unit="seq", dynamic_ncols=True, leave=False)
    try:
        return _score_all(bar, predictor, dataset, tepe, prediction_dir, save_all, abs_disparity)
    finally:
        bar.close()


def _score_all(
    bar: Any,
    predictor: Predictor,
    dataset: Any,
    tepe: str,
    prediction_dir: Optional[Path],
    save_all: bool,
    abs_disparity: bool = False,
) -> list[SequenceResult]:
    results: list[SequenceResult] = []
    for index in bar:
        sample = _load(dataset, index)
        name = sequence_name(sample, index)
        check_sample(sample, name)
        pred = predictor(sample["left"], sample["right"]).float().cpu()
        if abs_disparity:
            pred = pred.abs()
        frames = int(sample["left"].shape[0])
        if tuple(pred.shape) != (frames, 1, *sample["left"].shape[-2:]):
            raise RuntimeError(f"{name}: predictor returned {tuple(pred.shape)} for {frames} frames")
        result = SequenceResult(name, frames)
        has_gt = "disparity" in sample and "valid" in sample
        if has_gt:
            gt, valid = sample["disparity"].float().cpu(), sample["valid"].cpu()
            result.metrics = sequence_metrics(pred, gt, valid, tepe=tepe)
            result.zero_metrics = zero_prediction_metrics(gt, valid, tepe=tepe)
            _score_flags(result, sample, pred, gt, valid)
            bar.set_postfix(epe=f"{result.metrics['disp_epe_mean']:.3f}")
        if hasattr(predictor, "pop_memory"):
            result.memory = predictor.pop_memory()
        if prediction_dir is not None and (save_all or not has_gt):
            prediction_dir.mkdir(parents=True, exist_ok=True)
            np.save(prediction_dir / f"{_safe_name(name)}.npy", pred[:, 0].numpy().astype(np.float16))
        results.append(result)
    return results


#: the frame subsets scored apart: each flag, and the frames without any (see frame_subsets)
SUBSETS = (*FRAME_FLAGS, "clean")


def frame_subsets(sample: dict) -> dict[str, torch.Tensor]:
    """(T,) bool masks of a sample's frame subsets: each flag of ``FRAME_FLAGS`` it carries, and
    ``clean``, the frames without any flag (the dropped frames' reference: the difference is what
    losing a frame's own stereo signal costs). Empty for data without flags."""
    subsets = {flag: torch.as_tensor(sample[flag]).bool() for flag in FRAME_FLAGS if flag in sample}
    if subsets:
        subsets["clean"] = ~torch.stack(list(subsets.values())).any(0)
    return subsets


def _score_flags(result: SequenceResult, sample: dict, pred: torch.Tensor, gt: torch.Tensor,
                 valid: torch.Tensor) -> None:
    """Metrics on the frame subsets (:func:`frame_subsets`): degraded-frame and clean-frame EPE;
    dropout-frame EPE and TEPE (the pairs that contain one), and the same for the oracle that
    copies the previous clean frame's GT."""
    subsets = frame_subsets(sample)
    for name, flags in subsets.items():
        result.flag_frames[name] = int(flags.sum())
    for name, prefix in (("degraded", DEGRADED_EPE_PREFIX), ("clean", CLEAN_EPE_PREFIX)):
        if name in subsets:
            result.flag_metrics[name] = frame_subset_metrics(pred, gt, valid, subsets[name], prefix)
    if "dropout" in subsets:
        flags = subsets["dropout"]

        def scores(p: torch.Tensor, m: torch.Tensor) -> dict[str, float]:
            return {**frame_subset_metrics(p, gt, m, flags, DROPOUT_EPE_PREFIX),
                    **transition_subset_metrics(p, gt, m, flags, DROPOUT_TEPE_PREFIX)}

        result.flag_metrics["dropout"] = scores(pred, valid)
        if bool(flags.any()):
            result.oracle_metrics = scores(*previous_frame_oracle(gt, valid, flags))


def _load(dataset: Any, index: int) -> dict:
    """``dataset[index]``; an unreadable sequence is a user error naming it, never skipped."""
    from ppmstereo.data import DatasetFormatError

    try:
        return dataset[index]
    except DatasetFormatError as exc:
        raise UserError(f"test sequence {index} cannot be read: {exc}") from exc


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------------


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


def _build_test_dataset(cfg: DictConfig) -> Any:
    """``build_dataset(cfg.data, "test")``; its config and format errors become user errors."""
    from ppmstereo.data import build_dataset

    try:
        dataset = build_dataset(cfg.data, "test")
    except ValueError as exc:  # unknown dataset/split, bad dataset tree (DatasetFormatError)
        raise UserError(f"cannot build the test datasets: {exc}") from exc
    if len(dataset) == 0:
        raise UserError(f"the test datasets {[s.name for s in cfg.data.test]} hold no sequences")
    return dataset


def run_evaluation(cfg: DictConfig, dataset: Any = None, model_keys: Sequence[str] = ()) -> dict[str, Any]:
    """Evaluate ``cfg.eval.method`` on ``build_dataset(cfg.data, "test")`` and write the results.

    Args:
        cfg: the resolved config. For ``method=model`` the weights come from ``cfg.checkpoint``
            (default: the newest ``<run.dir>/*/checkpoints/last.pt``).
        dataset: an already built test dataset to reuse (e.g. across baselines); built from
            ``cfg.data`` when ``None``.
        model_keys: the ``model.*`` keys the user gave (relative to ``model``), applied to the
            checkpoint's model when it still loads strictly (``evaluation/model_keys.py``).

    Returns:
        ``sequences`` (per-sequence ``name``, ``frames``, ``metrics``), ``aggregate``,
        ``zero_tepe`` (aggregate TEPE of the all-zero prediction, ``None`` without frame pairs),
        ``zero_aggregate``, ``num_sequences``, ``num_frames``, ``num_without_gt``,
        ``output_dir``, ``method``, ``checkpoint``, ``columns``, ``protocol``, and
        ``model_keys`` (``{"model.<key>": {"checkpoint": old, "evaluated": new}}``) when a
        given key changed the model.
    """
    validate_eval_config(cfg)
    with flush_denormals(cfg.eval.flush_denormal and computes_on_cpu(cfg.eval.device)):  # ppmstereo/runtime.py
        return _run_evaluation(cfg, dataset, model_keys)


def _run_evaluation(cfg: DictConfig, dataset: Any, model_keys: Sequence[str]) -> dict[str, Any]:
    ev = cfg.eval
    checkpoint = resolve_checkpoint(cfg) if ev.method == "model" else None
    device = resolve_device(ev.device, option="eval.device")
    out_dir = default_output_dir(cfg, checkpoint)
    existing = out_dir / "result_eval.json"
    if existing.exists() and not ev.overwrite:
        raise UserError(f"{existing} exists (an earlier evaluation): eval.overwrite=true replaces it, "
                        "eval.output_dir=DIR writes elsewhere")
    if dataset is None:
        dataset = _build_test_dataset(cfg)
    model, applied, label = None, {}, METHOD_LABELS.get(ev.method, ev.method)
    if ev.method == "model":  # the checkpoint is read once: its weights, config and records
        from ppmstereo.checkpoint import load_checkpoint
        from ppmstereo.model_loading import payload_label

        payload = load_checkpoint(checkpoint)
        model, applied = load_evaluated_model(cfg, device, checkpoint, model_keys, payload)
        label = payload_label(payload, ev.use_ema)
        del payload
    predictor = build_predictor(cfg, device, checkpoint, model=model)

    results = evaluate_predictor(
        predictor,
        dataset,
        tepe=ev.tepe,
        max_sequences=ev.max_sequences,
        prediction_dir=out_dir / "predictions",
        save_all=ev.save_predictions,
        desc=f"eval {ev.method}",
        abs_disparity=ev.abs_disparity and ev.method == "model",
    )
    dropout = any(r.flag_frames.get("dropout") for r in results)
    columns = eval_columns(ev.columns, ev.tepe, dropout)
    summary = summarize(cfg, results, len(dataset), out_dir, checkpoint, columns, label)
    if applied:
        summary["model_keys"] = applied
    report = format_report(summary, results, columns)
    print(report)
    write_results(out_dir, summary, report)
    print(f"wrote {out_dir / 'result_eval.json'} and {out_dir / 'results.md'}\n")
    return summary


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


def evaluate_with_baselines(cfg: DictConfig, model_keys: Sequence[str] = ()) -> dict[str, Any]:
    """``run_evaluation`` for ``cfg.eval.method`` and, for the model with ``eval.baselines``, also
    SGBM fair and plain on the same data; prints and writes a comparison table.

    Returns:
        ``{method: run_evaluation(...) result}`` for every method run, plus ``"comparison"``
        (the markdown table) when baselines ran.
    """
    validate_eval_config(cfg)
    if cfg.eval.method != "model" or not cfg.eval.baselines:
        return {cfg.eval.method: run_evaluation(cfg, model_keys=model_keys)}
    checkpoint = resolve_checkpoint(cfg)  # fail before any work if there is none
    cfg = with_updates(cfg, {"checkpoint": str(checkpoint)})
    dataset = _build_test_dataset(cfg)
    out = {"model": run_evaluation(cfg, dataset, model_keys)}
    model_dir = Path(out["model"]["output_dir"])
    for method in BASELINES:
        sub = with_updates(
            # the model's result was allowed into model_dir: its baselines there follow it
            cfg, {"eval.method": method, "eval.output_dir": str(model_dir / "baselines" / method),
                  "eval.overwrite": True}
        )
        out[method] = run_evaluation(sub, dataset)
    columns = eval_columns(cfg.eval.columns, cfg.eval.tepe, "num_dropout_frames" in out["model"])
    out["comparison"] = format_comparison(out, columns)
    print(out["comparison"])
    write_comparison(model_dir, out)
    return out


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

__all__ = [
    "BASELINES",
    "METHODS",
    "SequenceResult",
    "build_predictor",
    "load_evaluated_model",
    "default_output_dir",
    "evaluate_predictor",
    "evaluate_with_baselines",
    "format_comparison",
    "format_report",
    "markdown_table",
    "COLUMNS",
    "eval_columns",
    "resolve_checkpoint",
    "run_evaluation",
    "sequence_name",
]
