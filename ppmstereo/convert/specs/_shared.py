"""Stored-but-unused tensors common to both releases (the DynamicStereo backbone's)."""

from ppmstereo.convert.mapping import Unused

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

__all__ = ["TEMPORAL_QKV_UNUSED"]
