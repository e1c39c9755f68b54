"""Does a stereo pair look rectified? A check on matched ORB features of one frame.

In a rectified pair a scene point lies on the same row in both views and further left in the
right view (positive disparity ``x_left - x_right``). The check matches ORB features between the
views (Hamming distance, mutual best matches) and looks at the medians of the offsets, which
stay meaningful with a good share of wrong matches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

MIN_MATCHES = 20


@dataclass(frozen=True)
class RectificationReport:
    """Offsets of matched features between the views of one frame.

    Attributes:
        matches: number of mutual ORB matches.
        median_dy: median ``y_left - y_right`` in pixels (0 when rectified).
        median_dx: median ``x_left - x_right`` in pixels (> 0 for a left/right pair in order).
    """

    matches: int
    median_dy: float
    median_dx: float


MIN_SIDE = 256  # ORB's 31 px patches find little in smaller images: those are upscaled first


def match_offsets(left: np.ndarray, right: np.ndarray, features: int = 2000) -> Optional[RectificationReport]:
    """ORB matches between two RGB ``uint8 (H, W, 3)`` views; None when either has no features.

    Views whose shorter side is below ``MIN_SIDE`` are upscaled by a power of two for the
    detection; the offsets are in pixels of the given views.
    """
    orb = cv2.ORB_create(nfeatures=features)
    gray_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gray_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    factor = 1
    while min(gray_l.shape) * factor < MIN_SIDE:
        factor *= 2
    if factor > 1:
        gray_l, gray_r = (cv2.resize(g, None, fx=factor, fy=factor, interpolation=cv2.INTER_LINEAR) for g in (gray_l, gray_r))
    kp_l, des_l = orb.detectAndCompute(gray_l, None)
    kp_r, des_r = orb.detectAndCompute(gray_r, None)
    if des_l is None or des_r is None or len(kp_l) == 0 or len(kp_r) == 0:
        return None
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(des_l, des_r)
    if not matches:
        return RectificationReport(0, float("nan"), float("nan"))
    pl = np.array([kp_l[m.queryIdx].pt for m in matches], dtype=np.float64)
    pr = np.array([kp_r[m.trainIdx].pt for m in matches], dtype=np.float64)
    d = (pl - pr) / factor
    return RectificationReport(len(matches), float(np.median(d[:, 1])), float(np.median(d[:, 0])))


def rectification_warnings(left: np.ndarray, right: np.ndarray, max_dy: float = 1.0) -> list[str]:
    """One-line warnings about a pair that does not look rectified (empty when it does).

    Args:
        left, right: RGB ``uint8 (H, W, 3)`` views of the first frame.
        max_dy: largest median vertical offset in pixels that passes.
    """
    report = match_offsets(left, right)
    if report is None or report.matches < MIN_MATCHES:
        found = 0 if report is None else report.matches
        return [f"only {found} ORB matches on the first frame (< {MIN_MATCHES}): cannot check that the pair is rectified"]
    warnings = []
    if abs(report.median_dy) > max_dy:
        warnings.append(
            f"the pair does not look rectified: the median vertical offset of {report.matches} ORB "
            f"matches on the first frame is {report.median_dy:+.2f} px (more than {max_dy:g} px); "
            "the model matches along rows, so rectify the video first"
        )
    if report.median_dx < -max_dy:
        warnings.append(
            f"left and right look swapped: the median x_left - x_right of {report.matches} ORB matches "
            f"is {report.median_dx:+.2f} px, but disparity is positive; swap --left and --right"
        )
    return warnings


__all__ = ["MIN_MATCHES", "MIN_SIDE", "RectificationReport", "match_offsets", "rectification_warnings"]
