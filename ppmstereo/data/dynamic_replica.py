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
  without depth files yields samples without ``disparity``/``valid``, unless the dataset is in a
  config's ``data.train`` list, where ``build_dataset`` refuses it at once, naming the file.
"""

from __future__ import annotations

from collections import abc
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ppmstereo.data import io
from ppmstereo.data.base import Augmentor, Clip, StereoVideoDataset, require_dir, require_file
from ppmstereo.data.dr_index import read_index
from ppmstereo.data.errors import DatasetFormatError

LAYOUT = __doc__.split("::", 1)[1].split("Disparity (", 1)[0].rstrip()
CLIP_START_EVERY = 3
MAX_STRIDE = 5
# EVAL_WINDOWS: a non-train split: one clip per sequence | every window
from ppmstereo.spec.choices import EVAL_WINDOWS  # noqa: E402,F401  (one table of every config choice)


class DynamicReplica(StereoVideoDataset):
    """Dynamic Replica stereo videos; see the module docstring for the tree and the clips.

    The split is read through :mod:`ppmstereo.data.dr_index` (flat per-frame arrays, checked
    and cached once); ``clips`` is a :class:`ClipTable` that builds each :class:`Clip` when it is
    asked for, so the dataset holds a few arrays whatever the split's size.

    Args:
        root: dataset root (``data.roots.dynamic_replica``).
        split: ``train`` | ``valid`` | ``test`` | ``real/<name>``.
        sample_len: clip length ``T`` (eval: ``-1`` = whole sequence).
        first_n_frames: evaluation length if ``sample_len`` is ``-1``.
        sequences: restrict to these ``sequence_name`` s (empty: all).
        seed: seeds the per-epoch strides and the augmentation.
        index_cache: read and write the cached index (:mod:`ppmstereo.data.dr_index`).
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
        index_cache: bool = True,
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
        self.split_dir = require_dir(split_dir, LAYOUT)
        index = require_file(split_dir / f"frame_annotations_{index_split}.jgz", LAYOUT)
        self.index = read_index(index, self.split_dir, cache=index_cache)
        self.selected = self._select(sequences, index)
        self.sample_len, self.first_n_frames = int(sample_len), int(first_n_frames)
        self._starts = self._train_starts() if self.train else None
        self._build_clips()

    def _select(self, sequences: Sequence[str], index: Path) -> np.ndarray:
        """Positions (in the index) of the sequences read, raising for any that cannot be."""
        names = [n.decode() for n in self.index.names]
        chosen = [s for s, name in enumerate(names) if not sequences or name in sequences]
        if not chosen:
            raise FileNotFoundError(f"no Dynamic Replica sequences matched {list(sequences) or 'any'} in {index}")
        for s in chosen:
            problem = self.index.problem(s)
            if problem is not None:
                raise problem
            if self.train and self.index.no_depth[s]:
                raise FileNotFoundError(f"{self.index.no_depth[s].decode()}; training needs depth")
        return np.array(chosen, np.int64)

    def _length(self, s: int) -> int:
        return int(self.index.offsets[s + 1] - self.index.offsets[s])

    def _train_starts(self) -> np.ndarray:
        """(sequence, first frame) of every training clip: every 3rd frame that fits."""
        starts = []
        for s in self.selected:
            n = self._length(s)
            refs = [r for r in range(0, n, CLIP_START_EVERY) if r + self.sample_len < n]
            if not refs:
                raise DatasetFormatError(f"Dynamic Replica sequence {self.index.names[s].decode()!r} has {n} frames, "
                                         f"too short for sample_len={self.sample_len}")
            starts += [(s, r) for r in refs]
        return np.array(starts, np.int64).reshape(-1, 2)

    def missing_ground_truth(self) -> Optional[str]:
        """Why a clip of this dataset has no ground truth (the first such file), or None."""
        for s in self.selected:
            if self.index.no_depth[s]:
                return self.index.no_depth[s].decode()
        return None

    def set_epoch(self, epoch: int) -> None:
        """Redraw the training strides (deterministic given ``seed`` and ``epoch``)."""
        super().set_epoch(epoch)
        self._build_clips()

    def _build_clips(self) -> None:
        if self.train:
            strides = np.empty(len(self._starts), np.int64)
            for i, (s, ref) in enumerate(self._starts):
                n = self._length(s)
                fits = [k for k in range(1, MAX_STRIDE + 1) if ref + k * self.sample_len < n]
                if self.sample_len == 1:
                    fits = [1]
                rng = np.random.default_rng([self.seed, self.epoch, i])
                strides[i] = fits[rng.integers(len(fits))]
            lengths = np.full(len(self._starts), self.sample_len, np.int64)
            self.clips = ClipTable(self, self._starts[:, 0], self._starts[:, 1], strides, lengths)
            return
        rows = []
        for s in self.selected:
            n = self._length(s)
            length = self.sample_len if self.sample_len > 0 else n
            if self.first_n_frames > 0:
                length = min(length, self.first_n_frames)
            if n < length:
                raise DatasetFormatError(
                    f"Dynamic Replica sequence {self.index.names[s].decode()!r} has {n} frames, fewer than {length}")
            starts = range(0, n - length + 1, length) if self.windows == "tiled" else [0]
            rows += [(s, r, 1, length) for r in starts]
        table = np.array(rows, np.int64).reshape(-1, 4)
        self.clips = ClipTable(self, table[:, 0], table[:, 1], table[:, 2], table[:, 3])

    def clip(self, s: int, ref: int, stride: int, length: int) -> Clip:
        """The clip of sequence ``s`` (index position) from frame ``ref``, every ``stride`` frames."""
        first = int(self.index.offsets[s]) + ref
        rows = range(first, first + stride * length, stride)
        depth = [self.index.depth[r] for r in rows]
        root = self.split_dir
        return Clip(
            self.index.names[s].decode(), [int(self.index.numbers[r]) for r in rows],
            [root / self.index.left[r].decode() for r in rows], [root / self.index.right[r].decode() for r in rows],
            None if self.index.no_depth[s] else [root / d.decode() for d in depth],
            extra={"scale": float(self.index.scales[first]), "size": [int(v) for v in self.index.sizes[first]]},
        )

    def load_arrays(self, index: int):
        arrays, meta = super().load_arrays(index)
        first = self.clips.first_row(index)  # the index's row of the clip's first frame (no second Clip)
        size = tuple(int(v) for v in self.index.sizes[first])
        if arrays["left"].shape[1:3] != size:
            raise DatasetFormatError(
                f"{self.split_dir / self.index.left[first].decode()}: decoded size {arrays['left'].shape[1:3]} "
                f"!= image.size {size} in the index"
            )
        return arrays, meta

    def read_gt(self, clip: Clip, i: int) -> tuple[np.ndarray, np.ndarray]:
        return io.dr_depth_to_disparity(io.read_dr_depth(clip.disparity[i]), clip.extra["scale"])


class ClipTable(abc.Sequence):
    """The clips of a :class:`DynamicReplica` as four integer columns (sequence, first frame,
    stride, length); item ``i`` is built as a :class:`Clip` when it is read."""

    def __init__(self, dataset: DynamicReplica, seq: np.ndarray, ref: np.ndarray, stride: np.ndarray,
                 length: np.ndarray) -> None:
        self.dataset, self.columns = dataset, np.stack([seq, ref, stride, length], axis=1).astype(np.int64)

    def __len__(self) -> int:
        return len(self.columns)

    def __getitem__(self, i: int) -> Clip:  # type: ignore[override]
        s, ref, stride, length = self._row(i)
        return self.dataset.clip(s, ref, stride, length)

    def first_row(self, i: int) -> int:
        """The index row (:class:`~ppmstereo.data.dr_index.DRIndex`) of clip ``i``'s first frame."""
        s, ref, _, _ = self._row(i)
        return int(self.dataset.index.offsets[s]) + ref

    def _row(self, i: int) -> tuple[int, int, int, int]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"clip {i} out of range [0, {len(self)})")
        s, ref, stride, length = (int(v) for v in self.columns[i])
        return s, ref, stride, length
