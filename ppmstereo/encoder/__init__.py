"""Feature encoder (1/4), SST block (1/16), feature pyramid and context encoders."""

from ppmstereo.encoder.attention import LinearAttentionLayer, TemporalAttentionLayer, linear_attention
from ppmstereo.encoder.context import CONTEXT_KINDS, ContextCNN, split_context
from ppmstereo.encoder.feature import FeatureEncoder, encode_pair
from ppmstereo.encoder.position import interpolate_time, sine_position_encoding_2d
from ppmstereo.encoder.residual import NORMS, ResidualBlock, make_norm
from ppmstereo.encoder.sst import FeaturePyramid, SSTBlock

__all__ = [
    "CONTEXT_KINDS",
    "NORMS",
    "ContextCNN",
    "FeatureEncoder",
    "FeaturePyramid",
    "LinearAttentionLayer",
    "ResidualBlock",
    "SSTBlock",
    "TemporalAttentionLayer",
    "encode_pair",
    "interpolate_time",
    "linear_attention",
    "make_norm",
    "sine_position_encoding_2d",
    "split_context",
]
