"""SST block at 1/16 and the three-scale feature pyramid (paper §3.1, DynamicStereo §3.2).

The 1/16 features of both views get a 2-D sine position encoding and a learned time embedding
(sized to the training clip, nearest-resampled to T as released), then ``depth`` rounds of

1. spatial self-attention within each image (linear attention),
2. stereo cross-attention left <-> right (linear attention, shared layer both ways),
3. temporal attention over the T frames of each pixel (softmax, SDPA).

The 1/8 features are the mean of the 2x-pooled 1/4 features and the upsampled SST output.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.encoder.attention import LinearAttentionLayer, TemporalAttentionLayer
from ppmstereo.encoder.position import interpolate_time, sine_position_encoding_2d


class SSTBlock(nn.Module):
    """Spatial / stereo / temporal transformer on (B, T, C, h, w) left and right features.

    Args:
        dim: feature channels (multiple of 4 and of ``heads``).
        depth: rounds of self-, cross- and temporal attention.
        heads: attention heads.
        time_embed_frames: size T0 of the learned time embedding (training clip length).
        temporal: False skips the temporal attention (ours: the temporally blind control; the
            time embedding stays, it is added per frame and mixes nothing across frames).
    """

    def __init__(self, dim: int, depth: int = 4, heads: int = 8, time_embed_frames: int = 5,
                 temporal: bool = True) -> None:
        super().__init__()
        self.dim = dim
        self.out_channels = dim
        self.time_embed = nn.Parameter(torch.zeros(1, time_embed_frames, dim))
        self.self_attn = nn.ModuleList([LinearAttentionLayer(dim, heads) for _ in range(depth)])
        self.cross_attn = nn.ModuleList([LinearAttentionLayer(dim, heads) for _ in range(depth)])
        self.time_attn = nn.ModuleList([TemporalAttentionLayer(dim, heads) for _ in range(depth if temporal else 0)])

    def forward(self, left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
        """left, right: (B, T, C, h, w) -> same shapes."""
        if left.shape != right.shape or left.dim() != 5 or left.shape[2] != self.dim:
            raise ValueError(
                f"SSTBlock expects two (B, T, {self.dim}, h, w) tensors, got "
                f"{tuple(left.shape)} and {tuple(right.shape)}"
            )
        b, t, c, h, w = left.shape
        pe = sine_position_encoding_2d(c, h, w, left.device, left.dtype).view(1, 1, c, h, w)
        time = interpolate_time(self.time_embed, t).view(1, t, c, 1, 1)
        # Tokens (2, B, T, h*w, C): both views in one tensor so the layers run batched.
        x = torch.stack([left, right]) + pe + time
        x = x.flatten(4).transpose(3, 4)
        for i, (self_attn, cross_attn) in enumerate(zip(self.self_attn, self.cross_attn)):
            x = self_attn(x.reshape(2 * b * t, h * w, c), x.reshape(2 * b * t, h * w, c))
            x = x.view(2, b * t, h * w, c)
            xl = cross_attn(x[0], x[1])  # LoFTR order: left attends to right, then right to new left
            xr = cross_attn(x[1], xl)
            x = torch.stack([xl, xr]).view(2, b, t, h * w, c)
            if len(self.time_attn):
                x = x.permute(0, 1, 3, 2, 4).reshape(2 * b * h * w, t, c)  # per-pixel sequences over T
                x = self.time_attn[i](x).view(2, b, h * w, t, c).permute(0, 1, 3, 2, 4)
        x = x.transpose(3, 4).reshape(2, b, t, c, h, w)
        return x[0], x[1]

    def on_frames(self, left: Tensor, right: Tensor, frames: int) -> tuple[Tensor, Tensor]:
        """left, right: (B*T, C, h, w), T = ``frames`` -> the SST output in the same layout."""
        n, c, h, w = left.shape
        if n % frames:
            raise ValueError(f"batch {n} is not a multiple of the frame count {frames}")
        l, r = self(left.view(n // frames, frames, c, h, w), right.view(n // frames, frames, c, h, w))
        return l.reshape(n, c, h, w), r.reshape(n, c, h, w)


class FeaturePyramid(nn.Module):
    """1/4 features -> [1/16 (SST), 1/8, 1/4], each a (left, right) pair of (B*T, C, h, w).

    Args:
        sst: the SST block applied at 1/16.
    """

    def __init__(self, sst: SSTBlock) -> None:
        super().__init__()
        self.sst = sst
        self.out_channels = sst.out_channels

    def forward(self, left: Tensor, right: Tensor, frames: int) -> list[tuple[Tensor, Tensor]]:
        """left, right: (B*T, C, h, w) at 1/4; returns pairs coarse to fine (1/16, 1/8, 1/4)."""
        h, w = left.shape[-2:]
        l16, r16 = self.sst.on_frames(F.avg_pool2d(left, 4), F.avg_pool2d(right, 4), frames)

        def eighth(x4: Tensor, x16: Tensor) -> Tensor:
            up = F.interpolate(x16, size=(h // 2, w // 2), mode="bilinear", align_corners=True)
            return 0.5 * (F.avg_pool2d(x4, 2) + up)

        return [(l16, r16), (eighth(left, l16), eighth(right, r16)), (left, right)]
