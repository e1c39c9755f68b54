"""PPMStereo_VDA's feature encoder: a residual CNN fused with frozen Video Depth Anything taps.

The released ``MultiLevelEncoder_VFM`` (cocowy1/PPMStereo, ``models/core/extractor.py``),
layer for layer (``model.encoder.kind=vda_fpn``)::

    x (N, 3, H, W) in [-1, 1] -> conv7x7/s1 (64) -> IN -> ReLU -> stage 64/s1 -> 96/s2
        -> x_4 = 128/s2 -> x_8 = 128/s2 -> x_16 = 128/s2           (two residual blocks each)
    taps t4, t8, t16, t32 (64 channels each) = VDA.features(7/8-resized images)
    d16 = decode_16x([x_16, t16, upconv_16(t32)])        256 channels
    d8  = decode_8x([x_8, t8, upconv_8(d16)])            upconv: nearest x2, 3x3, IN, ReLU
    d4  = decode_4x([x_4, t4, upconv_4(d8)])             decode: 3x3, IN, ReLU, 3x3

The widths are fixed (64/96/128/128/128, output 256): ``model.encoder.stem_channels``,
``stage_channels`` and ``norm`` are not read (instance norm throughout, as released), and a
``feature_dim`` other than 256 is refused. VDA runs frozen, in eval mode, without gradient and
in fp32 outside any autocast region, on both views as one batch, each view's T frames one clip
(the release: ``torch.no_grad()`` before its autocast block). The 1/16 output then goes through
the SST block; the 1/8 and 1/4 outputs are used as decoded (:class:`DecodedPyramid`).
"""

from __future__ import annotations

from typing import Any, Optional

import torch
from torch import Tensor, nn

from ppmstereo.encoder.residual import residual_stage
from ppmstereo.encoder.sst import SSTBlock
from ppmstereo.backbones.vda.model import NORMALIZE, TAPS, VideoDepthAnythingS, release_input

VFM_OUT_CHANNELS = 256  # the release's output_dim (hidden 128 + context 128)
VFM_WIDTHS = (64, 96, 128, 128, 128)  # stem/stage 1, 2, 3 (1/4), 4 (1/8), 5 (1/16)
TAP_CHANNELS = 64


def _upconv(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Upsample(scale_factor=2), nn.Conv2d(in_channels, out_channels, 3, padding=1),
                         nn.InstanceNorm2d(out_channels), nn.ReLU())


def _decode(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, padding=1), nn.InstanceNorm2d(out_channels),
                         nn.ReLU(), nn.Conv2d(out_channels, out_channels, 3, padding=1))


class VFMFeatureEncoder(nn.Module):
    """(left, right) (N, 3, H, W) in [-1, 1], N = B*T -> [(l16, r16), (l8, r8), (l4, r4)], 256 ch.

    Args:
        vda: the Video Depth Anything Small network (frozen here).
        taps: which head tensors feed the decoder (``TAPS``; ``rn`` = reading A).
        normalize: the VDA input's normalisation (``none`` = the release).
        weights: the local file the VDA weights came from, or None (not loaded).
        weights_sha256: that file's SHA-256 (recorded in our checkpoints).
    """

    multi_level = True  # returns the three levels itself (the CNN encoder returns 1/4 only)

    def __init__(self, vda: VideoDepthAnythingS, taps: str = "rn", normalize: str = "none",
                 weights: Optional[str] = None, weights_sha256: Optional[str] = None) -> None:
        super().__init__()
        if taps not in TAPS:
            raise ValueError(f"model.encoder.vda.taps must be one of {tuple(TAPS)}, got {taps!r}")
        if normalize not in NORMALIZE:
            raise ValueError(f"model.encoder.vda.normalize must be one of {NORMALIZE}, got {normalize!r}")
        self.vda = vda.requires_grad_(False)
        self.taps, self.normalize = taps, normalize
        self.weights, self.weights_sha256 = weights, weights_sha256
        c0, c1, c2, c3, c4 = VFM_WIDTHS
        c = VFM_OUT_CHANNELS
        self.stem = nn.Sequential(nn.Conv2d(3, c0, 7, padding=3), nn.InstanceNorm2d(c0), nn.ReLU(inplace=True))
        self.layer1 = residual_stage(c0, c0, "instance", stride=1)
        self.layer2 = residual_stage(c0, c1, "instance", stride=2)
        self.layer3 = residual_stage(c1, c2, "instance", stride=2)  # 1/4
        self.layer4 = residual_stage(c2, c3, "instance", stride=2)  # 1/8
        self.layer5 = residual_stage(c3, c4, "instance", stride=2)  # 1/16
        self.upconv_16 = _upconv(TAP_CHANNELS, TAP_CHANNELS)
        self.upconv_8 = _upconv(c, c3)
        self.upconv_4 = _upconv(c, c2)
        self.decode_16x = _decode(c4 + 2 * TAP_CHANNELS, c)
        self.decode_8x = _decode(c3 + TAP_CHANNELS + c3, c)
        self.decode_4x = _decode(c2 + TAP_CHANNELS + c2, c)
        self.out_channels = c
        self.stride = 4
        for name, m in self.named_modules():  # the release's init (kaiming fan-out weights, default biases)
            if isinstance(m, nn.Conv2d) and not name.startswith("vda."):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def frozen_weights_missing(self) -> Optional[str]:
        """How to supply the frozen VDA weights, or None when they were loaded."""
        if self.weights:
            return None
        return ("the frozen Video Depth Anything Small part of model.encoder.kind=vda_fpn has no weights: set "
                "model.encoder.vda.weights=/path/to/video_depth_anything_vits.pth (a local file; nothing is "
                "downloaded; DepthAnything/Video-Depth-Anything publishes it, Apache-2.0), or "
                "train.init_weights=<checkpoint of this preset>")

    def weights_source(self) -> Optional[dict[str, str]]:
        """The VDA file's path and SHA-256 (stored in training checkpoints), or None."""
        if not self.weights:
            return None
        return {"path": str(self.weights), "sha256": str(self.weights_sha256)}

    def train(self, mode: bool = True) -> "VFMFeatureEncoder":
        super().train(mode)
        self.vda.eval()  # frozen: always in inference mode (as released)
        return self

    def vda_taps(self, images: Tensor, frames: int) -> list[Tensor]:
        """images (2*B*T, 3, H, W) in [-1, 1], both views -> four taps, fp32, no gradient."""
        with torch.no_grad(), torch.autocast(device_type=images.device.type, enabled=False):
            x = release_input(images.float(), self.normalize)
            return self.vda.features(x.unflatten(0, (-1, frames)), self.taps)

    def forward(self, left: Tensor, right: Tensor, frames: int) -> list[tuple[Tensor, Tensor]]:
        """left, right: (B*T, 3, H, W) in [-1, 1] -> the three decoded levels, coarse to fine."""
        both = torch.cat([left, right], dim=0)
        return self.decode(both, self.vda_taps(both, frames))

    def decode(self, both: Tensor, taps: list[Tensor]) -> list[tuple[Tensor, Tensor]]:
        """both: (2N, 3, H, W) left then right; taps: four (2N, 64, H/s, W/s), s = 4, 8, 16, 32."""
        t4, t8, t16, t32 = (t.to(both.dtype) for t in taps)
        x4 = self.layer3(self.layer2(self.layer1(self.stem(both))))
        x8 = self.layer4(x4)
        x16 = self.layer5(x8)
        d16 = self.decode_16x(torch.cat([x16, t16, self.upconv_16(t32)], dim=1))
        d8 = self.decode_8x(torch.cat([x8, t8, self.upconv_8(d16)], dim=1))
        d4 = self.decode_4x(torch.cat([x4, t4, self.upconv_4(d8)], dim=1))
        return [tuple(d.chunk(2, dim=0)) for d in (d16, d8, d4)]  # type: ignore[misc]


class DecodedPyramid(nn.Module):
    """The VFM encoder's levels -> the SST at 1/16; 1/8 and 1/4 used as decoded (as released)."""

    def __init__(self, sst: SSTBlock) -> None:
        super().__init__()
        self.sst = sst
        self.out_channels = sst.out_channels

    def forward(self, levels: list[tuple[Tensor, Tensor]], frames: int) -> list[tuple[Tensor, Tensor]]:
        (l16, r16), eighth, quarter = levels
        return [self.sst.on_frames(l16, r16, frames), eighth, quarter]


#: model.encoder fields that vda_fpn does not read (its widths and norm are the release's)
IGNORED_BY_VDA_FPN = ("stem_channels", "stage_channels", "norm")


def build_vfm_encoder(enc: Any) -> VFMFeatureEncoder:
    """The VFM encoder; ``enc.vda.weights`` (a local file) fills the frozen VDA, else it stays
    random and is reported by ``frozen_weights_missing`` (a forward runs; training refuses)."""
    if enc.feature_dim != VFM_OUT_CHANNELS:
        raise ValueError(
            f"model.encoder.kind=vda_fpn has the release's fixed widths (output {VFM_OUT_CHANNELS} channels): "
            f"model.encoder.feature_dim={enc.feature_dim} contradicts it (it does not read "
            f"{', '.join('model.encoder.' + k for k in IGNORED_BY_VDA_FPN)})"
        )
    vda = VideoDepthAnythingS()
    weights, sha = enc.vda.weights, None
    if weights:
        from ppmstereo.backbones.vda.weights import load_vda_weights

        sha = load_vda_weights(vda, weights)
    return VFMFeatureEncoder(vda, taps=enc.vda.taps, normalize=enc.vda.normalize, weights=weights or None,
                             weights_sha256=sha)


def build_vfm_feature_encoder(enc: Any) -> tuple[VFMFeatureEncoder, type]:
    """``model.encoder.kind=vda_fpn`` (a catalog entry): the VFM encoder and the pyramid class that
    takes its decoded levels (:class:`DecodedPyramid`, the SST only)."""
    return build_vfm_encoder(enc), DecodedPyramid


__all__ = ["IGNORED_BY_VDA_FPN", "VFM_OUT_CHANNELS", "VFM_WIDTHS", "DecodedPyramid", "VFMFeatureEncoder",
           "build_vfm_encoder", "build_vfm_feature_encoder"]
