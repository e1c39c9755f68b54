"""Convex upsampling x4 (RAFT §3.3) in 2-D, and the released code's 3-D (space-time) variant.

Each fine pixel is a convex combination (softmax weights predicted from the GRU hidden state) of
the 3x3 coarse neighbours (``convex2d``) or of the 3x3x3 spatio-temporal neighbours
(``convex3d``), with zero padding at the borders. Disparity values are scaled by the factor.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

UPSAMPLE_MODES = ("convex2d", "convex3d")


def _neighbours_2d(x: Tensor) -> Tensor:
    """(N, 1, h, w) -> (N, 9, h, w) 3x3 neighbourhood, zero padded."""
    n, _, h, w = x.shape
    return F.unfold(x, 3, padding=1).view(n, 9, h, w)


def _neighbours_3d(x: Tensor, frames: int) -> Tensor:
    """(B*T, 1, h, w) -> (B*T, 27, h, w) 3x3x3 neighbourhood (frames t-1, t, t+1), zero padded."""
    n, _, h, w = x.shape
    x5 = F.pad(x.view(n // frames, frames, 1, h, w), (0, 0, 0, 0, 0, 0, 1, 1))
    return torch.cat([_neighbours_2d(x5[:, dt : dt + frames].reshape(n, 1, h, w)) for dt in range(3)], 1)


class ConvexUpsampler(nn.Module):
    """Mask head on the GRU hidden state + convex combination: (N, 1, h, w) -> (N, 1, f h, f w).

    Args:
        hidden_dim: channels of ``net``.
        mask_hidden: width of the mask head.
        factor: upsampling factor (4: from the working scale of the update block).
        mode: ``convex2d`` (paper) or ``convex3d`` (released code).
    """

    def __init__(self, hidden_dim: int, mask_hidden: int, factor: int = 4, mode: str = "convex2d") -> None:
        super().__init__()
        if mode not in UPSAMPLE_MODES:
            raise ValueError(f"unknown upsample mode {mode!r}; expected one of {UPSAMPLE_MODES}")
        self.factor, self.mode = factor, mode
        self.neighbours = 9 if mode == "convex2d" else 27
        self.mask = nn.Sequential(
            nn.Conv2d(hidden_dim, mask_hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(mask_hidden, factor * factor * self.neighbours, 1),
        )

    def forward(self, net: Tensor, disp: Tensor, frames: int) -> Tensor:
        """net (B*T, hidden, h, w), disp (B*T, 1, h, w) -> (B*T, 1, f h, f w)."""
        n, _, h, w = disp.shape
        f, k = self.factor, self.neighbours
        mask = 0.25 * self.mask(net)  # RAFT's 0.25: a softer initial softmax
        mask = torch.softmax(mask.view(n, k, f, f, h, w), dim=1)
        x = f * disp
        nb = _neighbours_2d(x) if self.mode == "convex2d" else _neighbours_3d(x, frames)
        up = (mask * nb.view(n, k, 1, 1, h, w)).sum(1)  # (N, f, f, h, w)
        return up.permute(0, 3, 1, 4, 2).reshape(n, 1, h * f, w * f)


def resize_to(x: Tensor, size: tuple[int, int], scale_values: bool) -> Tensor:
    """Bilinear resize of (N, 1, h, w) to ``size``; disparities are scaled by the width ratio."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    ratio = size[1] / x.shape[-1]
    out = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    return out * ratio if scale_values else out
