"""3-D separable ConvGRU: horizontal, vertical and temporal GRU passes (§3.5, DynamicStereo).

Each pass is a ConvGRU whose gate convolutions use one 1-D kernel: ``(1, k_h)`` along W,
``(k_v, 1)`` along H, and ``k_t`` along T. Spatial passes are ``Conv2d`` on the ``(B*T)``-folded
batch; the temporal pass is a 1x1 conv to ``k_t`` outputs followed by a shift-and-add over frames
(zero padding in T), which is a ``(k_t, 1, 1)`` Conv3d without the 5-D layout.

The static context ``inp`` is part of every gate's input ``[h, x, inp]``. Its contribution is
linear and the same at every iteration, so :meth:`SeparableConvGRU3D.context_bias` computes it
once per scale with the gate's kernel; the result is exactly the concatenated-input GRU.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.update.pointwise import PointwiseConv


class TemporalConv(nn.Module):
    """Convolution along T with zero padding: (N = B*T, C_in, h, w) -> (N, C_out, h, w).

    One GEMM over pixels gives every tap's output, ``y_j = W_j x``; then
    ``out[t] = sum_j y_j[t + j - k // 2]`` (frames outside the clip contribute 0).

    Args:
        in_channels, out_channels: channels.
        kernel: odd kernel length along T.
        bias: add a bias.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel: int, bias: bool = True) -> None:
        super().__init__()
        self.kernel = kernel
        self.out_channels = out_channels
        # Tap-major weight (k * C_out, C_in, 1, 1): rows j * C_out .. (j + 1) * C_out are W_j.
        self.taps = PointwiseConv(in_channels, kernel * out_channels, bias=False)
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None

    def forward(self, x: Tensor, frames: int) -> Tensor:
        n, _, h, w = x.shape
        k, c = self.kernel, self.out_channels
        y = F.linear(x.permute(0, 2, 3, 1), self.taps.weight.flatten(1))  # (N, h, w, k * C_out)
        y = y.reshape(n // frames, frames, h * w, k, c)
        pad = k // 2
        out = y[:, :, :, pad].clone()
        if self.bias is not None:
            out += self.bias
        for j in range(k):
            s = j - pad  # tap j of output frame t reads input frame t + s
            if j == pad or abs(s) >= frames:
                continue
            if s > 0:
                out[:, : frames - s] += y[:, s:, :, j]
            else:
                out[:, -s:] += y[:, : frames + s, :, j]
        return out.view(n, h, w, c).permute(0, 3, 1, 2)  # channels-last strides


def _make_conv(axis: str, in_channels: int, out_channels: int, kernel: int, bias: bool) -> nn.Module:
    if axis == "t":
        return TemporalConv(in_channels, out_channels, kernel, bias)
    size, pad = ((1, kernel), (0, kernel // 2)) if axis == "h" else ((kernel, 1), (kernel // 2, 0))
    return nn.Conv2d(in_channels, out_channels, size, padding=pad, bias=bias)


class _AxisGRU(nn.Module):
    """One ConvGRU pass whose gates convolve along ``axis`` (h: W, v: H, t: T)."""

    def __init__(self, axis: str, hidden_dim: int, input_dim: int, context_dim: int, kernel: int) -> None:
        super().__init__()
        self.axis = axis
        self.hidden_dim = hidden_dim
        self.conv_zr = _make_conv(axis, hidden_dim + input_dim, 2 * hidden_dim, kernel, bias=False)
        self.conv_q = _make_conv(axis, hidden_dim + input_dim, hidden_dim, kernel, bias=False)
        self.conv_ctx = _make_conv(axis, context_dim, 3 * hidden_dim, kernel, bias=True)

    def _conv(self, conv: nn.Module, x: Tensor, frames: int) -> Tensor:
        return conv(x, frames) if self.axis == "t" else conv(x)

    def context_bias(self, inp: Tensor, frames: int) -> Tensor:
        return self._conv(self.conv_ctx, inp, frames)

    def forward(self, h: Tensor, x: Tensor, ctx: Tensor, frames: int) -> Tensor:
        cz, cr, cq = ctx.split(self.hidden_dim, dim=1)
        z, r = self._conv(self.conv_zr, torch.cat([h, x], 1), frames).split(self.hidden_dim, 1)
        z = torch.sigmoid(z + cz)
        r = torch.sigmoid(r + cr)
        q = torch.tanh(self._conv(self.conv_q, torch.cat([r * h, x], 1), frames) + cq)
        return h + z * (q - h)  # (1 - z) h + z q


class SeparableConvGRU3D(nn.Module):
    """Horizontal -> vertical -> temporal ConvGRU passes on (B*T, C, h, w) tensors.

    Args:
        hidden_dim: GRU hidden channels.
        input_dim: channels of the per-iteration input ``x`` (here ``[F_cost, F_agg]``).
        context_dim: channels of the static context ``inp``.
        kernels: (k_h, k_v, k_t) odd kernel lengths; 0 drops that pass.
    """

    AXES = ("h", "v", "t")

    def __init__(
        self, hidden_dim: int, input_dim: int, context_dim: int, kernels: tuple[int, int, int] = (5, 5, 3)
    ) -> None:
        super().__init__()
        for k in kernels:
            if k < 0 or (k > 0 and k % 2 == 0):
                raise ValueError(f"GRU kernels must be odd (or 0 to drop a pass), got {tuple(kernels)}")
        if not any(kernels):
            raise ValueError("SeparableConvGRU3D needs at least one non-zero kernel")
        self.passes = nn.ModuleList(
            [_AxisGRU(a, hidden_dim, input_dim, context_dim, k) for a, k in zip(self.AXES, kernels) if k > 0]
        )
        self.hidden_dim = hidden_dim
        self.input_dim = input_dim
        self.context_dim = context_dim

    def context_bias(self, inp: Tensor, frames: int) -> list[Tensor]:
        """inp (B*T, context_dim, h, w) -> one (B*T, 3*hidden, h, w) gate bias per pass."""
        if inp.shape[1] != self.context_dim:
            raise ValueError(f"context must have {self.context_dim} channels, got {tuple(inp.shape)}")
        return [p.context_bias(inp, frames) for p in self.passes]

    def forward(self, h: Tensor, x: Tensor, ctx: list[Tensor], frames: int) -> Tensor:
        """h (B*T, hidden, h, w), x (B*T, input_dim, h, w), ctx from ``context_bias`` -> new h."""
        if h.shape[1] != self.hidden_dim or x.shape[1] != self.input_dim or h.shape[2:] != x.shape[2:]:
            raise ValueError(
                f"GRU expects h (N, {self.hidden_dim}, h, w) and x (N, {self.input_dim}, h, w), "
                f"got {tuple(h.shape)} and {tuple(x.shape)}"
            )
        for gru, c in zip(self.passes, ctx):
            h = gru(h, x, c, frames)
        return h
