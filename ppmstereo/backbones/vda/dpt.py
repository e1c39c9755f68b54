"""Video Depth Anything's temporal DPT head, Small configuration (our own port).

Attribution: the structure and tensor names follow DPT (Ranftl et al.) as adapted by Depth
Anything V2 and Video Depth Anything (DepthAnything/Video-Depth-Anything, Apache-2.0). The code
is ours.

From the ViT tokens of four blocks, at patch grid (h, w) = (H/14, W/14)::

    layer_i  = resize_i(project_i(tokens_i))    strides 14/4, 14/2, 14, 28 of the input
    layer_3, layer_4 += temporal modules 0, 1   (mix frames)
    layer_i_rn = 3x3 conv to 64 channels        (the ``rn`` taps)
    path_4 = refine4(layer_4_rn) -> temporal 2; path_3 = refine3(path_4, layer_3_rn) -> temporal 3
    path_2 = refine2(path_3, layer_2_rn); path_1 = refine1(path_2, layer_1_rn)
    depth  = output_conv2(resize(output_conv1(path_1), (14h, 14w)))

``refinenet4.resConfUnit1`` is stored but never used (refine4 has one input), as upstream.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.backbones.vda.temporal import MAX_FRAMES, TemporalModule

FEATURES = 64
OUT_CHANNELS = (48, 96, 192, 384)


class ResidualConvUnit(nn.Module):
    """x + conv(relu(conv(relu(x))))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(dim, dim, 3, padding=1)
        self.conv2 = nn.Conv2d(dim, dim, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """(x [+ unit1(skip)]) -> unit2 -> bilinear resize (aligned corners; x2 without ``size``) -> 1x1."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(dim, dim, 1)
        self.resConfUnit1 = ResidualConvUnit(dim)
        self.resConfUnit2 = ResidualConvUnit(dim)

    def forward(self, x: Tensor, skip: Optional[Tensor] = None, size: Optional[Sequence[int]] = None) -> Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


def _scratch(out_channels: Sequence[int], features: int) -> nn.Module:
    scratch = nn.Module()
    for i, c in enumerate(out_channels, start=1):
        setattr(scratch, f"layer{i}_rn", nn.Conv2d(c, features, 3, padding=1, bias=False))
    for i in range(1, 5):
        setattr(scratch, f"refinenet{i}", FusionBlock(features))
    scratch.output_conv1 = nn.Conv2d(features, features // 2, 3, padding=1)
    scratch.output_conv2 = nn.Sequential(
        nn.Conv2d(features // 2, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 1, 1), nn.ReLU(), nn.Identity()
    )
    return scratch


class DPTTemporalHead(nn.Module):
    """ViT tokens of four blocks -> named 64-channel maps and (optionally) the depth map.

    Args:
        in_channels: ViT width (384 for ViT-S).
        features: the head's width (64 for Small).
        out_channels: widths of the four projected levels.
        max_frames: rows of the temporal modules' frame table.
    """

    def __init__(self, in_channels: int = 384, features: int = FEATURES,
                 out_channels: Sequence[int] = OUT_CHANNELS, max_frames: int = MAX_FRAMES) -> None:
        super().__init__()
        c1, c2, c3, c4 = out_channels
        self.projects = nn.ModuleList([nn.Conv2d(in_channels, c, 1) for c in out_channels])
        self.resize_layers = nn.ModuleList([
            nn.ConvTranspose2d(c1, c1, 4, stride=4),
            nn.ConvTranspose2d(c2, c2, 2, stride=2),
            nn.Identity(),
            nn.Conv2d(c4, c4, 3, stride=2, padding=1),
        ])
        self.scratch = _scratch(out_channels, features)
        self.motion_modules = nn.ModuleList([
            TemporalModule(c3, max_frames=max_frames), TemporalModule(c4, max_frames=max_frames),
            TemporalModule(features, max_frames=max_frames), TemporalModule(features, max_frames=max_frames),
        ])

    def forward(self, tokens: Sequence[Tensor], grid: tuple[int, int], frames: int, upto: str = "depth") -> dict[str, Tensor]:
        """tokens: four (B*T, h*w, D); grid (h, w); ``upto`` in ``rn``, ``paths``, ``depth``.

        Returns the maps computed so far, (B*T, C, h', w') each: ``layer{1..4}_rn``; with
        ``paths`` also ``path_4``, ``path_3`` (after their temporal modules) and ``path_2``;
        with ``depth`` also ``depth`` (B*T, 1, 14h, 14w), before the final resize and ReLU.
        """
        h, w = grid
        layers = []
        for i, x in enumerate(tokens):
            x = x.transpose(1, 2).reshape(x.shape[0], x.shape[-1], h, w)
            layers.append(self.resize_layers[i](self.projects[i](x)))
        layers[2] = self.motion_modules[0](layers[2], frames)
        layers[3] = self.motion_modules[1](layers[3], frames)
        s = self.scratch
        out = {f"layer{i}_rn": getattr(s, f"layer{i}_rn")(x) for i, x in enumerate(layers, start=1)}
        if upto == "rn":
            return out
        path_4 = self.motion_modules[2](s.refinenet4(out["layer4_rn"], size=out["layer3_rn"].shape[2:]), frames)
        path_3 = self.motion_modules[3](s.refinenet3(path_4, out["layer3_rn"], size=out["layer2_rn"].shape[2:]), frames)
        path_2 = s.refinenet2(path_3, out["layer2_rn"], size=out["layer1_rn"].shape[2:])
        out.update(path_4=path_4, path_3=path_3, path_2=path_2)
        if upto == "paths":
            return out
        x = s.output_conv1(s.refinenet1(path_2, out["layer1_rn"]))
        x = F.interpolate(x, size=(14 * h, 14 * w), mode="bilinear", align_corners=True)
        out["depth"] = s.output_conv2(x.float())
        return out


__all__ = ["FEATURES", "OUT_CHANNELS", "DPTTemporalHead"]
