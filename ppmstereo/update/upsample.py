"""Upsampling of the 2-channel flow to full resolution (RAFT's convex combination, as released).

* :func:`convex_upsample_2d`: each fine pixel is a softmax-weighted mix of the 3x3 coarse
  neighbours of its cell (RAFT, DynamicStereo).
* :func:`convex_upsample_3d`: the same over the 3x3x3 spatio-temporal neighbours (PPMStereo's
  ``convex_upsample_3d``), zero-padded in T, h and w.
* :func:`resize_flow`: bilinear, ``align_corners=True``, values times the size ratio (the coarse
  stages' x2 / x4 after the convex step, and the hand-off between scales).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def _neighbours(x: Tensor, temporal: bool) -> Tensor:
    """Zero-padded 3x3 (or 3x3x3) neighbours, row-major over (dt, dy, dx).

    x: (B, C, T, h, w) -> (B, C, taps, T, h, w).
    """
    t, h, w = x.shape[2:]
    p = F.pad(x, (1, 1, 1, 1, 1, 1) if temporal else (1, 1, 1, 1))
    shifts = [(dt, dy, dx) for dt in (range(3) if temporal else (0,)) for dy in range(3) for dx in range(3)]
    return torch.stack([p[:, :, dt:dt + t, dy:dy + h, dx:dx + w] for dt, dy, dx in shifts], dim=2)


def _convex(flow: Tensor, mask: Tensor, factor: int, temporal: bool) -> Tensor:
    b, c, t, h, w = flow.shape
    taps = 27 if temporal else 9
    if mask.shape != (b, taps * factor * factor, t, h, w):
        raise ValueError(f"mask must be {(b, taps * factor * factor, t, h, w)}, got {tuple(mask.shape)}")
    # Flat pixels (a copy only for convex2d's frame-major mask), one weighted tap sum per channel:
    # forward + backward at the tiny preset's training size went from 30 to 11 ms (2 threads)
    # against one 8-D broadcast over all channels; same result, same summation order.
    weights = torch.softmax(mask.reshape(b, taps, factor * factor, t * h * w), dim=1)
    nb = _neighbours(factor * flow, temporal).view(b, c, taps, 1, t * h * w)
    up = torch.stack([(weights * nb[:, i]).sum(dim=1) for i in range(c)], dim=1)  # (B, C, f², T h w)
    up = up.view(b, c, factor, factor, t, h, w)
    return up.permute(0, 1, 4, 5, 2, 6, 3).reshape(b, c, t, factor * h, factor * w)


def convex_upsample_2d(flow: Tensor, mask: Tensor, factor: int = 4) -> Tensor:
    """flow (B, C, T, h, w), mask (B, 9 f², T, h, w) -> (B, C, T, f h, f w); values times f."""
    return _convex(flow, mask, factor, temporal=False)


def convex_upsample_3d(flow: Tensor, mask: Tensor, factor: int = 4) -> Tensor:
    """flow (B, C, T, h, w), mask (B, 27 f², T, h, w) -> (B, C, T, f h, f w); values times f."""
    return _convex(flow, mask, factor, temporal=True)


def resize_flow(flow: Tensor, size: tuple[int, int]) -> Tensor:
    """Bilinear (aligned corners) resize of (N, C, h, w) to ``size``, values times ``size[0] / h``."""
    if tuple(flow.shape[-2:]) == tuple(size):
        return flow
    scale = size[0] / flow.shape[-2]
    return scale * F.interpolate(flow, size=size, mode="bilinear", align_corners=True)
