"""Play: score weights and temporal position encoding (paper §3.6 "Play", Algorithm 1 l. 9-11).

    S̄_{t,m} = S_{t,m} / sum_{m' in I_t} S_{t,m'}      (``weights: sum``; released: S / mean S)
    q_t   <- q_t + P_t
    k'_m  <- S̄_{t,m} * k_m + P_m                       for m in I_t

``P`` is a learned table sized to the training clip length (``pe_frames``) and linearly
interpolated to other lengths, or the released code's fixed sinusoid over positions t/(T-1).
"""

from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.spec.choices import WEIGHT_MODES  # noqa: F401  (re-exported)

_EPS = 1e-6


def weights_sum(scores: Tensor, mask: Tensor) -> Tensor:
    """``sum`` (paper): S / ΣS over the picked frames, weights sum to 1. Scores are clamped at 0
    first: S can be negative when the confidence term is off and the similarity is negative, and
    a sign flip of a key would invert its attention. A row whose scores sum to ~0 is uniform."""
    n = mask.sum(dim=-1, keepdim=True).clamp_min(1.0)
    s = scores.clamp_min(0.0) * mask
    total = s.sum(dim=-1, keepdim=True)
    degenerate = total <= _EPS
    return torch.where(degenerate, mask, s) / torch.where(degenerate, n, total)


def weights_mean(scores: Tensor, mask: Tensor) -> Tensor:
    """``mean`` (the released code): S / mean S per query, weights average to 1, no clamp (the
    release's mean over the whole batch couples batch elements and is not reproduced). A mean of
    ~0 would divide by zero there: uniform weights here."""
    n = mask.sum(dim=-1, keepdim=True).clamp_min(1.0)
    s = scores * mask
    total = s.sum(dim=-1, keepdim=True)
    degenerate = total.abs() <= _EPS
    return torch.where(degenerate, mask, s * n / torch.where(degenerate, n, total))


#: ``memory.weights`` -> its function ``(scores (B, T, K), mask (B, T, K)) -> weights``; ``none``: off
WEIGHT_FUNCTIONS = {"sum": weights_sum, "mean": weights_mean, "none": None}


def slot_mask(scores: Tensor, valid: Optional[Tensor]) -> Tensor:
    """(B, T, K) 1 on the used slots (all of them when ``valid`` is None), in ``scores``' dtype."""
    return torch.ones_like(scores) if valid is None else valid.to(scores.dtype)


def play_weights(scores: Tensor, valid: Optional[Tensor] = None, mode: str = "sum") -> Tensor:
    """Normalised key weights over the picked frames of each query (:data:`WEIGHT_FUNCTIONS`).

    Args:
        scores: (B, T, K) QAM scores of the picked frames.
        valid: (B, T, K) bool or None.
        mode: ``sum`` or ``mean``.
    Returns:
        (B, T, K) weights, 0 on invalid slots.
    """
    fn = WEIGHT_FUNCTIONS.get(mode)
    if fn is None:
        raise ValueError(f"weights must be one of sum, mean; got {mode!r}")
    return fn(scores, slot_mask(scores, valid))


class LearnedTemporalPE(nn.Module):
    """Learned temporal PE table ``(frames, dim)`` linearly interpolated to any clip length."""

    def __init__(self, frames: int, dim: int, init_std: float = 0.02) -> None:
        super().__init__()
        if frames < 1:
            raise ValueError(f"pe_frames must be >= 1, got {frames}")
        if init_std < 0:
            raise ValueError(f"pe_init_std must be >= 0, got {init_std}")
        self.frames = frames
        self.dim = dim
        # Small random init so frames are distinguishable before training (a zero table would
        # still get a gradient, but starts as "no position"). Neither paper nor release gives
        # one; ``memory.pe_init_std`` sets it.
        self.table = nn.Parameter(torch.randn(frames, dim) * init_std)

    def forward(self, frames: int) -> Tensor:
        """(frames, dim) encoding; endpoints of the table map to the first and last frame."""
        if frames == self.frames:
            return self.table
        table = self.table.t()[None]  # (1, dim, F)
        if self.frames == 1:
            return self.table.expand(frames, self.dim)
        out = F.interpolate(table, size=frames, mode="linear", align_corners=True)
        return out[0].t()


class SinusoidTemporalPE(nn.Module):
    """Released code's fixed PE: interleaved sin/cos (base 10000) over positions t/(T-1).

    T = 1 would divide 0 by 0 there; here the single frame sits at position 0.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, frames: int) -> Tensor:
        pos = torch.arange(frames, dtype=torch.float32) / max(frames - 1, 1)
        div = torch.exp(torch.arange(0, self.dim, 2, dtype=torch.float32) * (-math.log(10000.0) / self.dim))
        ang = pos[:, None] * div[None, :]  # (T, ceil(dim/2))
        pe = torch.zeros(frames, self.dim)
        pe[:, 0::2] = torch.sin(ang)
        pe[:, 1::2] = torch.cos(ang[:, : self.dim // 2])
        return pe
