"""Position encodings: 2-D sine (LoFTR / DynamicStereo SST) and 1-D temporal interpolation."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def sine_position_encoding_2d(channels: int, height: int, width: int, device, dtype) -> Tensor:
    """2-D sinusoidal encoding (1, C, h, w): channels cycle sin(x), cos(x), sin(y), cos(y).

    Computed on the fly, so it has no maximum size. ``channels`` must be a multiple of 4.
    """
    if channels % 4:
        raise ValueError(f"sine position encoding needs channels % 4 == 0, got {channels}")
    quarter = channels // 4
    div = torch.exp(
        torch.arange(quarter, device=device, dtype=torch.float32) * (-math.log(10000.0) / quarter)
    )
    y = torch.arange(1, height + 1, device=device, dtype=torch.float32).view(1, height, 1)
    x = torch.arange(1, width + 1, device=device, dtype=torch.float32).view(1, 1, width)
    div = div.view(quarter, 1, 1)
    pe = torch.stack(
        [
            torch.sin(x * div).expand(quarter, height, width),
            torch.cos(x * div).expand(quarter, height, width),
            torch.sin(y * div).expand(quarter, height, width),
            torch.cos(y * div).expand(quarter, height, width),
        ],
        dim=1,
    )  # (quarter, 4, h, w): interleave so that channel 4i + k holds component k
    return pe.reshape(1, channels, height, width).to(dtype)


def interpolate_time(embedding: Tensor, frames: int) -> Tensor:
    """Resample a learned (1, T0, C) time embedding to (1, frames, C) by nearest neighbour.

    Nearest, as the released DynamicStereo / PPMStereo (``F.interpolate(mode="nearest")`` along
    time); ``frames == T0`` returns it unchanged.
    """
    if embedding.shape[1] == frames:
        return embedding
    out = F.interpolate(embedding.transpose(1, 2), size=frames, mode="nearest")
    return out.transpose(1, 2)
