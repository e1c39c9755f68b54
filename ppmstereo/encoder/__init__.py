"""Feature encoders (the CNN at 1/4; PPMStereo_VDA's VFM encoder), SST block (1/16), pyramids, context."""

from ppmstereo.encoder.attention import LinearAttentionLayer, TemporalAttentionLayer, linear_attention
from ppmstereo.encoder.context import ContextCNN, split_context
from ppmstereo.encoder.feature import FeatureEncoder, encode_pair
from ppmstereo.encoder.position import interpolate_time, sine_position_encoding_2d
from ppmstereo.encoder.residual import NORMS, ResidualBlock, make_norm
from ppmstereo.encoder.sst import FeaturePyramid, SSTBlock
from ppmstereo.encoder.vda_fpn import DecodedPyramid, VFMFeatureEncoder

__all__ = [
    "NORMS",
    "ContextCNN",
    "DecodedPyramid",
    "FeatureEncoder",
    "FeaturePyramid",
    "LinearAttentionLayer",
    "ResidualBlock",
    "SSTBlock",
    "TemporalAttentionLayer",
    "VFMFeatureEncoder",
    "encode_pair",
    "interpolate_time",
    "linear_attention",
    "make_norm",
    "sine_position_encoding_2d",
    "split_context",
]
