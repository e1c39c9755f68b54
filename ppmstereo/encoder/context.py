"""Context of every scale: GRU hidden ``net`` (tanh) and context ``inp`` (relu), on the left view.

Paper §3.2, as released. DynamicStereo splits the left feature map of each scale (1/16 after the
SST block, 1/8, 1/4) into ``net`` / ``inp``. PPMStereo adds an extra context encoder on the left
image and *averages* its raw output with that split before the tanh / relu
(``model.context.kind``):

=================  =============================================================================
``split``          DynamicStereo: the feature split alone
``convnext_v2_fpn``  PPMStereo release: frozen ConvNeXt-V2-Tiny + trainable FPN (``convnext.py``)
``cnn``            ours: a trainable residual CNN in the ConvNeXt's place (no pretrained weights)
=================  =============================================================================

An extra encoder maps (N, 3, H, W) to raw maps ``[x16, x8, x4]`` of ``hidden + context`` channels.
"""

from __future__ import annotations

from typing import Any, Optional

from torch import Tensor, nn

from ppmstereo.encoder.residual import make_norm, residual_stage


def split_context(feature: Tensor, extra: Optional[Tensor], hidden_dim: int) -> tuple[Tensor, Tensor]:
    """(net, inp) from a left feature map, averaged with the extra encoder's map when given.

    Args:
        feature: (N, hidden_dim + context_dim, h, w) left features of one scale.
        extra: the extra context encoder's map of that scale, same shape, or None.
    Returns:
        net = tanh(...)[:, :hidden_dim] and inp = relu(...)[:, hidden_dim:].
    """
    if extra is not None and extra.shape != feature.shape:
        raise ValueError(f"extra context {tuple(extra.shape)} must match the features {tuple(feature.shape)}")
    net, inp = feature.split([hidden_dim, feature.shape[1] - hidden_dim], dim=1)
    if extra is not None:
        e_net, e_inp = extra.split([hidden_dim, feature.shape[1] - hidden_dim], dim=1)
        net, inp = (net + e_net) / 2.0, (inp + e_inp) / 2.0
    return net.tanh(), inp.relu()


class ContextCNN(nn.Module):
    """Trainable extra context encoder: (N, 3, H, W) -> raw maps [x16, x8, x4].

    A RAFT-style residual trunk to 1/4, two stride-2 stages to 1/8 and 1/16, and a 3x3 conv per
    scale to ``out_channels`` (= hidden + context, the feature encoder's width).

    Args:
        out_channels: channels of each output map.
        base_channels: stem width; stages use 1x, 1.5x and 2x of it.
        norm: normalisation of the trunk (see ``residual.NORMS``).
    """

    def __init__(self, out_channels: int, base_channels: int = 64, norm: str = "instance") -> None:
        super().__init__()
        c1, c2, c3 = base_channels, base_channels * 3 // 2, base_channels * 2
        self.stem = nn.Sequential(
            nn.Conv2d(3, c1, 7, stride=2, padding=3), make_norm(norm, c1), nn.ReLU(inplace=True)
        )
        self.trunk = nn.Sequential(
            residual_stage(c1, c1, norm, stride=1),  # 1/2
            residual_stage(c1, c2, norm, stride=2),  # 1/4
            residual_stage(c2, c3, norm, stride=1),
        )
        self.down8 = residual_stage(c3, c3, norm, stride=2)
        self.down16 = residual_stage(c3, c3, norm, stride=2)
        self.heads = nn.ModuleList([nn.Conv2d(c3, out_channels, 3, padding=1) for _ in range(3)])
        self.out_channels = out_channels

    def forward(self, images: Tensor) -> list[Tensor]:
        """images: (N, 3, H, W) in [-1, 1] -> [x16, x8, x4], each (N, out_channels, h, w)."""
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"ContextCNN expects (N, 3, H, W), got {tuple(images.shape)}")
        x4 = self.trunk(self.stem(images))
        x8 = self.down8(x4)
        x16 = self.down16(x8)
        return [head(x) for head, x in zip(self.heads, (x16, x8, x4))]


def build_context_cnn(ctx: Any, channels: int) -> ContextCNN:
    """``model.context.kind=cnn`` (a catalog entry) from the ``model.context`` node."""
    return ContextCNN(channels, ctx.base_channels, ctx.norm)
