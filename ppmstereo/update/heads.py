"""Heads of the update block: 3-D flow head, convex-upsampling masks, confidence head."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ppmstereo.update.conv3d import Conv3d
from ppmstereo.update.upsample import convex_upsample_2d, convex_upsample_3d
from ppmstereo.update.video import from_video, to_video

from ppmstereo.spec.choices import MASK_KINDS  # noqa: E402,F401  (one table of every config choice)


class FlowHead3D(nn.Module):
    """Δflow from the hidden state: Conv3d 3x3x3 -> ReLU -> Conv3d 3x3x3 to 2 channels (x, y).

    (B, hidden_dim, T, h, w) -> (B, 2, T, h, w). ``kernel_t`` = 1 makes both kernels 1x3x3, per
    frame (ours: the temporally blind control).
    """

    def __init__(self, hidden_dim: int, mid_channels: int = 256, kernel_t: int = 3) -> None:
        super().__init__()
        if kernel_t not in (1, 3):
            raise ValueError(f"flow head kernel_t must be 1 or 3, got {kernel_t}")
        size, pad = (kernel_t, 3, 3), (kernel_t // 2, 1, 1)
        self.conv1 = Conv3d(hidden_dim, mid_channels, size, padding=pad)
        self.conv2 = Conv3d(mid_channels, 2, size, padding=pad)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, net: Tensor) -> Tensor:
        return self.conv2(self.relu(self.conv1(net)))


class ConvexMask(nn.Module):
    """Convex-upsampling weights from the hidden state, scaled by 0.25 (RAFT: balances gradients).

    ``convex2d``: Conv2d 3x3 -> ReLU -> 1x1 to ``9 f²`` (RAFT, DynamicStereo);
    ``convex3d``: Conv3d 3x3x3 -> ReLU -> 1x1x1 to ``27 f²`` (PPMStereo's ``mask_3d``).
    (B, hidden_dim, T, h, w) -> (B, taps f², T, h, w).
    """

    def __init__(self, hidden_dim: int, mid_channels: int, factor: int = 4, kind: str = "convex2d") -> None:
        super().__init__()
        if kind not in MASK_KINDS:
            raise ValueError(f"upsample must be one of {MASK_KINDS}, got {kind!r}")
        self.kind, self.factor = kind, factor
        self.taps = 9 if kind == "convex2d" else 27
        conv = nn.Conv2d if kind == "convex2d" else Conv3d
        self.conv1 = conv(hidden_dim, mid_channels, 3, padding=1)
        self.conv2 = conv(mid_channels, self.taps * factor * factor, 1)
        self.relu = nn.ReLU(inplace=True)

    def upsample(self, flow: Tensor, mask: Tensor, frames: int) -> Tensor:
        """Convex x``factor`` of a (B*T, C, h, w) flow with this head's ``mask`` -> (B*T, C, f h, f w),
        values times f: over the 3x3 neighbours of each frame (``convex2d``) or the 3x3x3
        spatio-temporal ones (``convex3d``)."""
        up = convex_upsample_3d if self.kind == "convex3d" else convex_upsample_2d
        return from_video(up(to_video(flow, frames), mask, self.factor))

    def forward(self, net: Tensor) -> Tensor:
        if self.kind == "convex3d":
            return 0.25 * self.conv2(self.relu(self.conv1(net)))
        b, c, t, h, w = net.shape
        x = net.transpose(1, 2).reshape(b * t, c, h, w)
        m = 0.25 * self.conv2(self.relu(self.conv1(x)))
        return m.view(b, t, -1, h, w).transpose(1, 2)


class ConfidenceHead(nn.Module):
    """u = σ(conv1x1(ReLU(conv3x3([net, v])))) in (0, 1), per pixel (the release's "uncertainty").

    Computed from the hidden state *before* this iteration's update and the values v (paper §3.6).
    (N, hidden_dim, h, w), (N, value_dim, h, w) -> (N, 1, h, w).
    """

    def __init__(self, hidden_dim: int, value_dim: int, mid_channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(hidden_dim + value_dim, mid_channels, 3, padding=1)
        self.conv2 = nn.Conv2d(mid_channels, 1, 1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, net: Tensor, v: Tensor) -> Tensor:
        return torch.sigmoid(self.conv2(self.relu(self.conv1(torch.cat([net, v], dim=1)))))
