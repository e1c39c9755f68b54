"""Disparity-video metrics: pure tensor-in, dict-out functions (docs/protocol.md).

Definitions follow DynamicStereo's ``eval_endpoint_error_sequence`` exactly, so numbers are
comparable with the paper's tables:

* ``p`` (prediction) and ``d`` (ground truth) are zeroed outside ``valid``; NaN/inf ground truth
  counts as invalid. ``e = |p - d|`` per pixel of all ``T`` frames. The prediction is used as
  given (our disparities are positive); DynamicStereo's ``|pred|`` only undid its sign convention.
* TEPE: for ``t = 0 .. T-2``, ``m'_t = m_t * m_{t+1}`` and
  ``e'_t = m'_t * |(p_t - p_{t+1}) - (d_t - d_{t+1})|`` at the same pixel (Eulerian, no warping).
* Every mean and every bad-k rate divides by the number of **non-zero** error entries
  (``count_nonzero``, clamped at 1e-5): exactly-zero errors leave the denominator.
  Bad-k rates are ``100 * #(e > k) / count_nonzero(e)`` in percent, for k in 0.5, 1, 2, 3.

Sequences are combined by :func:`aggregate`, a frame-count-weighted mean of the per-sequence
values (TEPE weighted by ``T`` too, not ``T - 1``), as DynamicStereo's ``aggregate_eval_results``.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import torch
from torch import Tensor

BAD_THRESHOLDS: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)
# DynamicStereo clamps the non-zero count so an all-zero error map gives 0, not NaN.
_MIN_COUNT = 1e-5

EPE_PREFIX = "disp_epe"
TEPE_PREFIX = "disp_temp_epe"
TEPE_ABS_PREFIX = "disp_temp_abs_epe"
DEGRADED_EPE_PREFIX = "disp_epe_degraded"  # EPE over the degraded frames only (synthetic)
DROPOUT_EPE_PREFIX = "disp_epe_dropout"  # EPE over the frames without stereo signal (the probe)
DROPOUT_TEPE_PREFIX = "disp_temp_epe_dropout"  # TEPE over the frame pairs that contain one
CLEAN_EPE_PREFIX = "disp_epe_clean"  # EPE over the probe's unflagged frames (the dropout EPE's reference)
from ppmstereo.spec.choices import TEPE_MODES  # noqa: E402,F401  (one table of every config choice)


def bad_key(prefix: str, threshold: float) -> str:
    """``bad_key("disp_epe", 1.0) == "disp_epe_bad_1px"``; 0.5 gives ``..._bad_0.5px``."""
    return f"{prefix}_bad_{threshold:g}px"


def _as_video(x: Tensor, name: str) -> Tensor:
    """``(T, 1, H, W)`` or ``(T, H, W)`` -> ``(T, H, W)``."""
    if x.dim() == 4 and x.shape[1] == 1:
        return x[:, 0]
    if x.dim() == 3:
        return x
    raise ValueError(f"{name} must be (T, 1, H, W) or (T, H, W), got {tuple(x.shape)}")


def error_summary(err: Tensor, prefix: str) -> dict[str, float]:
    """Mean and bad-k rates of a non-negative error map, over its non-zero entries.

    Args:
        err: any shape, already zero where the pixel does not count.
        prefix: key prefix, e.g. ``"disp_epe"``.
    """
    count = max(float(torch.count_nonzero(err)), _MIN_COUNT)
    out = {f"{prefix}_mean": float(err.double().sum()) / count}
    for k in BAD_THRESHOLDS:
        out[bad_key(prefix, k)] = 100.0 * float((err > k).sum()) / count
    return out


def sequence_metrics(
    pred: Tensor, gt: Tensor, valid: Tensor, tepe: str = "signed"
) -> dict[str, float]:
    """EPE, TEPE and their bad-k rates of one sequence.

    Args:
        pred: predicted disparity ``(T, 1, H, W)`` or ``(T, H, W)``.
        gt: ground-truth disparity, same shape; NaN/inf entries are invalid.
        valid: bool (or {0, 1} float, thresholded at 0.5) validity mask, same shape.
        tepe: ``"signed"`` (DynamicStereo; keys ``disp_temp_epe_*``), ``"abs"`` (Stereo Any
            Video's magnitude-only variant; keys ``disp_temp_abs_epe_*``) or ``"both"``.
            The magnitude-only error is ``e'_t = m'_t * ||p_t - p_{t+1}| - |d_t - d_{t+1}||``: it
            compares how *much* the disparity changed, ignoring the direction of the change, so
            it is never larger than the signed error.

    Returns:
        ``disp_epe_mean``, ``disp_epe_bad_{0.5,1,2,3}px`` and, when ``T >= 2``, the temporal keys
        selected by ``tepe``. With ``T == 1`` there is no frame pair, so the temporal keys are
        absent (never NaN); :func:`aggregate` then averages them over the sequences that have them.
    """
    if tepe not in TEPE_MODES:
        raise ValueError(f"tepe must be one of {TEPE_MODES}, got {tepe!r}")
    p, d, m = _as_video(pred, "pred"), _as_video(gt, "gt"), _as_video(valid, "valid")
    if not (p.shape == d.shape == m.shape):
        raise ValueError(
            f"pred, gt and valid must have one shape, got {tuple(pred.shape)}, "
            f"{tuple(gt.shape)}, {tuple(valid.shape)}"
        )
    p, d, m = _masked(p, d, m)

    out = error_summary((p - d).abs(), EPE_PREFIX)
    if p.shape[0] >= 2:
        if tepe in ("signed", "both"):
            out.update(error_summary(_temporal_error(p, d, m), TEPE_PREFIX))
        if tepe in ("abs", "both"):
            out.update(error_summary(_temporal_error(p, d, m, magnitude=True), TEPE_ABS_PREFIX))
    return out


def _masked(p: Tensor, d: Tensor, m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The module docstring's masking: ``(T, H, W)`` float32 pred and GT zeroed outside the bool
    mask ``valid & isfinite(gt)`` (a float mask is thresholded at 0.5), and that mask."""
    m = ((m > 0.5) if m.dtype != torch.bool else m) & torch.isfinite(d)
    zero = torch.zeros((), dtype=torch.float32, device=p.device)
    return torch.where(m, p.float(), zero), torch.where(m, d.float(), zero), m


def _temporal_error(p: Tensor, d: Tensor, m: Tensor, magnitude: bool = False) -> Tensor:
    """``(T-1, H, W)`` TEPE errors of masked videos (:func:`_masked`): ``|(p_t - p_{t+1}) -
    (d_t - d_{t+1})|``, or with ``magnitude`` ``||p_t - p_{t+1}| - |d_t - d_{t+1}||``, zero unless
    both frames are valid."""
    dp, dd = p[:-1] - p[1:], d[:-1] - d[1:]
    err = (dp.abs() - dd.abs()).abs() if magnitude else (dp - dd).abs()
    return torch.where(m[:-1] & m[1:], err, torch.zeros((), dtype=err.dtype, device=err.device))


def _subset_inputs(pred: Tensor, gt: Tensor, valid: Tensor, frames: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(T, H, W)`` float pred, gt zeroed outside the mask, bool mask, and ``(T,)`` bool frames."""
    p, d, m = _as_video(pred, "pred"), _as_video(gt, "gt"), _as_video(valid, "valid")
    frames = torch.as_tensor(frames)
    if frames.dim() != 1 or frames.shape[0] != p.shape[0] or not (p.shape == d.shape == m.shape):
        raise ValueError(
            f"need pred, gt, valid of one shape (T, ...) and frames (T,), got {tuple(pred.shape)}, "
            f"{tuple(gt.shape)}, {tuple(valid.shape)}, {tuple(frames.shape)}"
        )
    return (*_masked(p, d, m), frames.bool().to(p.device))


def frame_subset_metrics(
    pred: Tensor, gt: Tensor, valid: Tensor, frames: Tensor, prefix: str = DEGRADED_EPE_PREFIX
) -> dict[str, float]:
    """EPE and its bad-k rates over a subset of the frames (e.g. the degraded ones).

    The same definition as :func:`sequence_metrics`' EPE (zeroed outside ``valid``, divided by
    the non-zero entries), restricted to the frames where ``frames`` is True.

    Args:
        pred, gt, valid: as :func:`sequence_metrics`, ``(T, 1, H, W)`` or ``(T, H, W)``.
        frames: ``(T,)`` bool, the frames that count.
        prefix: key prefix (default ``disp_epe_degraded``: keys ``disp_epe_degraded_mean``,
            ``disp_epe_degraded_bad_{0.5,1,2,3}px``).
    Returns:
        The keys, or ``{}`` when no frame is selected (absent, never NaN).
    """
    p, d, _, frames = _subset_inputs(pred, gt, valid, frames)
    if not bool(frames.any()):
        return {}
    return error_summary((p - d).abs()[frames], prefix)


def transition_subset_metrics(
    pred: Tensor, gt: Tensor, valid: Tensor, frames: Tensor, prefix: str = DROPOUT_TEPE_PREFIX
) -> dict[str, float]:
    """TEPE (signed, as :func:`sequence_metrics`) over the frame pairs ``(t, t+1)`` of which at
    least one frame is selected: how a flagged frame's prediction jumps against its neighbours.

    Args: as :func:`frame_subset_metrics`. Returns ``{}`` when no pair contains a selected frame.
    """
    p, d, m, frames = _subset_inputs(pred, gt, valid, frames)
    pairs = frames[:-1] | frames[1:]
    if not bool(pairs.any()):
        return {}
    return error_summary(_temporal_error(p, d, m)[pairs], prefix)


def previous_frame_oracle(gt: Tensor, valid: Tensor, frames: Tensor) -> tuple[Tensor, Tensor]:
    """The oracle of the dropout probe: each selected frame takes the ground truth of the nearest
    earlier frame that is not selected (the answer the other frames hold).

    Args:
        gt, valid: ``(T, 1, H, W)`` or ``(T, H, W)``; frames: ``(T,)`` bool, frame 0 not selected.
    Returns:
        ``(prediction, valid)`` of gt's shape: the copied GT, and valid where both frames are.
    """
    frames = torch.as_tensor(frames).bool()
    if frames.dim() != 1 or frames.shape[0] != gt.shape[0] or bool(frames[0]):
        raise ValueError(f"frames must be (T,) = ({gt.shape[0]},) bool with frame 0 unselected, got {frames.tolist()}")
    source = torch.arange(gt.shape[0])
    for t in range(1, gt.shape[0]):
        if frames[t]:
            source[t] = source[t - 1]
    valid = valid.bool() if valid.dtype == torch.bool else valid > 0.5
    return gt[source], valid & valid[source]


def aggregate(results: Iterable[tuple[Mapping[str, float], int]]) -> dict[str, float]:
    """Frame-count-weighted mean of per-sequence metrics.

    ``value = sum_s metric_s * T_s / sum_s T_s``, per key, over the sequences that report the
    key (temporal keys are absent for one-frame sequences). TEPE is weighted by ``T_s`` as well,
    following DynamicStereo's ``aggregate_eval_results``.

    Args:
        results: ``(metrics, num_frames)`` per sequence.
    """
    sums: dict[str, float] = {}
    weights: dict[str, float] = {}
    for metrics, frames in results:
        if frames <= 0:
            raise ValueError(f"num_frames must be positive, got {frames}")
        for key, value in metrics.items():
            if value is None or (isinstance(value, float) and math.isnan(value)):
                continue
            sums[key] = sums.get(key, 0.0) + float(value) * frames
            weights[key] = weights.get(key, 0.0) + frames
    return {key: sums[key] / weights[key] for key in sums}


def zero_prediction_metrics(gt: Tensor, valid: Tensor, tepe: str = "signed") -> dict[str, float]:
    """Metrics of predicting zero everywhere: the reference that TEPE must be read against.

    TEPE alone rewards constant predictions (docs/protocol.md), so tables show this next to it.
    """
    return sequence_metrics(torch.zeros_like(gt, dtype=torch.float32), gt, valid, tepe=tepe)


__all__ = [
    "BAD_THRESHOLDS",
    "DEGRADED_EPE_PREFIX",
    "DROPOUT_EPE_PREFIX",
    "DROPOUT_TEPE_PREFIX",
    "CLEAN_EPE_PREFIX",
    "EPE_PREFIX",
    "TEPE_ABS_PREFIX",
    "TEPE_MODES",
    "TEPE_PREFIX",
    "aggregate",
    "bad_key",
    "error_summary",
    "frame_subset_metrics",
    "previous_frame_oracle",
    "sequence_metrics",
    "transition_subset_metrics",
    "zero_prediction_metrics",
]
