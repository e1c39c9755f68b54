"""Attention on the GRU input at 1/16 (DynamicStereo's ``update_time`` + ``update_space``).

Temporal attention over the T frames of each pixel, then LoFTR linear self-attention over the
pixels of each frame; both residual. Reuses the SST block's layers.
"""

from __future__ import annotations

from torch import Tensor, nn

from ppmstereo.encoder.attention import LinearAttentionLayer, TemporalAttentionLayer


class UpdateAttention(nn.Module):
    """(B, C, T, h, w) -> same shape.

    Args:
        dim: channels of the GRU input.
        heads: heads of both attentions.
        temporal: False drops the temporal attention (ours: the temporally blind control).
    """

    def __init__(self, dim: int, heads: int = 8, temporal: bool = True) -> None:
        super().__init__()
        self.time_attn = TemporalAttentionLayer(dim, heads) if temporal else None
        self.space_attn = LinearAttentionLayer(dim, heads)

    def forward(self, x: Tensor) -> Tensor:
        b, c, t, h, w = x.shape
        seq = x.permute(0, 3, 4, 2, 1).reshape(b * h * w, t, c)  # per-pixel sequences over T
        if self.time_attn is not None:
            seq = self.time_attn(seq)
        seq = seq.view(b, h, w, t, c)
        tokens = seq.permute(0, 3, 1, 2, 4).reshape(b * t, h * w, c)  # per-frame tokens
        tokens = self.space_attn(tokens, tokens)
        return tokens.view(b, t, h, w, c).permute(0, 4, 1, 2, 3)
