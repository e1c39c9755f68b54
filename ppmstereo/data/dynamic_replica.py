"""Dynamic Replica (DynamicStereo) stereo videos, read from the jgz index without PyTorch3D.

Directory tree (``root`` = ``data.roots.dynamic_replica``; every path inside the index is
relative to ``<root>/<split>/``)::

    <root>/<split>/                                   split: train | valid | test
      frame_annotations_<split>.jgz                   gzip JSON list, one object per (sequence, camera, frame)
      <seq>_source_left/images/<seq>_source_left-0000.png
      <seq>_source_left/depths/<seq>_source_left_0000.geometric.png
      <seq>_source_left/masks/...    <seq>_source_right/...
    <root>/real/<name>/test/frame_annotations_test.jgz   (spec.split = "real/<name>")

Disparity (``shared/reference/dynamic_replica.md`` §4): the left and right viewpoints of the
clip's **first** frame give ``S = fx_L · (T_R.x − T_L.x)`` (NDC → pixels, both intrinsics
formats, baseline asserted positive); every frame gets ``d = S / max(Z, 1e-5)`` with Z < 1e-5,
NaN/inf depth and d ≥ 512 invalid (d = 0 there).

Clips:
- ``train``: starts every 3 frames; the temporal stride is drawn per epoch (``set_epoch``) from
  a generator seeded by ``(seed, epoch, clip)``, uniformly among the strides 1..5 that fit
  (DynamicStereo's rule ``ref + stride·L < N``). DynamicStereo draws once at construction and
  *drops* a start whose stride does not fit; drawing among the fitting strides keeps the
  dataset length constant across epochs. Depth is required.
- evaluation (any other split): with ``windows="first"`` the first ``sample_len`` (or
  ``first_n_frames``) frames of each sequence, one clip per sequence (DynamicStereo's
  ``only_first_n_samples=1``; ``-1`` = all frames); a shorter sequence raises instead of
  vanishing. With ``windows="tiled"`` every non-overlapping window of ``sample_len`` frames,
  a trailing partial window dropped: how the PPMStereo release tiles the ``valid`` split it
  trains on. Depth is optional there: a sequence
  without depth files yields samples without ``disparity``/``valid``.
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ppmstereo.data import io
from ppmstereo.data.base import Augmentor, Clip, StereoVideoDataset, require_dir, require_file
from ppmstereo.data.errors import DatasetFormatError

LAYOUT = __doc__.split("::", 1)[1].split("Disparity (", 1)[0].rstrip()
CLIP_START_EVERY = 3
MAX_STRIDE = 5
# EVAL_WINDOWS: a non-train split: one clip per sequence | every window
from ppmstereo.choices import EVAL_WINDOWS  # noqa: E402,F401  (one table of every config choice)


class DynamicReplica(StereoVideoDataset):
    """Dynamic Replica stereo videos; see the module docstring for the tree and the clips.

    Args:
        root: dataset root (``data.roots.dynamic_replica``).
        split: ``train`` | ``valid`` | ``test`` | ``real/<name>``.
        sample_len: clip length ``T`` (eval: ``-1`` = whole sequence).
        first_n_frames: evaluation length if ``sample_len`` is ``-1``.
        sequences: restrict to these ``sequence_name`` s (empty: all).
        seed: seeds the per-epoch strides and the augmentation.
    """

    dataset_name = "dynamic_replica"

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        sample_len: int = 5,
        first_n_frames: int = -1,
        sequences: Sequence[str] = (),
        augmentor: Optional[Augmentor] = None,
        seed: int = 0,
        windows: str = "first",
    ) -> None:
        super().__init__(augmentor=augmentor, seed=seed)
        self.split, self.train = split, split == "train"
        if windows not in EVAL_WINDOWS:
            raise ValueError(f"Dynamic Replica windows must be one of {EVAL_WINDOWS}, got {windows!r}")
        if windows == "tiled" and (self.train or sample_len <= 0):
            raise ValueError("Dynamic Replica windows=tiled is for a non-train split with sample_len > 0")
        self.windows = windows
        if self.train and sample_len <= 0:
            raise ValueError("Dynamic Replica training needs sample_len > 0")
        index_split = "test" if split.startswith("real/") else split
        split_dir = Path(root) / split / index_split if split.startswith("real/") else Path(root) / split
        split_dir = require_dir(split_dir, LAYOUT)
        index = require_file(split_dir / f"frame_annotations_{index_split}.jgz", LAYOUT)
        self.split_dir = split_dir
        grouped: Dict[str, Dict[str, List[Dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
        for ann in io.load_dr_annotations(index):
            try:
                grouped[ann["sequence_name"]][ann["camera_name"]].append(ann)
            except (KeyError, TypeError):
                raise DatasetFormatError(f"annotation without sequence_name/camera_name in {index}") from None
        self.sequences: Dict[str, Dict[str, Any]] = {}
        for name in sorted(grouped):
            if sequences and name not in sequences:
                continue
            self.sequences[name] = self._read_sequence(name, grouped[name], index)
        if not self.sequences:
            raise FileNotFoundError(f"no Dynamic Replica sequences matched {list(sequences) or 'any'} in {index}")
        self.sample_len, self.first_n_frames = int(sample_len), int(first_n_frames)
        self._starts: List[tuple[str, int]] = []
        if self.train:
            for name, seq in self.sequences.items():
                n = len(seq["left"])
                starts = [r for r in range(0, n, CLIP_START_EVERY) if r + self.sample_len < n]
                if not starts:
                    raise DatasetFormatError(
                        f"Dynamic Replica sequence {name!r} has {n} frames, too short for sample_len={self.sample_len}"
                    )
                self._starts += [(name, r) for r in starts]
        self._build_clips()

    def _read_sequence(self, name: str, cams: Dict[str, List[Dict[str, Any]]], index: Path) -> Dict[str, Any]:
        if set(cams) != {"left", "right"}:
            raise DatasetFormatError(f"sequence {name!r} in {index} has cameras {sorted(cams)}, expected left and right")
        left = sorted(cams["left"], key=lambda a: a.get("frame_number", 0))
        right = sorted(cams["right"], key=lambda a: a.get("frame_number", 0))
        if [a.get("frame_number") for a in left] != [a.get("frame_number") for a in right]:
            raise DatasetFormatError(
                f"sequence {name!r} in {index}: {len(left)} left and {len(right)} right frames with different frame_numbers"
            )
        for ann in left[:1]:
            adj = (ann.get("depth") or {}).get("scale_adjustment", 1.0)
            if adj not in (None, 1.0):
                warnings.warn(f"sequence {name!r}: depth.scale_adjustment = {adj} is ignored (as in DynamicStereo)")
        paths: Dict[str, Any] = {"left": [], "right": [], "depth": []}
        for cam, anns in (("left", left), ("right", right)):
            for ann in anns:
                img = self.split_dir / ann["image"]["path"]
                if not img.is_file():
                    raise FileNotFoundError(f"Dynamic Replica image listed in {index} not found: {img}\nexpected layout:\n{LAYOUT}")
                paths[cam].append(img)
        for ann in left:
            rel = (ann.get("depth") or {}).get("path")
            path = None if rel is None else self.split_dir / rel
            if path is not None and not path.is_file():
                path = None
            if path is None and self.train:
                raise FileNotFoundError(f"Dynamic Replica depth for {name!r} frame {ann.get('frame_number')} missing "
                                        f"({rel}) under {self.split_dir}; training needs depth")
            paths["depth"].append(path)
        have = [p is not None for p in paths["depth"]]
        if any(have) and not all(have):
            raise DatasetFormatError(f"sequence {name!r}: depth files exist for only {sum(have)}/{len(have)} frames")
        return {"left_ann": left, "right_ann": right, "numbers": [a.get("frame_number") for a in left],
                "has_depth": all(have), **paths}

    def set_epoch(self, epoch: int) -> None:
        """Redraw the training strides (deterministic given ``seed`` and ``epoch``)."""
        super().set_epoch(epoch)
        self._build_clips()

    def _build_clips(self) -> None:
        self.clips = []
        if self.train:
            for i, (name, ref) in enumerate(self._starts):
                n = len(self.sequences[name]["left"])
                strides = [s for s in range(1, MAX_STRIDE + 1) if ref + s * self.sample_len < n]
                if self.sample_len == 1:
                    strides = [1]
                rng = np.random.default_rng([self.seed, self.epoch, i])
                stride = int(strides[rng.integers(len(strides))])
                self.clips.append(self._clip(name, list(range(ref, ref + stride * self.sample_len, stride))))
            return
        for name, seq in self.sequences.items():
            n = len(seq["left"])
            length = self.sample_len if self.sample_len > 0 else n
            if self.first_n_frames > 0:
                length = min(length, self.first_n_frames)
            if n < length:
                raise DatasetFormatError(f"Dynamic Replica sequence {name!r} has {n} frames, fewer than {length}")
            starts = range(0, n - length + 1, length) if self.windows == "tiled" else [0]
            self.clips += [self._clip(name, list(range(r, r + length))) for r in starts]

    def _clip(self, name: str, idx: List[int]) -> Clip:
        seq = self.sequences[name]
        scale = io.dr_disparity_scale(seq["left_ann"][idx[0]], seq["right_ann"][idx[0]])
        size = list(seq["left_ann"][idx[0]]["image"]["size"])
        return Clip(
            name, [seq["numbers"][i] for i in idx], [seq["left"][i] for i in idx], [seq["right"][i] for i in idx],
            [seq["depth"][i] for i in idx] if seq["has_depth"] else None,
            extra={"scale": scale, "size": size},
        )

    def load_arrays(self, index: int):
        arrays, meta = super().load_arrays(index)
        size = tuple(self.clips[index].extra["size"])
        if arrays["left"].shape[1:3] != size:
            raise DatasetFormatError(
                f"{self.clips[index].left[0]}: decoded size {arrays['left'].shape[1:3]} != image.size {size} in the index"
            )
        return arrays, meta

    def read_gt(self, clip: Clip, i: int) -> tuple[np.ndarray, np.ndarray]:
        return io.dr_depth_to_disparity(io.read_dr_depth(clip.disparity[i]), clip.extra["scale"])
