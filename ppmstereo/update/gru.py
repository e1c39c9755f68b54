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

from typing import Optional, Sequence

import torch
from torch import Tensor, nn

from ppmstereo.update.conv3d import Conv3d, conv3d

AXES = ("horizontal", "vertical", "temporal")


def _conv(axis: str, in_channels: int, out_channels: int, kernel: int) -> Conv3d:
    size = {"horizontal": (1, 1, kernel), "vertical": (1, kernel, 1), "temporal": (kernel, 1, 1)}[axis]
    return Conv3d(in_channels, out_channels, size, padding=tuple(s // 2 for s in size))


def _part(conv: Conv3d, start: int, stop: int, x: Tensor, bias: bool) -> Tensor:
    """The share of ``conv`` computed from input channels [start, stop) only: conv_{part}(x)."""
    w = conv.weight[:, start:stop]
    return conv3d(x, w, conv.bias if bias else None, conv.padding)


class AxisGRU(nn.Module):
    """One ConvGRU update along one axis.

    The first conv of each gate is linear in ``[h, x]``, so it is computed as
    ``conv_h(h) + conv_x(x)``: no concatenated copy, and the share of a *static* leading part of
    x (the context ``inp``, unchanged over the iterations of a scale) can be computed once per
    scale (:meth:`static_share`) and reused. Parameters keep the released layout (one conv over
    ``[h, x]`` per gate).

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
        self.hidden_dim = hidden_dim

    def _first(self, gate: nn.Module) -> Conv3d:
        return gate[0] if isinstance(gate, nn.Sequential) else gate

    def static_share(self, s: Tensor) -> list[Tensor]:
        """The z, r, q first-conv shares (biases included) of the leading input channels ``s``.

        s: (B, C_s, T, h, w), the first C_s channels of every later x.
        """
        hd, cs = self.hidden_dim, s.shape[1]
        return [_part(self._first(g), hd, hd + cs, s, bias=True) for g in (self.z, self.r, self.q)]

    def _gate(self, gate: nn.Module, h: Tensor, x: Tensor, share: Optional[Tensor]) -> Tensor:
        conv = self._first(gate)
        start = conv.in_channels - x.shape[1]  # x holds the last input channels
        y = _part(conv, 0, self.hidden_dim, h, bias=share is None) + _part(conv, start, conv.in_channels, x, bias=False)
        if share is not None:
            y = y + share
        if isinstance(gate, nn.Sequential):
            y = gate[2](gate[1](y))
        return y

    def forward(self, h: Tensor, x: Tensor, static: Optional[list[Tensor]] = None) -> Tensor:
        """h (B, hidden, T, h, w), x (B, input, T, h, w) -> new h.

        With ``static`` (from :meth:`static_share`), x holds only the channels after the static ones.
        """
        zs, rs, qs = static if static is not None else (None, None, None)
        z = torch.sigmoid(self._gate(self.z, h, x, zs))
        r = torch.sigmoid(self._gate(self.r, h, x, rs))
        q = torch.tanh(self._gate(self.q, r * h, x, qs))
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

    def static_share(self, s: Tensor) -> list[list[Tensor]]:
        """Per-axis gate shares of a static leading part ``s`` (B, C_s, T, h, w) of the input."""
        return [step.static_share(s) for step in (self.horizontal, self.vertical, self.temporal)]

    def forward(self, h: Tensor, x: Tensor, static: Optional[list[list[Tensor]]] = None,
                static_channels: int = 0) -> Tensor:
        """h (B, hidden_dim, T, h, w), x (B, input_dim - static_channels, T, h, w) -> new h.

        ``static``: :meth:`static_share` of the first ``static_channels`` input channels, which x
        then omits. The result equals the GRU on the full input (up to float summation order).
        """
        if (h.shape[1] != self.hidden_dim or x.shape[1] + static_channels != self.input_dim
                or h.shape[2:] != x.shape[2:]):
            raise ValueError(
                f"GRU expects h (B, {self.hidden_dim}, T, h, w) and x "
                f"(B, {self.input_dim - static_channels}, T, h, w), got {tuple(h.shape)} and {tuple(x.shape)}"
            )
        for i, step in enumerate((self.horizontal, self.vertical, self.temporal)):
            h = step(h, x, None if static is None else static[i])
        return h
