"""Building ``model.encoder.kind=vda_fpn`` from its config (the checks, the frozen weights)."""

from __future__ import annotations

from typing import Any

from ppmstereo.encoder.vda import VideoDepthAnythingS
from ppmstereo.encoder.vfm import VFM_OUT_CHANNELS, DecodedPyramid, VFMFeatureEncoder

#: model.encoder fields that vda_fpn does not read (its widths and norm are the release's)
IGNORED_BY_VDA_FPN = ("stem_channels", "stage_channels", "norm")


def build_vfm_encoder(enc: Any) -> VFMFeatureEncoder:
    """The VFM encoder; ``enc.vda.weights`` (a local file) fills the frozen VDA, else it stays
    random and is reported by ``frozen_weights_missing`` (a forward runs; training refuses)."""
    if enc.feature_dim != VFM_OUT_CHANNELS:
        raise ValueError(
            f"model.encoder.kind=vda_fpn has the release's fixed widths (output {VFM_OUT_CHANNELS} channels): "
            f"model.encoder.feature_dim={enc.feature_dim} contradicts it (it does not read "
            f"{', '.join('model.encoder.' + k for k in IGNORED_BY_VDA_FPN)})"
        )
    vda = VideoDepthAnythingS()
    weights, sha = enc.vda.weights, None
    if weights:
        from ppmstereo.encoder.vda_weights import load_vda_weights

        sha = load_vda_weights(vda, weights)
    return VFMFeatureEncoder(vda, taps=enc.vda.taps, normalize=enc.vda.normalize, weights=weights or None,
                             weights_sha256=sha)


def build_vfm_feature_encoder(enc: Any) -> tuple[VFMFeatureEncoder, type]:
    """``model.encoder.kind=vda_fpn`` (a catalog entry): the VFM encoder and the pyramid class that
    takes its decoded levels (:class:`~ppmstereo.encoder.vfm.DecodedPyramid`, the SST only)."""
    return build_vfm_encoder(enc), DecodedPyramid


__all__ = ["build_vfm_feature_encoder", "IGNORED_BY_VDA_FPN", "build_vfm_encoder"]
