"""facebookresearch/dynamic_stereo @c5077aa (274 tensors) -> the ``dynamicstereo`` preset.

Every tensor of ``manifests/dynamicstereo.json`` must match exactly one rule below or be
listed in ``UNUSED`` with its reason. The unused list was checked by running the released
forward (eval mode, T = 6, all three scales) under a torch function mode that records every
parameter read: these 5 tensors, and no others, are never read.
"""

from ppmstereo.convert.mapping import MappingSpec, Rule, Unused  # noqa: F401
from ppmstereo.convert.specs._shared import BACKBONE_RULES, TEMPORAL_QKV_UNUSED, _scale_rules

UNUSED: tuple[Unused, ...] = TEMPORAL_QKV_UNUSED

# DynamicStereo's update block: the plain motion encoder and the 2-D convex mask.
RULES: tuple[Rule, ...] = (
    *BACKBONE_RULES,
    *_scale_rules(r"encoder\.convc1\.(weight|bias)", r"update_blocks.{i}.motion.corr_in.\1"),
    *_scale_rules(r"encoder\.conv\.(weight|bias)", r"update_blocks.{i}.motion.fuse.\1"),
    *_scale_rules(r"mask\.0\.(weight|bias)", r"update_blocks.{i}.mask.conv1.\1"),
    *_scale_rules(r"mask\.2\.(weight|bias)", r"update_blocks.{i}.mask.conv2.\1"),
)

SPEC = MappingSpec(name="dynamicstereo", rules=RULES, unused=UNUSED)

__all__ = ["RULES", "SPEC", "UNUSED"]
