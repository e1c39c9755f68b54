"""Attention layers of the SST block (DynamicStereo's spatial/stereo/temporal transformer).

* :class:`LinearAttentionLayer` - LoFTR-style encoder layer with linear attention
  (``phi(x) = elu(x) + 1``), used for spatial self-attention and left<->right cross-attention at
  1/16; its cost is linear in the number of pixels.
* :class:`TemporalAttentionLayer` - softmax attention over the T frames of each pixel, through
  ``F.scaled_dot_product_attention``; zero-initialised output so that it starts as identity. Also
  used on the GRU input at 1/16 (the release's ``update_time`` attention).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def linear_attention(q: Tensor, k: Tensor, v: Tensor, eps: float = 1e-6) -> Tensor:
    """Linear attention (Katharopoulos et al. 2020). q: (N, L, H, d); k, v: (N, S, H, d)."""
    q = F.elu(q) + 1.0
    k = F.elu(k) + 1.0
    s = v.shape[1]
    v = v / s  # keep the key-value sums in range; rescaled below
    kv = torch.einsum("nshd,nshv->nhdv", k, v)
    z = 1.0 / (torch.einsum("nlhd,nhd->nlh", q, k.sum(dim=1)) + eps)
    return torch.einsum("nlhd,nhdv,nlh->nlhv", q, kv, z) * s


class LinearAttentionLayer(nn.Module):
    """LoFTR encoder layer: x + norm2(mlp([x, norm1(merge(attn(x, source)))])).

    Args:
        dim: token channels.
        heads: attention heads (``dim % heads == 0``).
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} must be divisible by heads {heads}")
        self.heads = heads
        self.q_proj = nn.Linear(dim, dim, bias=False)
        self.k_proj = nn.Linear(dim, dim, bias=False)
        self.v_proj = nn.Linear(dim, dim, bias=False)
        self.merge = nn.Linear(dim, dim, bias=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * dim, 2 * dim, bias=False), nn.ReLU(inplace=True), nn.Linear(2 * dim, dim, bias=False)
        )
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: Tensor, source: Tensor) -> Tensor:
        """x: (N, L, C) queries, source: (N, S, C) keys/values -> (N, L, C)."""
        n, length, c = x.shape
        h = self.heads
        q = self.q_proj(x).view(n, length, h, c // h)
        k = self.k_proj(source).view(n, source.shape[1], h, c // h)
        v = self.v_proj(source).view(n, source.shape[1], h, c // h)
        msg = self.merge(linear_attention(q, k, v).reshape(n, length, c))
        msg = self.norm2(self.mlp(torch.cat([x, self.norm1(msg)], dim=-1)))
        return x + msg


class TemporalAttentionLayer(nn.Module):
    """DynamicStereo's temporal attention: x + fc(proj(attn(norm(x)))) over the T frames of a pixel.

    As released (``TimeAttnBlock``), queries, keys and values are the normalised tokens themselves,
    split into heads without a projection; the softmax scale is ``1/sqrt(dim / heads)``. The output
    ``fc`` is zero-initialised, so the layer starts as the identity.

    Args:
        dim: token channels.
        heads: attention heads (``dim % heads == 0``).
    """

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} must be divisible by heads {heads}")
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.proj = nn.Linear(dim, dim)
        self.fc = nn.Linear(dim, dim)
        nn.init.zeros_(self.fc.weight)
        nn.init.zeros_(self.fc.bias)

    def forward(self, x: Tensor) -> Tensor:
        """x: (N, T, C) -> (N, T, C)."""
        n, t, c = x.shape
        heads = self.norm(x).view(n, t, self.heads, c // self.heads).transpose(1, 2)  # (N, H, T, d)
        att = F.scaled_dot_product_attention(heads, heads, heads)
        return x + self.fc(self.proj(att.transpose(1, 2).reshape(n, t, c)))
