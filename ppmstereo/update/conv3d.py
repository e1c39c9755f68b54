"""3-D convolutions of the update block computed through 2-D ones.

The released networks use ``nn.Conv3d`` with kernels (1, 1, k), (1, k, 1), (k, 1, 1) and
(3, 3, 3) on ``(B, C, T, h, w)`` videos. On CPU, PyTorch runs every 3-D convolution on an im2col
path (``slow_conv3d``), while 2-D convolutions take oneDNN. Two of the shapes are 2-D convolutions
of a view of the same memory, with the same weights and zero padding:

* (1, 1, k): the (T h) rows as one height axis, kernel (1, k);
* (k, 1, 1): the (h w) pixels as one width axis, kernel (k, 1).

Measured on this project's 2-core CPU (forward + backward, one thread), the (k, 1, 1) case is
several times faster this way and (1, 1, k) somewhat faster; the (1, k, 1) and (3, 3, 3) cases were
not faster through reshapes and copies, so they stay ``F.conv3d``. Results equal ``F.conv3d`` up to
float summation order (tests/test_update.py).
"""

from __future__ import annotations

from typing import Optional

import torch.nn.functional as F
from torch import Tensor, nn


def conv3d(x: Tensor, weight: Tensor, bias: Optional[Tensor], padding: tuple[int, int, int]) -> Tensor:
    """``F.conv3d(x, weight, bias, padding=padding)`` (stride 1, 'same' size) through 2-D convs.

    x: (B, C_in, T, h, w); weight: (C_out, C_in, kt, kh, kw) with odd sizes and padding k // 2.
    Returns (B, C_out, T, h, w).
    """
    b, c, t, h, w = x.shape
    kt, kh, kw = weight.shape[2:]
    if tuple(padding) != (kt // 2, kh // 2, kw // 2) or not (kt % 2 and kh % 2 and kw % 2):
        return F.conv3d(x, weight, bias, padding=padding)  # not a 'same' conv: no shortcut
    x = x.contiguous()
    if kt == 1 and kh == 1:
        y = F.conv2d(x.view(b, c, t * h, w), weight[:, :, 0], bias, padding=(0, kw // 2))
        return y.view(b, -1, t, h, w)
    if kh == 1 and kw == 1:
        y = F.conv2d(x.view(b, c, t, h * w), weight[..., 0], bias, padding=(kt // 2, 0))
        return y.view(b, -1, t, h, w)
    return F.conv3d(x, weight, bias, padding=padding)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` (same parameters, same state-dict names) computed by :func:`conv3d`."""

    def forward(self, x: Tensor) -> Tensor:
        return conv3d(x, self.weight, self.bias, self.padding)  # type: ignore[arg-type]
