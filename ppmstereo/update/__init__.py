"""Update block: motion encoder, 3-D separable ConvGRU, flow / mask / confidence heads, upsampling."""

from ppmstereo.update.attention import UpdateAttention
from ppmstereo.update.block import UpdateBlock, from_video, to_video
from ppmstereo.update.gru import AxisGRU, SeparableConvGRU3D
from ppmstereo.update.heads import MASK_KINDS, ConfidenceHead, ConvexMask, FlowHead3D
from ppmstereo.update.motion import CorrMixer, MotionEncoder
from ppmstereo.update.upsample import convex_upsample_2d, convex_upsample_3d, resize_flow

__all__ = [
    "MASK_KINDS",
    "AxisGRU",
    "ConfidenceHead",
    "ConvexMask",
    "CorrMixer",
    "FlowHead3D",
    "MotionEncoder",
    "SeparableConvGRU3D",
    "UpdateAttention",
    "UpdateBlock",
    "convex_upsample_2d",
    "convex_upsample_3d",
    "from_video",
    "resize_flow",
    "to_video",
]
