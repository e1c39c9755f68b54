"""cocowy1/PPMStereo @69e9e5e (573 tensors) -> the ``ppmstereo_official`` preset.

Every tensor of ``manifests/ppmstereo_official.json`` must match exactly one rule below or be
listed in ``UNUSED`` with its reason. The unused list was checked by running the released
forward (eval mode, T = 6, all three scales) under a torch function mode that records every
parameter read: these 17 tensors, and no others, are never read.
"""

from ppmstereo.convert.mapping import MappingSpec, Rule, Unused
from ppmstereo.convert.specs._shared import TEMPORAL_QKV_UNUSED

_CONVNEXT_HEAD = (
    "ConvNeXt-V2 classification head: the release's ConvNeXtV2.forward returns the four stage "
    "maps (forward_features) and never applies the final norm or the 1000-class head"
)
# The release initialises its 64-channel motion state from inp with the 1/16 block's init_conv
# (the state is None only there); 1/8 and 1/4 receive the upsampled 1/16 state instead.
_LATER_INIT_CONV = (
    "motion-state init_conv of the 1/8 and 1/4 update blocks: the state is created at 1/16 "
    "only and upsampled to the later scales"
)

UNUSED: tuple[Unused, ...] = (
    Unused("cnet.convnext.norm.weight", _CONVNEXT_HEAD),
    Unused("cnet.convnext.norm.bias", _CONVNEXT_HEAD),
    Unused("cnet.convnext.head.weight", _CONVNEXT_HEAD),
    Unused("cnet.convnext.head.bias", _CONVNEXT_HEAD),
    *(
        Unused(f"update_block{scale}.encoder.init_conv.{layer}.{kind}", _LATER_INIT_CONV)
        for scale in ("08", "04")
        for layer in (0, 2)
        for kind in ("weight", "bias")
    ),
    *TEMPORAL_QKV_UNUSED,
)

# TODO(lead): the released -> ours name map, most specific rules first, e.g.
#   Rule(r"fnet\.conv1\.(weight|bias)", r"encoder.stem.conv.\1"),
#   Rule(r"update_block(16|08|04)\.flow_head\.conv(\d)\.(weight|bias)", r"update.s\1.flow_head.\2.\3"),
#   Rule(r"update_block(16|08|04)\.gru\.convz(\d)\.(weight|bias)", r"update.s\1.gru.zr\2.\3", part=0),
#   Rule(r"update_block(16|08|04)\.gru\.convr(\d)\.(weight|bias)", r"update.s\1.gru.zr\2.\3", part=1),
RULES: tuple[Rule, ...] = ()

SPEC = MappingSpec(name="ppmstereo_official", rules=RULES, unused=UNUSED)

__all__ = ["RULES", "SPEC", "UNUSED"]
