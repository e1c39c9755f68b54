"""The temporal motion module of Video Depth Anything's DPT head (our own port).

Attribution: the structure (GroupNorm -> Linear -> one transformer block of two temporal
self-attentions with a sinusoidal frame encoding and a GEGLU feed-forward -> Linear, residual)
and the tensor names follow Video Depth Anything (DepthAnything/Video-Depth-Anything,
Apache-2.0), whose module derives from AnimateDiff's (Apache-2.0). The code is ours.

Attention runs over the frames of each spatial position, non-causal, within one clip. The frame
encoding is a fixed table of ``max_frames`` rows stored as a persistent buffer ``pe`` (upstream
stores it in its checkpoints), so a clip may have 1 to ``max_frames`` frames.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

MAX_FRAMES = 32  # rows of the frame-position table (upstream's temporal_max_len)


def sinusoid_table(frames: int, dim: int, device: Optional[torch.device | str] = None) -> Tensor:
    """(1, frames, dim): sin on even channels, cos on odd, wavelengths 10000^(2i/dim)."""
    position = torch.arange(frames, device=device).unsqueeze(1)
    div = torch.exp(torch.arange(0, dim, 2, device=device) * (-math.log(10000.0) / dim))
    table = torch.zeros(1, frames, dim, device=device)
    table[0, :, 0::2] = torch.sin(position * div)
    table[0, :, 1::2] = torch.cos(position * div)
    return table


def check_frames(frames: int, table: int = MAX_FRAMES) -> None:
    """A clip longer than the frame-position table (``table`` rows) is a one-line error."""
    if frames > table:
        raise ValueError(
            f"Video Depth Anything's temporal modules have a {table}-frame position table; got clips of "
            f"T={frames} frames (set a shorter clip: eval.kernel_size, the data's sample length)"
        )


class FramePositions(nn.Module):
    """Adds the first F rows of the sinusoidal table to (N, F, C) sequences."""

    def __init__(self, dim: int, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        self.register_buffer("pe", sinusoid_table(max_frames, dim))

    def forward(self, x: Tensor) -> Tensor:
        frames = x.shape[1]
        check_frames(frames, self.pe.shape[1])
        return x + self.pe[:, :frames].to(x.dtype)


class TemporalAttention(nn.Module):
    """Softmax self-attention over frames: (B*F, L, C) tokens -> (B*F, L, C)."""

    def __init__(self, dim: int, heads: int, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        self.heads = heads
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(dim, dim, bias=False)
        self.to_v = nn.Linear(dim, dim, bias=False)
        self.to_out = nn.ModuleList([nn.Linear(dim, dim), nn.Identity()])  # upstream: [Linear, Dropout(0)]
        self.pos_encoder = FramePositions(dim, max_frames)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        nf, length, dim = x.shape
        seq = x.view(nf // frames, frames, length, dim).transpose(1, 2).reshape(-1, frames, dim)  # (B*L, F, C)
        seq = self.pos_encoder(seq)

        def heads(t: Tensor) -> Tensor:
            return t.view(t.shape[0], frames, self.heads, dim // self.heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(self.to_q(seq)), heads(self.to_k(seq)), heads(self.to_v(seq)))
        out = self.to_out[0](out.transpose(1, 2).reshape(-1, frames, dim))
        return out.view(nf // frames, length, frames, dim).transpose(1, 2).reshape(nf, length, dim)


class GEGLU(nn.Module):
    """Linear to 2x, then value * gelu(gate)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.proj = nn.Linear(dim, 2 * hidden)

    def forward(self, x: Tensor) -> Tensor:
        value, gate = self.proj(x).chunk(2, dim=-1)
        return value * F.gelu(gate)


class FeedForward(nn.Module):
    def __init__(self, dim: int, mult: int = 4) -> None:
        super().__init__()
        self.net = nn.ModuleList([GEGLU(dim, mult * dim), nn.Identity(), nn.Linear(mult * dim, dim)])

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.net:
            x = layer(x)
        return x


class TemporalBlock(nn.Module):
    """Two pre-norm temporal attentions, then a pre-norm feed-forward, each residual."""

    def __init__(self, dim: int, heads: int, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        self.attention_blocks = nn.ModuleList([TemporalAttention(dim, heads, max_frames) for _ in range(2)])
        self.norms = nn.ModuleList([nn.LayerNorm(dim) for _ in range(2)])
        self.ff = FeedForward(dim)
        self.ff_norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        for attention, norm in zip(self.attention_blocks, self.norms):
            x = x + attention(norm(x), frames)
        return x + self.ff(self.ff_norm(x))


class TemporalTransformer(nn.Module):
    def __init__(self, dim: int, heads: int = 8, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(32, dim, eps=1e-6)
        self.proj_in = nn.Linear(dim, dim)
        self.transformer_blocks = nn.ModuleList([TemporalBlock(dim, heads, max_frames)])
        self.proj_out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        """x: (B*F, C, h, w), frames consecutive per clip -> same shape."""
        nf, c, h, w = x.shape
        y = self.proj_in(self.norm(x).permute(0, 2, 3, 1).reshape(nf, h * w, c))
        for block in self.transformer_blocks:
            y = block(y, frames)
        y = self.proj_out(y).view(nf, h, w, c).permute(0, 3, 1, 2)
        return y + x


class TemporalModule(nn.Module):
    """Upstream's ``TemporalModule`` wrapper (the names carry ``temporal_transformer.``)."""

    def __init__(self, dim: int, heads: int = 8, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        self.temporal_transformer = TemporalTransformer(dim, heads, max_frames)

    def forward(self, x: Tensor, frames: int) -> Tensor:
        return self.temporal_transformer(x, frames)


__all__ = ["MAX_FRAMES", "TemporalModule", "check_frames", "sinusoid_table"]
