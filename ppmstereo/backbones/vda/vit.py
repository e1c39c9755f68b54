"""DINOv2 ViT-S/14: the image encoder of Video Depth Anything Small (our own port).

Attribution: the architecture facts used here (dimensions, LayerScale, the position-embedding
interpolation with its 0.1 offset and scale factors, the tensor names) are those of DINOv2
(facebookresearch/dinov2, Apache-2.0) as vendored by Video Depth Anything
(DepthAnything/Video-Depth-Anything, Apache-2.0). The code is ours.

Tensor names equal upstream's ``DinoVisionTransformer`` (``cls_token``, ``pos_embed``,
``mask_token``, ``patch_embed.proj``, ``blocks.{i}.{norm1,attn.qkv,attn.proj,ls1,norm2,mlp.fc1,
mlp.fc2,ls2}``, ``norm``), so an upstream state dict loads strictly. ``mask_token`` is stored
but never read (as upstream at inference).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

PATCH = 14  # pixels per patch side
TABLE = 37  # the position table is 37 x 37 patches (518 / 14) plus the class token
POS_OFFSET = 0.1  # DINOv2's interpolation offset (avoids a floating-point off-by-one)


class LayerScale(nn.Module):
    """x * gamma, per channel."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class PatchEmbed(nn.Module):
    """(N, 3, H, W) -> (N, H/14 * W/14, D) tokens by a stride-14 conv."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, PATCH, stride=PATCH)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class SelfAttention(nn.Module):
    """Multi-head softmax self-attention with a fused qkv projection (SDPA)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        """(N, L, D) -> (N, L, D)."""
        n, length, dim = x.shape
        q, k, v = self.qkv(x).view(n, length, 3, self.heads, dim // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)  # scale (D / heads)^-0.5, as upstream
        return self.proj(out.transpose(1, 2).reshape(n, length, dim))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale on both residual branches."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = SelfAttention(dim, heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, mlp_ratio * dim)
        self.ls2 = LayerScale(dim)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoViTS14(nn.Module):
    """ViT-S/14 (dim 384, 12 blocks, 6 heads) returning normalised intermediate patch tokens.

    Input images (N, 3, H, W) with H, W multiples of 14, already normalised by the caller.
    """

    def __init__(self, dim: int = 384, depth: int = 12, heads: int = 6) -> None:
        super().__init__()
        self.embed_dim = dim
        self.patch_embed = PatchEmbed(dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, TABLE * TABLE + 1, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))  # stored, never read
        self.blocks = nn.ModuleList([Block(dim, heads) for _ in range(depth)])
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def position_embedding(self, height: int, width: int) -> Tensor:
        """The (1, 1 + h*w, D) table for an (H, W) image: bicubic from 37 x 37 with DINOv2's
        ``scale_factor = (H/14 + 0.1) / 37`` (not ``size=``, which rounds differently)."""
        gh, gw = height // PATCH, width // PATCH
        if gh == TABLE and gw == TABLE:
            return self.pos_embed
        table = self.pos_embed.float()
        grid = table[:, 1:].reshape(1, TABLE, TABLE, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, scale_factor=((gh + POS_OFFSET) / TABLE, (gw + POS_OFFSET) / TABLE),
                             mode="bicubic", antialias=False)
        if grid.shape[-2:] != (gh, gw):
            raise RuntimeError(f"position table resized to {tuple(grid.shape[-2:])}, expected {(gh, gw)}")
        grid = grid.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)
        return torch.cat([table[:, :1], grid], dim=1).to(self.pos_embed.dtype)

    def intermediate(self, images: Tensor, layers: Sequence[int]) -> list[Tensor]:
        """images (N, 3, H, W) -> the normalised patch tokens (N, H/14 * W/14, D) after each
        block in ``layers`` (0-based), class token dropped."""
        n, _, height, width = images.shape
        if height % PATCH or width % PATCH:
            raise ValueError(f"ViT-S/14 needs H and W multiples of {PATCH}, got {height}x{width}")
        x = torch.cat([self.cls_token.expand(n, -1, -1), self.patch_embed(images)], dim=1)
        x = x + self.position_embedding(height, width)
        wanted, out = set(layers), []
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i in wanted:
                out.append(self.norm(x)[:, 1:])
            if len(out) == len(wanted):
                break
        return out


__all__ = ["PATCH", "DinoViTS14"]
