"""Stored-but-unused tensors common to both releases (the DynamicStereo backbone's)."""

from ppmstereo.convert.mapping import Rule, Unused

# DynamicStereo's ``Attention`` (models/core/update.py; the same class in PPMStereo's
# ppmtereo_update.py) builds ``qkv = nn.Linear(dim, 3 * dim, bias=False)``, but its forward uses
# the normed input itself, reshaped into heads, as q = k = v; only ``proj`` is applied. Every
# ``TimeAttnBlock`` (the 4 SST rounds and the 1/16 update block) stores that weight unread.
_QKV_REASON = (
    "TimeAttnBlock's Attention defines qkv but its forward uses the normed input as q = k = v "
    "(only proj is applied)"
)

TEMPORAL_QKV_UNUSED = tuple(
    Unused(name, _QKV_REASON)
    for name in (
        *(f"time_attn_blocks.{i}.temporal_attn.qkv.weight" for i in range(4)),
        "update_block16.time_attn.temporal_attn.qkv.weight",
    )
)

_S = r"update_block(?:16|08|04)"  # scale index in the replacement: see _scale_rules
_BLOCK = {"16": "0", "08": "1", "04": "2"}  # the release's update_block16/08/04 -> our scale 0/1/2


def _scale_rules(pattern: str, replacement: str) -> tuple[Rule, ...]:
    """One rule per scale: ``update_block{16,08,04}.<pattern>`` -> ``<prefix>.{0,1,2}.<replacement>``.

    ``replacement`` holds ``{i}`` for our scale index.
    """
    return tuple(
        Rule(rf"update_block{s}\.{pattern}", replacement.replace("{i}", i)) for s, i in _BLOCK.items()
    )


# The DynamicStereo backbone (both releases): feature encoder, SST block, update blocks.
BACKBONE_RULES: tuple[Rule, ...] = (
    Rule(r"time_embed", r"feature_pyramid.sst.time_embed"),
    Rule(r"fnet\.conv1\.(weight|bias)", r"feature_encoder.stem.0.\1"),
    Rule(r"fnet\.conv2\.(weight|bias)", r"feature_encoder.proj.\1"),
    Rule(r"fnet\.(layer\d\.\d\.(?:conv1|conv2|downsample\.0)\.(?:weight|bias))", r"feature_encoder.\1"),
    Rule(r"time_attn_blocks\.(\d+)\.temporal_attn\.proj\.(weight|bias)", r"feature_pyramid.sst.time_attn.\1.proj.\2"),
    Rule(r"time_attn_blocks\.(\d+)\.temporal_fc\.(weight|bias)", r"feature_pyramid.sst.time_attn.\1.fc.\2"),
    Rule(r"time_attn_blocks\.(\d+)\.temporal_norm1\.(weight|bias)", r"feature_pyramid.sst.time_attn.\1.norm.\2"),
    Rule(r"(self|cross)_attn_blocks\.(\d+)\.layers\.0\.(.*)", r"feature_pyramid.sst.\1_attn.\2.\3"),
    *_scale_rules(r"encoder\.convc2\.(weight|bias)", r"update_blocks.{i}.motion.corr_conv.\1"),
    *_scale_rules(r"encoder\.convf([12])\.(weight|bias)", r"update_blocks.{i}.motion.flow_conv\1.\2"),
    *_scale_rules(r"gru\.conv([zrq])1\.(.*)", r"update_blocks.{i}.gru.horizontal.\1.\2"),
    *_scale_rules(r"gru\.conv([zrq])2\.(.*)", r"update_blocks.{i}.gru.vertical.\1.\2"),
    *_scale_rules(r"gru\.conv([zrq])3\.(.*)", r"update_blocks.{i}.gru.temporal.\1.\2"),
    *_scale_rules(r"flow_head\.conv([12])\.(weight|bias)", r"update_blocks.{i}.flow_head.conv\1.\2"),
    Rule(r"update_block16\.time_attn\.temporal_attn\.proj\.(weight|bias)", r"update_blocks.0.attention.time_attn.proj.\1"),
    Rule(r"update_block16\.time_attn\.temporal_fc\.(weight|bias)", r"update_blocks.0.attention.time_attn.fc.\1"),
    Rule(r"update_block16\.time_attn\.temporal_norm1\.(weight|bias)", r"update_blocks.0.attention.time_attn.norm.\1"),
    Rule(r"update_block16\.space_attn\.encoder_layer\.(.*)", r"update_blocks.0.attention.space_attn.\1"),
)

__all__ = ["BACKBONE_RULES", "TEMPORAL_QKV_UNUSED"]
