"""3-D separable ConvGRU (paper §3.4; DynamicStereo's ``SepConvGRU3D``, PPMStereo's ``SKSepConvGRU3D``).

Three GRU updates in a row on ``(B, C, T, h, w)`` tensors, one per axis: horizontal ``(1, 1, k)``,
vertical ``(1, k, 1)``, temporal ``(k, 1, 1)``; zero padding in every axis (also in time). Each
update is the standard ConvGRU: ``z = σ(conv_z[h, x])``, ``r = σ(conv_r[h, x])``,
``q = tanh(conv_q[r h, x])``, ``h = (1 - z) h + z q``.

The released PPMStereo widens the horizontal gates z and r to two layers, ``(1,1,15)`` -> GELU ->
``(1,1,5)`` (its "SK" GRU), while q keeps one ``(1,1,5)`` conv: ``horizontal=(15, 5)``.
DynamicStereo uses single convs everywhere: ``horizontal=(5,)``.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn

AXES = ("horizontal", "vertical", "temporal")


def _conv(axis: str, in_channels: int, out_channels: int, kernel: int) -> nn.Conv3d:
    size = {"horizontal": (1, 1, kernel), "vertical": (1, kernel, 1), "temporal": (kernel, 1, 1)}[axis]
    return nn.Conv3d(in_channels, out_channels, size, padding=tuple(s // 2 for s in size))


class AxisGRU(nn.Module):
    """One ConvGRU update along one axis.

    Args:
        axis: one of ``AXES``.
        hidden_dim, input_dim: channels of h and x.
        kernels: z/r gate kernels; two entries make them two convs with a GELU between. q uses the
            last entry.
    """

    def __init__(self, axis: str, hidden_dim: int, input_dim: int, kernels: Sequence[int]) -> None:
        super().__init__()
        if axis not in AXES or len(kernels) not in (1, 2):
            raise ValueError(f"axis must be one of {AXES} and kernels 1 or 2 sizes, got {axis!r}, {list(kernels)}")
        c = hidden_dim + input_dim

        def gate() -> nn.Module:
            if len(kernels) == 1:
                return _conv(axis, c, hidden_dim, kernels[0])
            return nn.Sequential(
                _conv(axis, c, hidden_dim, kernels[0]), nn.GELU(), _conv(axis, hidden_dim, hidden_dim, kernels[1])
            )

        self.z = gate()
        self.r = gate()
        self.q = _conv(axis, c, hidden_dim, kernels[-1])

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        """h (B, hidden, T, h, w), x (B, input, T, h, w) -> new h."""
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.z(hx))
        r = torch.sigmoid(self.r(hx))
        q = torch.tanh(self.q(torch.cat([r * h, x], dim=1)))
        return (1 - z) * h + z * q


class SeparableConvGRU3D(nn.Module):
    """Horizontal, vertical then temporal ConvGRU updates.

    Args:
        hidden_dim: channels of the hidden state ``net``.
        input_dim: channels of the GRU input.
        horizontal: z/r kernels along W (``(5,)`` DynamicStereo, ``(15, 5)`` PPMStereo).
        vertical, temporal: kernel sizes along H and T.
    """

    def __init__(self, hidden_dim: int, input_dim: int, horizontal: Sequence[int] = (5,),
                 vertical: int = 5, temporal: int = 5) -> None:
        super().__init__()
        self.horizontal = AxisGRU("horizontal", hidden_dim, input_dim, horizontal)
        self.vertical = AxisGRU("vertical", hidden_dim, input_dim, (vertical,))
        self.temporal = AxisGRU("temporal", hidden_dim, input_dim, (temporal,))
        self.hidden_dim, self.input_dim = hidden_dim, input_dim

    def forward(self, h: Tensor, x: Tensor) -> Tensor:
        """h (B, hidden_dim, T, h, w), x (B, input_dim, T, h, w) -> (B, hidden_dim, T, h, w)."""
        if h.shape[1] != self.hidden_dim or x.shape[1] != self.input_dim or h.shape[2:] != x.shape[2:]:
            raise ValueError(
                f"GRU expects h (B, {self.hidden_dim}, T, h, w) and x (B, {self.input_dim}, T, h, w), "
                f"got {tuple(h.shape)} and {tuple(x.shape)}"
            )
        for step in (self.horizontal, self.vertical, self.temporal):
            h = step(h, x)
        return h
