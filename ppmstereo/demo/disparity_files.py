"""Disparity map files: ``npy`` (float32), ``pfm`` (float32) and ``png16`` (KITTI convention).

``png16`` stores ``round(d * 256)`` in a 16-bit PNG, 0 meaning invalid (so ``d <= 0`` is written
as 0 and ``d`` is clipped at 65535 / 256 = 255.996 px); read back it is ``value / 256``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Union

import cv2
import numpy as np

from ppmstereo.data.io import read_pfm, write_pfm

PathLike = Union[str, Path]

DISP_FORMATS = ("npy", "pfm", "png16")
SUFFIX = {"npy": ".npy", "pfm": ".pfm", "png16": ".png"}


def write_disparity(stem: PathLike, disparity: np.ndarray, fmt: str = "npy") -> Path:
    """Write ``(H, W)`` float pixels to ``stem`` + the format's suffix; returns the path."""
    if fmt not in DISP_FORMATS:
        raise ValueError(f"disparity format must be one of {DISP_FORMATS}, got {fmt!r}")
    path = Path(str(stem) + SUFFIX[fmt])
    path.parent.mkdir(parents=True, exist_ok=True)
    d = np.asarray(disparity, dtype=np.float32)
    if fmt == "npy":
        np.save(path, d)
    elif fmt == "pfm":
        write_pfm(path, d)
    else:
        scaled = np.where(d > 0, np.rint(d * 256.0), 0.0)
        if not cv2.imwrite(str(path), np.clip(scaled, 0, 65535).astype(np.uint16)):
            raise OSError(f"cannot write {path}")
    return path


def read_disparity(path: PathLike) -> np.ndarray:
    """Read a file of :func:`write_disparity` (format from the suffix) as float32 ``(H, W)``."""
    path = Path(path)
    if path.suffix == ".npy":
        return np.load(path).astype(np.float32)
    if path.suffix == ".pfm":
        return read_pfm(path)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise ValueError(f"{path} is not a 16-bit disparity PNG")
    return raw.astype(np.float32) / 256.0


__all__ = ["DISP_FORMATS", "SUFFIX", "read_disparity", "write_disparity"]
