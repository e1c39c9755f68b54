"""Everything the demo writes into ``--out``, frame by frame.

Layout (``NNNNNN`` = source index - ``--start``: 000000 is the first frame read)::

    disparity/NNNNNN.npy|.pfm|.png   float32 pixels at the input resolution (png: d*256, uint16)
    confidence/NNNNNN.npy            float32 in (0, 1), when the model gives a confidence
    depth/NNNNNN.npy                 float32 metres, NaN where d + doffs <= 0   (with --calib)
    cloud/NNNNNN.ply                 coloured points, left camera, metres       (--calib --save-ply)
    disparity.mp4                    [left | disparity], one colour range for the whole video
    meta.json                        inputs, options, frame list, colour range, calibration, timing
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ppmstereo.demo.calibration import Calibration, depth_from_disparity
from ppmstereo.demo.disparity_files import DISP_FORMATS, write_disparity
from ppmstereo.demo.pointcloud import backproject, valid_points, write_ply
from ppmstereo.demo.runner import FramePrediction
from ppmstereo.demo.visualize import ColourRange

PathLike = Union[str, Path]

SUBDIRS = ("disparity", "confidence", "depth", "cloud")
_OUTPUT_FILE = re.compile(r"^\d{6}\.(npy|pfm|png|ply)$")


def clear_previous_outputs(out: Path) -> int:
    """Delete numbered files this exporter wrote into ``out`` earlier (and nothing else).

    Returns the number of files removed, so a shorter run never leaves stale frames behind.
    """
    removed = 0
    for sub in SUBDIRS:
        folder = out / sub
        if folder.is_dir():
            for path in folder.iterdir():
                if path.is_file() and _OUTPUT_FILE.match(path.name):
                    path.unlink()
                    removed += 1
    for name in ("disparity.mp4", "meta.json"):
        if (out / name).is_file():
            (out / name).unlink()
            removed += 1
    return removed


class Exporter:
    """Writes each :class:`FramePrediction` as it arrives; keeps only per-frame scalars.

    Args:
        out: the output folder.
        disp_format: ``npy`` | ``pfm`` | ``png16``.
        calib: calibration for depth and clouds, or None.
        save_ply: write ``cloud/`` (needs ``calib``).
        max_depth: drop points farther than this (metres), None = keep all.
        min_confidence: drop points whose confidence is below this, when a confidence exists.
    """

    def __init__(
        self,
        out: PathLike,
        disp_format: str = "npy",
        calib: Optional[Calibration] = None,
        save_ply: bool = False,
        max_depth: Optional[float] = None,
        min_confidence: Optional[float] = None,
    ) -> None:
        if disp_format not in DISP_FORMATS:
            raise ValueError(f"disparity format must be one of {DISP_FORMATS}, got {disp_format!r}")
        if save_ply and calib is None:
            raise ValueError("save_ply needs a calibration")
        self.out = Path(out)
        self.disp_format, self.calib, self.save_ply = disp_format, calib, save_ply
        self.max_depth, self.min_confidence = max_depth, min_confidence
        self.colour_range = ColourRange()
        self.disparity_paths: list[Path] = []
        self.frames: list[dict[str, Any]] = []
        self.points: list[int] = []
        self.has_confidence = False

    def add(self, pred: FramePrediction) -> None:
        """Write the files of one frame."""
        name = f"{pred.frame.number:06d}"
        d = pred.disparity
        self.disparity_paths.append(write_disparity(self.out / "disparity" / name, d, self.disp_format))
        self.colour_range.add(d)
        entry: dict[str, Any] = {"number": pred.frame.number, "source_index": pred.frame.source_index}
        if pred.confidence is not None:
            self.has_confidence = True
            (self.out / "confidence").mkdir(parents=True, exist_ok=True)
            np.save(self.out / "confidence" / f"{name}.npy", pred.confidence.astype(np.float32))
        if self.calib is not None:
            depth = depth_from_disparity(d, self.calib)
            (self.out / "depth").mkdir(parents=True, exist_ok=True)
            np.save(self.out / "depth" / f"{name}.npy", depth)
            if self.save_ply:
                mask = valid_points(depth, self.max_depth, pred.confidence, self.min_confidence)
                points = backproject(depth, self.calib, mask)
                write_ply(self.out / "cloud" / f"{name}.ply", points, pred.frame.left[mask])
                entry["points"] = int(mask.sum())
        self.frames.append(entry)

    def write_meta(self, meta: dict[str, Any]) -> Path:
        """Write ``meta.json``: ``meta`` plus the frame list and the colour range."""
        lo, hi = self.colour_range.range()
        body = {
            **meta,
            "disparity_format": self.disp_format,
            "colour_range_px": [lo, hi],
            "colour_range_method": "second pass: min of per-frame 1st and max of per-frame 99th percentiles over all frames",
            "confidence": self.has_confidence,
            "calibration": None if self.calib is None else self.calib.as_dict(),
            "frames": self.frames,
        }
        path = self.out / "meta.json"
        path.write_text(json.dumps(body, indent=2))
        return path


__all__ = ["SUBDIRS", "Exporter", "clear_previous_outputs"]
