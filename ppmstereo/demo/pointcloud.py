"""Coloured point clouds from metric depth: back-projection and binary PLY files.

Points are in the rectified **left** camera's frame, OpenCV convention, metres: x to the right,
y down, z forward, ``X = (u - cx) Z / fx``, ``Y = (v - cy) Z / fy`` at pixel centres ``(u, v)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import numpy as np

from ppmstereo.demo.calibration import Calibration

PathLike = Union[str, Path]


def valid_points(
    depth: np.ndarray,
    max_depth: Optional[float] = None,
    confidence: Optional[np.ndarray] = None,
    min_confidence: Optional[float] = None,
) -> np.ndarray:
    """``(H, W)`` bool: finite positive depth, ``<= max_depth`` and confidence ``>= min_confidence``.

    The confidence test applies only when both a map and a threshold are given.
    """
    mask = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        mask &= depth <= max_depth
    if confidence is not None and min_confidence is not None:
        mask &= confidence >= min_confidence
    return mask


def backproject(depth: np.ndarray, calib: Calibration, mask: np.ndarray) -> np.ndarray:
    """``(N, 3)`` float32 points of the pixels where ``mask`` (``(H, W)`` bool) holds, row-major."""
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    x = (u - calib.cx) * z / calib.fx
    y = (v - calib.cy) * z / calib.fy
    return np.stack([x, y, z], axis=1).astype(np.float32)


_PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: PathLike, points: np.ndarray, colors: np.ndarray) -> None:
    """Write a binary little-endian PLY with float x, y, z and uchar red, green, blue.

    Args:
        points: ``(N, 3)`` float; colors: ``(N, 3)`` uint8 RGB.
    """
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"need points (N, 3) and colors (N, 3), got {points.shape} and {colors.shape}")
    rec = np.empty(len(points), dtype=_PLY_DTYPE)
    for i, name in enumerate(("x", "y", "z")):
        rec[name] = points[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        rec[name] = colors[:, i]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment ppmstereo demo: left camera, metres, OpenCV axes\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())


def read_ply(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`: ``(N, 3)`` float32 points, ``(N, 3)`` uint8 colours."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if header[0] != "ply" or header[1] != "format binary_little_endian 1.0":
        raise ValueError(f"{path}: not a binary little-endian PLY")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    rec = np.frombuffer(data[end:], dtype=_PLY_DTYPE)
    if len(rec) != count:
        raise ValueError(f"{path}: header says {count} vertices, the body holds {len(rec)}")
    points = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    colors = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1)
    return points, colors


__all__ = ["backproject", "read_ply", "valid_points", "write_ply"]
