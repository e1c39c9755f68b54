"""cocowy1/PPMStereo @69e9e5e ``PPMStereo_VDA`` (964 tensors) -> the ``ppmstereo_vda`` preset.

The released PPMStereo's names (``ppmstereo_official``), with its feature encoder replaced by
``MultiLevelEncoder_VFM`` (``fnet.*``: the stem, five residual stages, three up-convolutions and
three decoders, ours in ``ppmstereo/encoder/vda_fpn.py`` under the same names) and the frozen Video
Depth Anything Small under ``backbone.*`` (ours: ``feature_encoder.vda.*``, upstream's own names).
No checkpoint of this network is published; the map serves a user's own release-trained file
and the equivalence test. Stored but unused: the released PPMStereo's 17 tensors. Upstream's
``mask_token`` and ``refinenet4.resConfUnit1`` are never read either, but our VDA keeps them
so that upstream's file loads strictly, so they are mapped, not dropped.
"""

from ppmstereo.convert.mapping import MappingSpec, Rule
from ppmstereo.convert.specs.ppmstereo_official import RULES as PPMSTEREO_RULES
from ppmstereo.convert.specs.ppmstereo_official import UNUSED

RULES: tuple[Rule, ...] = (
    *PPMSTEREO_RULES,
    Rule(r"fnet\.((?:upconv_(?:16|8|4)\.1|decode_(?:16|8|4)x\.[03])\.(?:weight|bias))", r"feature_encoder.\1"),
    Rule(r"backbone\.(.*)", r"feature_encoder.vda.\1"),
)

SPEC = MappingSpec(name="ppmstereo_vda", rules=RULES, unused=UNUSED)

__all__ = ["RULES", "SPEC"]
