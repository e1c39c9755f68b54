"""facebookresearch/dynamic_stereo @c5077aa (274 tensors) -> the ``dynamicstereo`` preset.

Every tensor of ``manifests/dynamicstereo.json`` must match exactly one rule below or be
listed in ``UNUSED`` with its reason. The unused list was checked by running the released
forward (eval mode, T = 6, all three scales) under a torch function mode that records every
parameter read: these 5 tensors, and no others, are never read.
"""

from ppmstereo.convert.mapping import MappingSpec, Rule, Unused
from ppmstereo.convert.specs._shared import TEMPORAL_QKV_UNUSED

UNUSED: tuple[Unused, ...] = TEMPORAL_QKV_UNUSED

# TODO(lead): the released -> ours name map, most specific rules first, e.g.
#   Rule(r"fnet\.(.*)", r"encoder.\1"),
#   Rule(r"update_block(16|08|04)\.mask\.(\d)\.(weight|bias)", r"update.s\1.mask.\2.\3"),
RULES: tuple[Rule, ...] = ()

SPEC = MappingSpec(name="dynamicstereo", rules=RULES, unused=UNUSED)

__all__ = ["RULES", "SPEC", "UNUSED"]
