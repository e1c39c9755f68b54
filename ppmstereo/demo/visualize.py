"""Colour-mapped disparity video with one colour range for the whole video.

The range comes from a second pass: while the disparities are computed, :class:`ColourRange`
keeps each frame's 1st and 99th percentile (two numbers a frame); the range is the lowest
1st and the highest 99th percentile over all frames. :func:`write_video` then reads the saved
disparities back one at a time and maps every frame with that same range (no flicker from
per-frame normalisation; values are normalised in float before the 8-bit colour map).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional, Union

import cv2
import numpy as np

PathLike = Union[str, Path]


class ColourRange:
    """Per-frame robust extremes, combined into one range ``(lo, hi)`` over the video."""

    def __init__(self, low_pct: float = 1.0, high_pct: float = 99.0) -> None:
        self.low_pct, self.high_pct = low_pct, high_pct
        self.lows: list[float] = []
        self.highs: list[float] = []

    def add(self, disparity: np.ndarray) -> None:
        """Record one ``(H, W)`` frame (non-finite values ignored)."""
        finite = disparity[np.isfinite(disparity)]
        if finite.size:
            lo, hi = np.percentile(finite, [self.low_pct, self.high_pct])
            self.lows.append(float(lo))
            self.highs.append(float(hi))

    def range(self) -> tuple[float, float]:
        """``(lo, hi)`` with ``hi > lo``; ``(0, 1)`` before any frame."""
        if not self.lows:
            return 0.0, 1.0
        lo, hi = min(self.lows), max(self.highs)
        return lo, hi if hi > lo else lo + 1.0


def colourise(disparity: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``(H, W)`` float -> ``(H, W, 3)`` uint8 BGR (turbo colour map: near = red, far = blue)."""
    norm = (np.nan_to_num(disparity, nan=lo) - lo) / (hi - lo)
    grey = (np.clip(norm, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return cv2.applyColorMap(grey, cv2.COLORMAP_TURBO)


def write_video(
    path: PathLike,
    lefts: Iterable[np.ndarray],
    disparities: Iterable[np.ndarray],
    lo: float,
    hi: float,
    fps: Optional[float] = None,
) -> int:
    """Write ``[left view | colour-mapped disparity]`` frames to an mp4 (``mp4v``).

    Args:
        lefts: RGB ``uint8 (H, W, 3)`` per frame; disparities: ``(H, W)`` float per frame.
        lo, hi: the fixed colour range. fps: frame rate (default 10).
    Returns:
        The number of frames written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = None
    count = 0
    try:
        for left, disp in zip(lefts, disparities):
            frame = np.concatenate([np.ascontiguousarray(left[:, :, ::-1]), colourise(disp, lo, hi)], axis=1)
            h, w = frame.shape[:2]
            if (h % 2) or (w % 2):  # many players need even sizes
                frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            if writer is None:
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps or 10.0),
                                         (frame.shape[1], frame.shape[0]))
                if not writer.isOpened():
                    raise OSError(f"cannot open {path} for writing (OpenCV mp4v)")
            writer.write(frame)
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return count


__all__ = ["ColourRange", "colourise", "write_video"]
