"""3-D convolutions of the update block computed through 2-D ones.

The released networks use ``nn.Conv3d`` with kernels (1, 1, k), (1, k, 1), (k, 1, 1) and
(3, 3, 3) on ``(B, C, T, h, w)`` videos. On CPU, PyTorch runs every 3-D convolution on an im2col
path (``slow_conv3d``), while 2-D convolutions take oneDNN. Two of the shapes are 2-D convolutions
of a view of the same memory, with the same weights and zero padding, and the others one 2-D
convolution over all frames:

* (1, 1, 1): a matrix product over the channels;
* (1, 1, k): the (T h) rows as one height axis, kernel (1, k);
* (k, 1, 1): the (h w) pixels as one width axis, kernel (k, 1);
* (kt, kh, kw), e.g. the 3x3x3 heads: the frames as a batch, the kt temporal slices of the kernel
  as extra output channels, then a shifted sum over time.

Measured on this project's 2-core CPU (one thread), the 3x3x3 flow head's 48 -> 2 conv of the tiny
preset took 21 ms as ``F.conv3d`` and 1 ms this way, its 128 -> 256 mask conv at the released
size 1030 ms and 788 ms. Results equal ``F.conv3d`` up to float summation order
(tests/test_update.py). On a GPU every shape stays ``F.conv3d`` (cuDNN).
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def conv3d(
    x: Tensor, weight: Tensor, bias: Optional[Tensor], padding: tuple[int, int, int], groups: int = 1,
    via_2d: Optional[bool] = None,
) -> Tensor:
    """``F.conv3d(x, weight, bias, padding=padding, groups=groups)`` (stride 1, 'same' size)
    through 2-D convs on the CPU.

    x: (B, C_in, T, h, w); weight: (C_out, C_in / groups, kt, kh, kw) with odd sizes and padding
    k // 2. Returns (B, C_out, T, h, w). ``via_2d``: None (default) takes the 2-D route on the CPU
    only (cuDNN runs 3-D convolutions well); True / False force it either way (tests).
    """
    b, c, t, h, w = x.shape
    kt, kh, kw = weight.shape[2:]
    if via_2d is None:
        via_2d = x.device.type == "cpu"
    same = tuple(padding) == (kt // 2, kh // 2, kw // 2) and bool(kt % 2 and kh % 2 and kw % 2)
    if not (via_2d and same):
        return F.conv3d(x, weight, bias, padding=padding, groups=groups)  # GPU, or not 'same': no shortcut
    x = x.contiguous()
    if kt == 1 and kh == 1 and kw == 1 and groups == 1:
        return _pointwise(x, weight, bias)
    if kt == 1 and kh == 1:
        y = F.conv2d(x.view(b, c, t * h, w), weight[:, :, 0].contiguous(), bias, padding=(0, kw // 2), groups=groups)
        return y.view(b, -1, t, h, w)
    if kh == 1 and kw == 1:
        y = F.conv2d(x.view(b, c, t, h * w), weight[..., 0].contiguous(), bias, padding=(kt // 2, 0), groups=groups)
        return y.view(b, -1, t, h, w)
    if groups > 1:  # the kt taps as extra output channels would mix the groups: one group at a time
        xs, ws = x.chunk(groups, dim=1), weight.chunk(groups, dim=0)
        bs = bias.chunk(groups) if bias is not None else [None] * groups
        return torch.cat([_conv3d_by_frames(*args) for args in zip(xs, ws, bs)], dim=1)
    return _conv3d_by_frames(x, weight, bias)


def _pointwise(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """1x1x1 kernel as one matrix product per sample: (C_out, C_in) @ (C_in, T h w).

    oneDNN's 2-D 1x1 convolution of a channels-first tensor is slow when C_out is large: the
    convex mask's 32 -> 432 conv of the tiny preset (2 560 pixels) took 4.3 ms forward as a 2-D
    convolution and 0.55 ms as this product (2 threads; docs/benchmarks.md).
    """
    b, c, t, h, w = x.shape
    w2 = weight.reshape(weight.shape[0], c)
    y = torch.matmul(w2, x.view(b, c, t * h * w))
    if bias is not None:
        y = y + bias.view(1, -1, 1)
    return y.view(b, -1, t, h, w)


def _conv3d_by_frames(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    """General (kt, kh, kw): y_t = Σ_dt conv2d(x_{t + dt - kt//2}, W[:, :, dt]), zero outside.

    One 2-D convolution over all frames, with the kt temporal slices of the kernel as extra
    output channels, then a shifted sum over time.
    """
    b, c, t, h, w = x.shape
    c_out, _, kt, kh, kw = weight.shape
    frames = x.transpose(1, 2).reshape(b * t, c, h, w)
    w2 = weight.permute(2, 0, 1, 3, 4).reshape(kt * c_out, c, kh, kw)
    taps = F.conv2d(frames, w2, padding=(kh // 2, kw // 2)).view(b, t, kt, c_out, h, w)
    p = kt // 2
    if p:
        taps = F.pad(taps, (0, 0, 0, 0, 0, 0, 0, 0, p, p))  # zero frames before and after
    y = taps[:, 0:t, 0]
    for dt in range(1, kt):
        y = y + taps[:, dt:dt + t, dt]
    if bias is not None:
        y = y + bias.view(1, 1, -1, 1, 1)
    return y.transpose(1, 2)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` (same parameters, same state-dict names) computed by :func:`conv3d`."""

    def forward(self, x: Tensor) -> Tensor:
        return conv3d(x, self.weight, self.bias, self.padding, self.groups)  # type: ignore[arg-type]
