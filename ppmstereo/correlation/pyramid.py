"""1-D epipolar correlation pyramid (paper §3.3; RAFT-Stereo's ``CorrBlock1D`` idea).

For rectified stereo the match of left pixel ``(y, x)`` lies on the same row of the right view at
``x - d``. The all-pairs row correlation

    C[n, y, x, x'] = <f1[n, :, y, x], f2[n, :, y, x']> / sqrt(D)

is pooled along ``x'`` into ``levels`` levels (average, kernel 2, stride 2) and sampled with linear
interpolation at ``(x - d) / 2^l + j``, ``j in [-radius, radius]``, for every level ``l``.

Two implementations share one interface (``Correlation1D.build(f1, f2).lookup(disp)``):

* ``reg``: the stored volume ``(N, h, w, w)`` and its pooled copies (fast, O(h w^2) memory);
* ``alt``: on the fly from the pooled right features (O(D h w) memory per tap).

Because the correlation is linear in ``f2``, pooling the volume along ``x'`` equals correlating with
the pooled right features, so both give the same numbers up to float rounding.

Pooling (``pool``) is the released code's by default: ``floor`` average-pools with kernel 2 and
stride 2 and so drops the last column of an odd width, exactly as both releases do. Their
pyramids go odd at 1/8 when W/32 is odd and at 1/16 when W is not a multiple of 128 (960, 1248,
320, ...), so any other pooling changes the released networks' outputs there. ``floor`` needs
``2^(levels-1)`` feature columns (a level of width 0 is an error, raised before any work);
``ceil`` (ours) keeps an odd width's last column, averaged alone, so every level has width >= 1
and inputs down to one feature column work. The two agree wherever no level has an odd width.
Taps that fall outside ``[0, w_l - 1]`` read zero (zero padding, as ``grid_sample`` in RAFT).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.spec.choices import CORR_IMPLS, CORR_POOLS  # noqa: E402,F401  (one table of every config choice)


def _pool_w(x: Tensor, ceil: bool) -> Tensor:
    """Average-pool the last dimension by 2. Any leading shape.

    ``ceil=False`` (released): width ``w`` -> ``w // 2``, an odd width's last column dropped.
    ``ceil=True`` (ours): ``-(-w // 2)``, the last column of an odd width averaged alone.
    """
    shape = x.shape
    y = F.avg_pool1d(x.reshape(-1, 1, shape[-1]), kernel_size=2, stride=2, ceil_mode=ceil)
    return y.reshape(*shape[:-1], y.shape[-1])


def min_feature_width(levels: int, pool: str) -> int:
    """The narrowest feature map whose ``levels``-level pyramid has no level of width 0."""
    return 2 ** (levels - 1) if pool == "floor" else 1


def _tap_positions(disp: Tensor, level: int, radius: int) -> Tensor:
    """Sample positions ``(x - d) / 2^l + j``: (N, h, w, 2r+1) for ``disp`` (N, 1, h, w)."""
    n, _, h, w = disp.shape
    x = torch.arange(w, device=disp.device, dtype=disp.dtype).view(1, 1, w)
    centre = (x - disp[:, 0]) / (2**level)  # (N, h, w)
    offsets = torch.arange(-radius, radius + 1, device=disp.device, dtype=disp.dtype)
    return centre.unsqueeze(-1) + offsets  # (N, h, w, 2r+1)


def _linear_weights(pos: Tensor, width: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Indices and weights of the two neighbours of ``pos``; out-of-range neighbours weigh 0.

    Returns (i0, i1, w0, w1), indices clamped into ``[0, width - 1]`` (their weight is zeroed when
    the unclamped index is outside).
    """
    f = torch.floor(pos)
    frac = pos - f
    i0 = f.long()
    i1 = i0 + 1
    w0 = (1.0 - frac) * ((i0 >= 0) & (i0 < width)).to(pos.dtype)
    w1 = frac * ((i1 >= 0) & (i1 < width)).to(pos.dtype)
    return i0.clamp(0, width - 1), i1.clamp(0, width - 1), w0, w1


def _check_pair(f1: Tensor, f2: Tensor) -> None:
    if f1.dim() != 4 or f1.shape != f2.shape:
        raise ValueError(
            f"correlation needs left/right features of equal shape (N, D, h, w), got "
            f"{tuple(f1.shape)} and {tuple(f2.shape)}"
        )


def _pool_pyramid(x: Tensor, levels: int, pool: str) -> list[Tensor]:
    """``[x, pool(x), pool(pool(x)), ...]``: ``levels`` tensors, each pooled along W by 2."""
    pyramid = [x]
    for _ in range(levels - 1):
        pyramid.append(_pool_w(pyramid[-1], ceil=pool == "ceil"))
    return pyramid


def _check_width(w: int, levels: int, pool: str) -> None:
    need = min_feature_width(levels, pool)
    if w < need:
        raise ValueError(
            f"correlation pyramid: feature width {w} is below {need}, the narrowest that {levels} levels "
            f"pooled with pool={pool!r} (the released arithmetic drops an odd width's last column) can serve; "
            f"use wider inputs or model.corr.pool=ceil"
        )


class CorrVolume:
    """Interface: ``lookup(disp: (N, 1, h, w)) -> (N, levels * (2 r + 1), h, w)``."""

    levels: int
    radius: int
    shape: tuple[int, int, int]

    def lookup(self, disp: Tensor) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def _init_pair(self, f1: Tensor, f2: Tensor, levels: int, radius: int, pool: str) -> int:
        """Check the feature pair, store ``levels``, ``radius``, ``pool`` and ``shape = (N, h, w)``; return D."""
        _check_pair(f1, f2)
        self.levels, self.radius, self.pool = levels, radius, pool
        n, d, h, w = f1.shape
        _check_width(w, levels, pool)
        self.shape = (n, h, w)
        return d

    def _check_disp(self, disp: Tensor, n: int, h: int, w: int) -> None:
        if disp.shape != (n, 1, h, w):
            raise ValueError(f"disparity must be {(n, 1, h, w)}, got {tuple(disp.shape)}")


class RegCorrVolume(CorrVolume):
    """Stored all-pairs row correlation pyramid (``impl: reg``).

    Args:
        f1, f2: (N, D, h, w) left / right features.
    """

    def __init__(self, f1: Tensor, f2: Tensor, levels: int, radius: int, pool: str = "floor") -> None:
        d = self._init_pair(f1, f2, levels, radius, pool)
        # (N, h, w, w'): batched matmul over rows, scaled 1/sqrt(D) (§3.3).
        corr = torch.matmul(f1.permute(0, 2, 3, 1), f2.permute(0, 2, 1, 3)) / math.sqrt(d)
        self.pyramid = _pool_pyramid(corr, levels, pool)

    def lookup(self, disp: Tensor) -> Tensor:
        n, h, w = self.shape
        self._check_disp(disp, n, h, w)
        out = []
        for level, vol in enumerate(self.pyramid):
            i0, i1, w0, w1 = _linear_weights(_tap_positions(disp, level, self.radius), vol.shape[-1])
            out.append(w0 * torch.gather(vol, 3, i0) + w1 * torch.gather(vol, 3, i1))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2)  # channels-last strides, no copy


class AltCorrVolume(CorrVolume):
    """On-the-fly correlation from pooled right features (``impl: alt``), same numbers as ``reg``.

    Args:
        f1, f2: (N, D, h, w) left / right features.
    """

    def __init__(self, f1: Tensor, f2: Tensor, levels: int, radius: int, pool: str = "floor") -> None:
        d = self._init_pair(f1, f2, levels, radius, pool)
        self.scale = 1.0 / math.sqrt(d)
        self.f1 = f1
        self.pyramid = _pool_pyramid(f2, levels, pool)

    def lookup(self, disp: Tensor) -> Tensor:
        n, h, w = self.shape
        self._check_disp(disp, n, h, w)
        d = self.f1.shape[1]
        out = []
        for level, f2 in enumerate(self.pyramid):
            wl = f2.shape[-1]
            i0, i1, w0, w1 = _linear_weights(_tap_positions(disp, level, self.radius), wl)
            for j in range(2 * self.radius + 1):  # one tap at a time: O(D h w) memory
                g0 = torch.gather(f2, 3, i0[..., j].unsqueeze(1).expand(n, d, h, w))
                g1 = torch.gather(f2, 3, i1[..., j].unsqueeze(1).expand(n, d, h, w))
                c0 = (self.f1 * g0).sum(1)
                c1 = (self.f1 * g1).sum(1)
                out.append((w0[..., j] * c0 + w1[..., j] * c1) * self.scale)
        return torch.stack(out, dim=-1).permute(0, 3, 1, 2)  # channels-last strides, as reg


class Correlation1D(nn.Module):
    """Builds a correlation pyramid for a left/right feature pair; parameter-free.

    Args:
        levels: pyramid levels (pooled along W by 2 each).
        radius: taps ``-radius..radius`` per level.
        impl: ``reg`` (stored volume) or ``alt`` (on the fly); same numbers.
        pool: ``floor`` (released: an odd width loses its last column) or ``ceil`` (ours: kept).
    """

    def __init__(self, levels: int = 4, radius: int = 4, impl: str = "reg", pool: str = "floor") -> None:
        super().__init__()
        if impl not in CORR_IMPLS:
            raise ValueError(f"unknown correlation impl {impl!r}; expected one of {CORR_IMPLS}")
        if pool not in CORR_POOLS:
            raise ValueError(f"unknown correlation pool {pool!r}; expected one of {CORR_POOLS}")
        if levels < 1 or radius < 0:
            raise ValueError(f"need levels >= 1 and radius >= 0, got levels={levels} radius={radius}")
        self.levels, self.radius, self.impl, self.pool = levels, radius, impl, pool
        self.out_channels = levels * (2 * radius + 1)
        self.min_width = min_feature_width(levels, pool)  # feature columns the pyramid needs

    def build(self, f1: Tensor, f2: Tensor) -> CorrVolume:
        """f1, f2: (N, D, h, w) -> a volume whose ``lookup(disp)`` gives (N, out_channels, h, w)."""
        cls = RegCorrVolume if self.impl == "reg" else AltCorrVolume
        return cls(f1, f2, self.levels, self.radius, self.pool)

    def extra_repr(self) -> str:
        return f"levels={self.levels}, radius={self.radius}, impl={self.impl}, pool={self.pool}"
