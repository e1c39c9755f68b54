"""cocowy1/PPMStereo @69e9e5e (573 tensors) -> the ``ppmstereo_official`` preset.

Every tensor of ``manifests/ppmstereo_official.json`` must match exactly one rule below or be
listed in ``UNUSED`` with its reason. The unused list was checked by running the released
forward (eval mode, T = 6, all three scales) under a torch function mode that records every
parameter read: these 17 tensors, and no others, are never read.
"""

from ppmstereo.convert.mapping import MappingSpec, Rule, Unused
from ppmstereo.convert.specs._shared import BACKBONE_RULES, TEMPORAL_QKV_UNUSED, _scale_rules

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

# PPMStereo adds the ConvNeXt-FPN context, the recurrent motion encoder with its correlation
# mixer, the 3-D convex mask, the confidence head and the memory (to_qk, to_v, beta = alpha).
RULES: tuple[Rule, ...] = (
    *BACKBONE_RULES,
    Rule(r"cnet\.convnext\.((?:downsample_layers|stages)\..*)", r"context_encoder.convnext.\1"),
    Rule(r"cnet\.((?:upconv|decode)_\d+x?\.\d\.(?:weight|bias))", r"context_encoder.\1"),
    Rule(r"att\.(\d)\.to_qk\.weight", r"memories.\1.to_qk.weight"),
    *_scale_rules(r"encoder\.convc1\.conv_list\.(\d)\.(weight|bias)", r"update_blocks.{i}.motion.corr_in.depthwise.\1.\2"),
    *_scale_rules(r"encoder\.convc1\.ffn1\.(\d)\.(weight|bias)", r"update_blocks.{i}.motion.corr_in.ffn_in.\1.\2"),
    *_scale_rules(r"encoder\.convc1\.ffn2\.(\d)\.(weight|bias)", r"update_blocks.{i}.motion.corr_in.ffn_out.\1.\2"),
    *_scale_rules(r"encoder\.convc1\.pw\.(weight|bias)", r"update_blocks.{i}.motion.corr_in.pointwise.\1"),
    *_scale_rules(r"encoder\.final_conv\.(weight|bias)", r"update_blocks.{i}.motion.fuse.\1"),
    Rule(r"update_block16\.encoder\.init_conv\.(\d)\.(weight|bias)", r"update_blocks.0.motion.state_init.\1.\2"),
    *_scale_rules(r"uncertainty\.0\.(weight|bias)", r"update_blocks.{i}.conf_head.conv1.\1"),
    *_scale_rules(r"uncertainty\.2\.(weight|bias)", r"update_blocks.{i}.conf_head.conv2.\1"),
    *_scale_rules(r"mask_3d\.0\.(weight|bias)", r"update_blocks.{i}.mask.conv1.\1"),
    *_scale_rules(r"mask_3d\.2\.(weight|bias)", r"update_blocks.{i}.mask.conv2.\1"),
    *_scale_rules(r"aggregator\.beta", r"memories.{i}.alpha"),
    *_scale_rules(r"aggregator\.to_v\.weight", r"memories.{i}.to_v.weight"),
)

SPEC = MappingSpec(name="ppmstereo_official", rules=RULES, unused=UNUSED)

__all__ = ["RULES", "SPEC", "UNUSED"]
