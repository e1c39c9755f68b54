"""Context encoder of the released code: frozen ConvNeXt-V2-Tiny + trainable top-down FPN.

``model.context.kind: convnext_v2_fpn``. The backbone (dims 96/192/384/768, depths 3/3/9/3,
strides 4/8/16/32) follows the ConvNeXt-V2 paper (Woo et al. 2023) with the parameter names of
its public checkpoints (``downsample_layers.*``, ``stages.*.dwconv|norm|pwconv1|grn|pwconv2``),
so a local ``convnextv2_tiny_*.pt`` loads by name. Nothing is ever downloaded.

The FPN (as released): from 1/32, ``nearest x2 -> conv3x3 -> InstanceNorm -> ReLU``, concatenated
after the backbone level, then ``conv1x1 -> InstanceNorm -> ReLU -> conv3x3``, down to 1/16, 1/8
and 1/4. The model averages each raw map with the feature split of that scale
(``context.split_context``) before the tanh / relu.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import torch
from torch import Tensor, nn

from ppmstereo.state_dict import compare_state_dict, describe_key_report
from ppmstereo.weight_files import WeightFileError, read_state_dict_file


TINY_DIMS = (96, 192, 384, 768)
TINY_DEPTHS = (3, 3, 9, 3)


class LayerNorm2d(nn.LayerNorm):
    """LayerNorm over the channels of (N, C, H, W)."""

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class GRN(nn.Module):
    """Global response normalisation (ConvNeXt-V2) on channels-last (N, H, W, C)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.zeros(1, 1, 1, dim))
        self.beta = nn.Parameter(torch.zeros(1, 1, 1, dim))

    def forward(self, x: Tensor) -> Tensor:
        gx = torch.norm(x, p=2, dim=(1, 2), keepdim=True)
        nx = gx / (gx.mean(dim=-1, keepdim=True) + 1e-6)
        return self.gamma * (x * nx) + self.beta + x


class ConvNeXtV2Block(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 7, padding=3, groups=dim)
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.pwconv1 = nn.Linear(dim, 4 * dim)
        self.act = nn.GELU()
        self.grn = GRN(4 * dim)
        self.pwconv2 = nn.Linear(4 * dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        y = self.dwconv(x).permute(0, 2, 3, 1)
        y = self.pwconv2(self.grn(self.act(self.pwconv1(self.norm(y)))))
        return x + y.permute(0, 3, 1, 2)


class ConvNeXtV2(nn.Module):
    """ConvNeXt-V2 backbone without its classifier: (N, 3, H, W) -> 4 maps at 1/4 .. 1/32."""

    def __init__(self, dims=TINY_DIMS, depths=TINY_DEPTHS) -> None:
        super().__init__()
        self.dims = tuple(dims)
        self.downsample_layers = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(3, dims[0], 4, stride=4), LayerNorm2d(dims[0], eps=1e-6))]
            + [
                nn.Sequential(LayerNorm2d(dims[i - 1], eps=1e-6), nn.Conv2d(dims[i - 1], dims[i], 2, stride=2))
                for i in range(1, 4)
            ]
        )
        self.stages = nn.ModuleList(
            [nn.Sequential(*[ConvNeXtV2Block(d) for _ in range(n)]) for d, n in zip(dims, depths)]
        )

    def forward(self, x: Tensor) -> list[Tensor]:
        out = []
        for down, stage in zip(self.downsample_layers, self.stages):
            x = stage(down(x))
            out.append(x)
        return out


def _decode(in_channels: int, out_channels: int) -> nn.Sequential:
    """concat(skip, up) -> conv1x1 -> InstanceNorm -> ReLU -> conv3x3, as released."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 1),
        nn.InstanceNorm2d(out_channels),
        nn.ReLU(inplace=True),
        nn.Conv2d(out_channels, out_channels, 3, padding=1),
    )


def _upconv(in_channels: int, out_channels: int) -> nn.Sequential:
    """nearest x2 -> conv3x3 -> InstanceNorm -> ReLU, as released (``nn.Upsample`` default mode)."""
    return nn.Sequential(
        nn.Upsample(scale_factor=2, mode="nearest"),
        nn.Conv2d(in_channels, out_channels, 3, padding=1),
        nn.InstanceNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class ConvNeXtFPNContext(nn.Module):
    """Frozen ConvNeXt-V2 + trainable top-down FPN: (N, 3, H, W) -> raw maps [x16, x8, x4].

    The images are the network's [-1, 1] input (the release does not ImageNet-normalise them).

    Args:
        backbone: a :class:`ConvNeXtV2` (frozen here; weights from a local file or a checkpoint).
        out_channels: channels of each map (hidden + context = 256 as released).
        pretrained: whether the backbone's weights were loaded. A frozen backbone that was not
            cannot learn: training refuses to start from it (``frozen_weights_missing``), while
            evaluation fills it from a (converted) checkpoint.
    """

    def __init__(self, backbone: ConvNeXtV2, out_channels: int, pretrained: bool = False) -> None:
        super().__init__()
        self.convnext = backbone.requires_grad_(False)
        self.pretrained = pretrained
        d4, d8, d16, d32 = backbone.dims
        c = out_channels
        self.upconv_16 = _upconv(d32, c)
        self.upconv_8 = _upconv(c, c)
        self.upconv_4 = _upconv(c, c)
        self.decode_16x = _decode(c + d16, c)
        self.decode_8x = _decode(c + d8, c)
        self.decode_4x = _decode(c + d4, c)
        self.out_channels = c

    def frozen_weights_missing(self) -> Optional[str]:
        """How to supply the frozen backbone's weights, or None when they were loaded."""
        if self.pretrained:
            return None
        return ("the frozen ConvNeXt-V2-Tiny context backbone has no pretrained weights: set "
                "model.context.weights=/path/to/convnextv2_tiny.pt (a local file; nothing is downloaded; the "
                "ConvNeXt-V2 authors publish the ImageNet ConvNeXt-V2-Tiny weights with facebookresearch/ConvNeXt-V2), "
                "or train.init_weights=<converted checkpoint>, or use model.context.kind=cnn|split")

    def train(self, mode: bool = True) -> "ConvNeXtFPNContext":
        super().train(mode)
        self.convnext.eval()  # frozen: always in inference mode (as released)
        return self

    def forward(self, images: Tensor) -> list[Tensor]:
        with torch.no_grad():
            x4, x8, x16, x32 = self.convnext(images)
        x16 = self.decode_16x(torch.cat([x16, self.upconv_16(x32)], dim=1))
        x8 = self.decode_8x(torch.cat([x8, self.upconv_8(x16)], dim=1))
        x4 = self.decode_4x(torch.cat([x4, self.upconv_4(x8)], dim=1))
        return [x16, x8, x4]


def load_convnext_weights(backbone: ConvNeXtV2, path: str) -> None:
    """Load a local ConvNeXt-V2 state dict (``model`` wrapper and ``cnet.convnext.`` prefix accepted).

    The classifier (``norm.*``, ``head.*``) is ignored; every backbone tensor must be present.
    """
    try:  # the one reader of weight files; its own prefix is removed per name below
        state = read_state_dict_file(path, what="ConvNeXt-V2 weights", prefixes=())
    except WeightFileError as exc:
        raise ValueError(f"{exc} (model.context.weights)") from None
    prefix = "cnet.convnext."
    state = {k[len(prefix):] if k.startswith(prefix) else k: v for k, v in state.items()}
    state = {k: v for k, v in state.items() if not k.startswith(("head.", "norm."))}
    report = compare_state_dict(backbone, state)
    if any(report.values()):  # checked before anything is copied into the backbone
        raise ValueError(
            f"ConvNeXt-V2 weights {path} do not match ConvNeXt-V2-Tiny: {describe_key_report(report)}"
        )
    backbone.load_state_dict(state, strict=True)


def build_convnext_context(weights: Optional[str], out_channels: int) -> ConvNeXtFPNContext:
    """The ``convnext_v2_fpn`` context encoder.

    ``weights``: a local ConvNeXt-V2-Tiny file to initialise the frozen backbone (needed to train
    from scratch; nothing is ever downloaded). None leaves it uninitialised, for a model whose
    weights come from a (converted) checkpoint; training refuses that (see ``training/``).
    """
    backbone = ConvNeXtV2()
    if weights:
        if not Path(weights).is_file():
            raise FileNotFoundError(f"ConvNeXt-V2 weights not found: {weights} (model.context.weights)")
        load_convnext_weights(backbone, weights)
    return ConvNeXtFPNContext(backbone, out_channels, pretrained=bool(weights))


def build_convnext_fpn_context(ctx: Any, channels: int) -> ConvNeXtFPNContext:
    """``model.context.kind=convnext_v2_fpn`` (a catalog entry) from the ``model.context`` node."""
    return build_convnext_context(ctx.weights, channels)
