"""1-D epipolar correlation pyramid: ``reg`` (stored volume) and ``alt`` (on the fly)."""

from ppmstereo.correlation.pyramid import (
    CORR_IMPLS,
    CORR_POOLS,
    AltCorrVolume,
    Correlation1D,
    CorrVolume,
    RegCorrVolume,
    min_feature_width,
)

__all__ = ["CORR_IMPLS", "CORR_POOLS", "min_feature_width", "AltCorrVolume", "Correlation1D", "CorrVolume", "RegCorrVolume"]
