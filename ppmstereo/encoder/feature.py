"""Feature encoder: RAFT-style residual CNN with instance norm, output at 1/4 (paper §3.1).

Shared by the left and right views; both are run as one batch.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor, nn

from ppmstereo.encoder.residual import make_norm, residual_stage


class FeatureEncoder(nn.Module):
    """conv7x7/s2 -> residual stages (s1, s2, s1) -> 1x1 conv: (N, 3, H, W) -> (N, C, H/4, W/4).

    Args:
        out_channels: output feature channels (256 in the paper).
        stem_channels: width of the 7x7 stem.
        stage_channels: widths of the three residual stages (strides 1, 2, 1).
        norm: normalisation of stem and stages (``instance`` in RAFT / the paper).
    """

    def __init__(
        self,
        out_channels: int = 256,
        stem_channels: int = 64,
        stage_channels: Sequence[int] = (64, 96, 128),
        norm: str = "instance",
    ) -> None:
        super().__init__()
        if len(stage_channels) != 3:
            raise ValueError(f"stage_channels needs 3 entries, got {list(stage_channels)}")
        c1, c2, c3 = stage_channels
        self.stem = nn.Sequential(
            nn.Conv2d(3, stem_channels, 7, stride=2, padding=3),
            make_norm(norm, stem_channels),
            nn.ReLU(inplace=True),
        )
        self.layer1 = residual_stage(stem_channels, c1, norm, stride=1)  # 1/2
        self.layer2 = residual_stage(c1, c2, norm, stride=2)  # 1/4
        self.layer3 = residual_stage(c2, c3, norm, stride=1)  # 1/4
        self.proj = nn.Conv2d(c3, out_channels, 1)
        self.out_channels = out_channels
        self.stride = 4
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, images: Tensor) -> Tensor:
        """images: (N, 3, H, W) in [-1, 1] -> (N, out_channels, H/4, W/4)."""
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"FeatureEncoder expects (N, 3, H, W), got {tuple(images.shape)}")
        x = self.stem(images)
        x = self.layer3(self.layer2(self.layer1(x)))
        return self.proj(x)


def encode_pair(encoder: FeatureEncoder, left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
    """Run the shared encoder on both views as one batch: (N, 3, H, W) x2 -> (N, C, h, w) x2."""
    both = encoder(torch.cat([left, right], dim=0))
    return both.chunk(2, dim=0)  # type: ignore[return-value]


def build_cnn_feature_encoder(enc: Any) -> tuple[FeatureEncoder, type]:
    """``model.encoder.kind=cnn`` (a catalog entry): the encoder of the ``model.encoder`` node and
    the pyramid class that takes its 1/4 output (:class:`~ppmstereo.encoder.sst.FeaturePyramid`)."""
    from ppmstereo.encoder.sst import FeaturePyramid

    return FeatureEncoder(enc.feature_dim, enc.stem_channels, list(enc.stage_channels), enc.norm), FeaturePyramid
