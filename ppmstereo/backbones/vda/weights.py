"""Loading the official Video Depth Anything Small file into :class:`VideoDepthAnythingS`.

Accepted: upstream's ``video_depth_anything_vits.pth`` (a bare state dict of 351 tensors), or
the same under ``model`` / ``state_dict``, with ``module.`` / ``model.`` / ``backbone.``
prefixes (a training wrapper's, or PPMStereo_VDA's own ``backbone.``). Read with
``weights_only=True``. Before anything is copied:

* a key report names the missing, unexpected and mis-shaped tensors (a Base or Large file, or
  an image Depth-Anything-V2 file, gets that report and a guess of what it is, not a crash);
* the 8 stored frame-position buffers must equal the recomputed sinusoid tables.

Returns the file's SHA-256, which the model records (``VFMFeatureEncoder.weights_source``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Union

import torch

from ppmstereo.backbones.vda.model import VideoDepthAnythingS
from ppmstereo.hashing import sha256_of
from ppmstereo.state_dict import compare_state_dict, describe_key_report
from ppmstereo.weight_files import WeightFileError, read_state_dict_file, strip_common_prefixes

WEIGHTS_KEY = "model.encoder.vda.weights"
_PREFIXES = ("backbone.", "module.", "model.")


def _guess(state: Mapping[str, torch.Tensor]) -> str:
    """What a file that does not match looks like, from its names and widths."""
    embed = state.get("pretrained.cls_token")
    width = int(embed.shape[-1]) if isinstance(embed, torch.Tensor) else None
    sizes = {384: "Small", 768: "Base", 1024: "Large", 1536: "Giant"}
    if width is None:
        return "it has no pretrained.cls_token: not a (Video) Depth Anything file"
    kind = sizes.get(width, f"width {width}")
    if not any(k.startswith("head.motion_modules.") for k in state):
        return f"it looks like an image Depth-Anything-V2 {kind} file (no temporal modules)"
    if kind != "Small":
        return f"it looks like Video Depth Anything {kind}; only Small (ViT-S, Apache-2.0) is supported"
    return "it is Video Depth Anything Small with other tensors"


def load_vda_weights(vda: VideoDepthAnythingS, path: Union[str, Path]) -> str:
    """Load the official file strictly into ``vda``; return its SHA-256. Errors name ``path``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Video Depth Anything weights not found: {path} ({WEIGHTS_KEY})")
    try:
        state = strip_common_prefixes(read_state_dict_file(path, what="released checkpoint"), _PREFIXES)
    except WeightFileError as exc:
        raise ValueError(f"{exc} ({WEIGHTS_KEY})") from None
    report = compare_state_dict(vda, state)
    if any(report.values()):
        raise ValueError(
            f"Video Depth Anything weights {path} ({WEIGHTS_KEY}) do not match Video Depth Anything Small: "
            f"{describe_key_report(report)}; {_guess(state)}"
        )
    bad = [name for name, want in vda.recomputed_buffers().items()
           if not torch.allclose(state[name].float(), want, atol=1e-6, rtol=0)]
    if bad:
        raise ValueError(
            f"Video Depth Anything weights {path}: {len(bad)} stored frame-position tables differ from the "
            f"sinusoid they must hold [{', '.join(bad[:3])}]: the file is damaged or not upstream's"
        )
    vda.load_state_dict(state, strict=True)
    return sha256_of(path)


__all__ = ["WEIGHTS_KEY", "load_vda_weights"]
