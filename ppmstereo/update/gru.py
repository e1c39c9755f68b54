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


class AxisGRU(nn.Module):
    """One ConvGRU update along one axis.

    The first conv of each gate is linear in ``[h, x]``, so it is computed as
    ``conv_h(h) + conv_x(x)``: no concatenated copy, and the share of a *static* leading part of
    x (the context ``inp``, unchanged over the iterations of a scale) can be computed once per
    scale (:meth:`static_share`) and reused. The gates are fused where they read the same input
    with the same kernel: one conv gives the h-shares of z and r, one the x-shares of z, r (and
    q, when its kernel is the same), one grouped conv the second layers of two-layer z and r.
    Parameters keep the released layout (one conv over ``[h, x]`` per gate).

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
        self.two_layer = len(kernels) == 2
        self.fuse_q = kernels[0] == kernels[-1]  # q's x-share joins z's and r's

    def _first(self, gate: nn.Module) -> Conv3d:
        return gate[0] if isinstance(gate, nn.Sequential) else gate

    def _x_weights(self, start: int) -> tuple[Tensor, Tensor]:
        """Weights and biases of the x-share convs on input channels [start, ...): z, r (and q)."""
        convs = [self._first(self.z), self._first(self.r)] + ([self.q] if self.fuse_q else [])
        return torch.cat([c.weight[:, start:] for c in convs]), torch.cat([c.bias for c in convs])

    def _x_share(self, x: Tensor, start: int, stop: int, bias: bool) -> tuple[Tensor, Tensor]:
        """The first-conv shares of input channels [start, stop) held by ``x``: (zr, q)."""
        weight, b = self._x_weights(start)
        pad = self._first(self.z).padding
        y = conv3d(x, weight[:, : stop - start], b if bias else None, pad)  # type: ignore[arg-type]
        hd = self.hidden_dim
        if self.fuse_q:
            return y[:, : 2 * hd], y[:, 2 * hd:]
        q = self.q
        return y, conv3d(x, q.weight[:, start:stop], q.bias if bias else None, q.padding)  # type: ignore[arg-type]

    def static_share(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """The (zr, q) first-conv shares (biases included) of the leading input channels ``s``.

        s: (B, C_s, T, h, w), the first C_s channels of every later x.
        """
        hd = self.hidden_dim
        return self._x_share(s, hd, hd + s.shape[1], bias=True)

    def forward(self, h: Tensor, x: Tensor, static: Optional[tuple[Tensor, Tensor]] = None) -> Tensor:
        """h (B, hidden, T, h, w), x (B, input, T, h, w) -> new h.

        With ``static`` (from :meth:`static_share`), x holds only the channels after the static ones.
        """
        hd = self.hidden_dim
        fz, fr, q = self._first(self.z), self._first(self.r), self.q
        start = fz.in_channels - x.shape[1]  # x holds the last input channels
        x_zr, x_q = self._x_share(x, start, fz.in_channels, bias=static is None)
        w_h = torch.cat([fz.weight[:, :hd], fr.weight[:, :hd]])
        zr = conv3d(h, w_h, None, fz.padding) + x_zr  # type: ignore[arg-type]
        if static is not None:
            zr = zr + static[0]
            x_q = x_q + static[1]
        if self.two_layer:
            second = [self.z[2], self.r[2]]
            zr = conv3d(
                self.z[1](zr), torch.cat([c.weight for c in second]), torch.cat([c.bias for c in second]),
                second[0].padding, groups=2,  # type: ignore[arg-type]
            )
        z, r = torch.sigmoid(zr).split(hd, dim=1)
        cand = torch.tanh(conv3d(r * h, q.weight[:, :hd], None, q.padding) + x_q)  # type: ignore[arg-type]
        return h + z * (cand - h)  # = (1 - z) h + z q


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

    def static_share(self, s: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Per-axis gate shares of a static leading part ``s`` (B, C_s, T, h, w) of the input."""
        return [step.static_share(s) for step in (self.horizontal, self.vertical, self.temporal)]

    def forward(self, h: Tensor, x: Tensor, static: Optional[list[tuple[Tensor, Tensor]]] = None,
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
