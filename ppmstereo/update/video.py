"""The two layouts of a feature video: frames in the batch (2-D layers) or as a depth axis (3-D)."""

from __future__ import annotations

from torch import Tensor


def to_video(x: Tensor, frames: int) -> Tensor:
    """(B*T, C, h, w) -> (B, C, T, h, w)."""
    return x.unflatten(0, (-1, frames)).transpose(1, 2)


def from_video(x: Tensor) -> Tensor:
    """(B, C, T, h, w) -> (B*T, C, h, w)."""
    return x.transpose(1, 2).flatten(0, 1)
