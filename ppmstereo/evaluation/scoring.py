"""Scoring: every method's predictor over the test sequences, the same loop for the model and the
baselines (docs/protocol.md). Each sequence with ground truth is scored, the zero prediction beside
it (the reference TEPE is read against), and the frame subsets apart (degraded, dropout, clean).

A predictor maps ``(T, 3, H, W), (T, 3, H, W) -> (T, 1, H, W)``
(:data:`ppmstereo.evaluation.inference.Predictor`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from tqdm import tqdm

from ppmstereo.data.base import FRAME_FLAGS
from ppmstereo.errors import UserError
from ppmstereo.evaluation.inference import Predictor
from ppmstereo.evaluation.metrics import (
    CLEAN_EPE_PREFIX,
    DEGRADED_EPE_PREFIX,
    DROPOUT_EPE_PREFIX,
    DROPOUT_TEPE_PREFIX,
    frame_subset_metrics,
    previous_frame_oracle,
    sequence_metrics,
    transition_subset_metrics,
    zero_prediction_metrics,
)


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


__all__ = ["SUBSETS", "SequenceResult", "check_sample", "evaluate_predictor", "frame_subsets", "sequence_name"]
