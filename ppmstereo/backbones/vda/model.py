"""Video Depth Anything Small (ViT-S/14 + temporal DPT head), our own port, and its taps.

Attribution: the network facts (DINOv2 ViT-S/14 with intermediate blocks 2, 5, 8, 11; the
temporal DPT head with features 64 and out channels 48/96/192/384; the tensor names) come from
Video Depth Anything (DepthAnything/Video-Depth-Anything, Apache-2.0; the Small weights are
Apache-2.0 too). The code is ours; see ``vit.py``, ``dpt.py``, ``temporal.py``.

``VideoDepthAnythingS().state_dict()`` has the 351 names and shapes of upstream
``VideoDepthAnything(encoder='vits', features=64, out_channels=[48, 96, 192, 384])``
(343 parameters, 8 frame-table buffers), so the official file loads strictly.

Two ways in:

* :meth:`depth` is upstream's ``forward``: (B, T, 3, H, W), H and W multiples of 14, already
  resized and normalised by the caller -> (B, T, H, W), bilinear back to (H, W), ReLU.
* :meth:`features` returns the four 64-channel taps PPMStereo_VDA feeds its encoder, at 1/4,
  1/8, 1/16 and 1/32 of the pre-resize input. Which head tensors those are, the release does
  not decide (its own head returns one 32-channel map and its variant crashes); two readings:

  - ``rn`` (reading A, our default): ``layer1_rn, layer2_rn, layer3_rn, layer4_rn``, the
    head's raw per-level maps, the shape the decoder's ConvNeXt-FPN twin takes; the 1/16 and
    1/32 taps mix frames, the 1/4 and 1/8 taps are per frame;
  - ``paths`` (reading B): ``path_2, path_3, path_4, layer4_rn``, after the temporal modules;
    every tap mixes frames.

:func:`release_input` is the release's wrapper: [-1, 1] images, resized by 7/8 (bilinear,
``align_corners=False``) so that the patch grid is exactly H/16 x W/16.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.spec.choices import VDA_NORMALIZE
from ppmstereo.backbones.vda.dpt import DPTTemporalHead
from ppmstereo.backbones.vda.temporal import MAX_FRAMES, check_frames, sinusoid_table
from ppmstereo.backbones.vda.vit import PATCH, DinoViTS14

BLOCKS = (2, 5, 8, 11)  # ViT-S blocks whose tokens feed the head
TAPS = {  # model.encoder.vda.taps (the names are choices.VDA_TAPS)
    "rn": ("layer1_rn", "layer2_rn", "layer3_rn", "layer4_rn"),
    "paths": ("path_2", "path_3", "path_4", "layer4_rn"),
}
NORMALIZE = VDA_NORMALIZE  # model.encoder.vda.normalize; none = the release
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESIZE = 7 / 8  # the release's input resize: patch grid = H/16 x W/16


def release_input(images: Tensor, normalize: str = "none") -> Tensor:
    """(N, 3, H, W) in [-1, 1] -> (N, 3, 7H/8, 7W/8) as the release feeds VDA.

    ``normalize='imagenet'`` maps [-1, 1] to [0, 1] and applies ImageNet's mean and std (what
    upstream's own inference does; the release does not)."""
    if normalize not in NORMALIZE:
        raise ValueError(f"model.encoder.vda.normalize must be one of {NORMALIZE}, got {normalize!r}")
    h, w = images.shape[-2:]
    x = F.interpolate(images, size=(int(h * RESIZE), int(w * RESIZE)), mode="bilinear", align_corners=False)
    if normalize == "imagenet":
        mean = x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        std = x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
        x = ((x + 1.0) / 2.0 - mean) / std
    return x


class VideoDepthAnythingS(nn.Module):
    """Video Depth Anything Small with upstream's tensor names (``pretrained.*``, ``head.*``)."""

    def __init__(self) -> None:
        super().__init__()
        self.pretrained = DinoViTS14()
        self.head = DPTTemporalHead(self.pretrained.embed_dim, max_frames=MAX_FRAMES)

    def _run(self, x: Tensor, upto: str) -> tuple[dict[str, Tensor], tuple[int, ...]]:
        if x.dim() != 5 or x.shape[2] != 3:
            raise ValueError(f"Video Depth Anything expects (B, T, 3, H, W), got {tuple(x.shape)}")
        b, t, _, h, w = x.shape
        check_frames(t)  # before the ViT runs
        if h % PATCH or w % PATCH:
            raise ValueError(f"Video Depth Anything needs H and W multiples of {PATCH}, got {h}x{w}")
        tokens = self.pretrained.intermediate(x.flatten(0, 1), BLOCKS)
        return self.head(tokens, (h // PATCH, w // PATCH), t, upto), (b, t, h, w)

    def depth(self, x: Tensor) -> Tensor:
        """x: (B, T, 3, H, W) prepared images -> relative depth (B, T, H, W), upstream's forward."""
        maps, (b, t, h, w) = self._run(x, "depth")
        depth = F.interpolate(maps["depth"], size=(h, w), mode="bilinear", align_corners=True)
        return F.relu(depth).squeeze(1).unflatten(0, (b, t))

    def features(self, x: Tensor, taps: str = "rn") -> list[Tensor]:
        """x: (B, T, 3, H', W') prepared images -> four (B*T, 64, ., .) taps at 4, 2, 1 and 1/2
        times the patch grid (1/4 ... 1/32 of the pre-resize input), per ``TAPS[taps]``."""
        if taps not in TAPS:
            raise ValueError(f"model.encoder.vda.taps must be one of {tuple(TAPS)}, got {taps!r}")
        maps, _ = self._run(x, "rn" if taps == "rn" else "paths")
        return [maps[name] for name in TAPS[taps]]

    def recomputed_buffers(self) -> dict[str, Tensor]:
        """What every frame-table buffer must hold (a loaded file is checked against it)."""
        return {name: sinusoid_table(buf.shape[1], buf.shape[2], device="cpu") for name, buf in self.named_buffers()}


def mixes_frames(taps: str) -> tuple[bool, ...]:
    """Per tap (1/4, 1/8, 1/16, 1/32): whether it depends on other frames of the clip."""
    return {"rn": (False, False, True, True), "paths": (True, True, True, True)}[taps]


__all__ = ["BLOCKS", "NORMALIZE", "TAPS", "VideoDepthAnythingS", "mixes_frames", "release_input"]
