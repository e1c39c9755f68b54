"""Converting the released PPMStereo / DynamicStereo checkpoints into ours, strictly.

- :mod:`~ppmstereo.convert.manifest`: the released tensor lists (``manifests/*.json``).
- :mod:`~ppmstereo.convert.rule_weights`: rule-made weights from a manifest (equivalence tests).
- :mod:`~ppmstereo.convert.released`: reading a released file into ``{name: tensor}``.
- :mod:`~ppmstereo.convert.mapping`: the name-mapping engine (rules, unused list, checks).
- :mod:`~ppmstereo.convert.specs`: one name map per released network.
- :mod:`~ppmstereo.convert.api`: ``convert_checkpoint(arch, src, out)`` and ``ARCHS``.

Command line: ``python scripts/convert_checkpoint.py --arch ARCH --src FILE --out FILE``.
"""

from ppmstereo.convert.api import ARCHS, Architecture, convert_checkpoint
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.manifest import Manifest, packaged_manifest, read_manifest
from ppmstereo.convert.mapping import MappingSpec, Rule, Unused, check_spec, convert_state_dict
from ppmstereo.convert.released import read_released_state_dict
from ppmstereo.convert.rule_weights import rule_state_dict, save_rule_checkpoint

__all__ = [
    "ARCHS",
    "Architecture",
    "ConversionError",
    "Manifest",
    "MappingSpec",
    "Rule",
    "Unused",
    "check_spec",
    "convert_checkpoint",
    "convert_state_dict",
    "packaged_manifest",
    "read_manifest",
    "read_released_state_dict",
    "rule_state_dict",
    "save_rule_checkpoint",
]
