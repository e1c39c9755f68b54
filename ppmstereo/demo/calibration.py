"""Camera calibration of a rectified pair, and disparity -> metric depth.

Two file formats (``--calib``):

* JSON ``{"fx": .., "fy": .., "cx": .., "cy": .., "baseline": .., "doffs": ..}``: focal lengths
  and principal point of the rectified **left** camera in pixels, ``baseline`` in **metres**,
  ``doffs`` in pixels (optional, default 0). Optional ``"width"``, ``"height"``: the image size the
  intrinsics are for (checked against the input). Any other key is an error (so that, for
  example, ``baseline_mm`` is not silently ignored).
* Middlebury ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``cam1=[...]``, ``doffs=``,
  ``baseline=`` in **millimetres**, ``width=``, ``height=``, other keys ignored.

Depth in metres is ``Z = fx * baseline / (d + doffs)`` where ``d + doffs > 0``, NaN elsewhere
(``doffs`` = x-difference of the principal points, ``cx_right - cx_left``, Middlebury's
convention).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from ppmstereo.demo.errors import DemoError

PathLike = Union[str, Path]

JSON_KEYS = ("fx", "fy", "cx", "cy", "baseline", "doffs", "width", "height")
LARGE_BASELINE_M = 5.0  # beyond this a JSON baseline is probably in millimetres


@dataclass(frozen=True)
class Calibration:
    """Rectified stereo intrinsics of the left camera.

    Attributes:
        fx, fy, cx, cy: pixels. baseline: metres (> 0). doffs: pixels.
        width, height: image size the intrinsics are for, if the file says.
        source: the file it was read from.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    doffs: float = 0.0
    width: Optional[int] = None
    height: Optional[int] = None
    source: str = ""

    def check_size(self, height: int, width: int) -> None:
        """Raise DemoError when the calibration names another image size than ``(height, width)``."""
        if self.width is not None and self.height is not None and (self.width, self.height) != (width, height):
            raise DemoError(
                f"calibration {self.source} is for {self.width}x{self.height} images, the input is "
                f"{width}x{height}; calibrate (or scale the intrinsics) for the input resolution"
            )

    def as_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "baseline_m": self.baseline,
                "doffs_px": self.doffs, "source": self.source}


def _number(value: object, key: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DemoError(f"calibration {path}: {key!r} must be a finite number, got {value!r}")
    return float(value)


def _validated(calib: Calibration) -> Calibration:
    for key in ("fx", "fy", "baseline"):
        if getattr(calib, key) <= 0:
            raise DemoError(f"calibration {calib.source}: {key} must be > 0, got {getattr(calib, key)}")
    return calib


def read_json_calibration(path: Path) -> Calibration:
    """Read the JSON format (baseline in metres); see the module docstring."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DemoError(f"cannot read calibration JSON {path}: {exc}") from None
    if not isinstance(data, dict):
        raise DemoError(f"calibration {path} must hold a JSON object with keys {JSON_KEYS[:6]}")
    unknown = sorted(set(data) - set(JSON_KEYS))
    if unknown:
        raise DemoError(f"calibration {path}: unknown keys {unknown}; expected {list(JSON_KEYS)} (baseline in metres)")
    missing = [k for k in ("fx", "fy", "cx", "cy", "baseline") if k not in data]
    if missing:
        raise DemoError(f"calibration {path} lacks {missing}; expected {list(JSON_KEYS[:6])} (baseline in metres)")
    vals = {k: _number(data[k], k, path) for k in ("fx", "fy", "cx", "cy", "baseline")}
    doffs = _number(data.get("doffs", 0.0), "doffs", path)
    size = [data.get(k) for k in ("width", "height")]
    if any(s is not None for s in size) and not all(isinstance(s, int) and s > 0 for s in size):
        raise DemoError(f"calibration {path}: width and height must both be positive integers, got {size}")
    return _validated(Calibration(**vals, doffs=doffs, width=size[0], height=size[1], source=str(path)))


_MATRIX = re.compile(r"\[([^\]]*)\]")


def read_middlebury_calibration(path: Path) -> Calibration:
    """Read a Middlebury ``calib.txt`` (baseline in millimetres); see the module docstring."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DemoError(f"cannot read calibration {path}: {exc}") from None
    fields = {}
    for line in text.splitlines():
        if "=" in line:
            key, value = line.split("=", 1)
            fields[key.strip()] = value.strip()
    missing = [k for k in ("cam0", "baseline") if k not in fields]
    if missing:
        raise DemoError(f"calibration {path} lacks {missing}; expected a Middlebury calib.txt (cam0=[...], baseline= in mm, doffs=)")
    match = _MATRIX.search(fields["cam0"])
    try:
        values = [float(v) for v in re.split(r"[\s;,]+", match.group(1).strip())] if match else []
        baseline_mm = float(fields["baseline"])
        doffs = float(fields.get("doffs", 0.0))
        width = int(fields["width"]) if "width" in fields else None
        height = int(fields["height"]) if "height" in fields else None
    except ValueError as exc:
        raise DemoError(f"calibration {path}: cannot parse a number ({exc})") from None
    if len(values) != 9:
        raise DemoError(f"calibration {path}: cam0 must be a 3x3 matrix [fx 0 cx; 0 fy cy; 0 0 1], got {fields['cam0']!r}")
    return _validated(Calibration(
        fx=values[0], fy=values[4], cx=values[2], cy=values[5], baseline=baseline_mm / 1000.0,
        doffs=doffs, width=width, height=height, source=str(path),
    ))


def read_calibration(path: PathLike) -> tuple[Calibration, list[str]]:
    """Read ``path`` (``.json`` or a Middlebury text file) and return it with any warnings.

    Raises:
        DemoError: naming the file when it is missing, unparsable, lacks a key or has a bad value.
    """
    path = Path(path)
    if not path.is_file():
        raise DemoError(f"calibration file not found: {path}")
    if path.suffix.lower() == ".json":
        calib = read_json_calibration(path)
        warnings = []
        if calib.baseline > LARGE_BASELINE_M:
            warnings.append(
                f"calibration {path}: baseline {calib.baseline:g} m is very large; the JSON baseline is in "
                "metres (Middlebury calib.txt uses millimetres)"
            )
        return calib, warnings
    return read_middlebury_calibration(path), []


def depth_from_disparity(disparity: np.ndarray, calib: Calibration) -> np.ndarray:
    """Metric depth ``Z = fx * B / (d + doffs)``; NaN where ``d + doffs <= 0``.

    Args:
        disparity: ``(H, W)`` float pixels (positive convention, left view).
    Returns:
        ``(H, W)`` float32 metres.
    """
    denom = disparity.astype(np.float64) + calib.doffs
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(denom > 0, calib.fx * calib.baseline / denom, np.nan)
    return depth.astype(np.float32)


__all__ = [
    "Calibration",
    "depth_from_disparity",
    "read_calibration",
    "read_json_calibration",
    "read_middlebury_calibration",
]
