"""The one dataset contract (docs/data.md), the typed batch and its collate function.

Every dataset yields a *sample*: a dict of torch tensors

- ``left``, ``right``: ``(T, 3, H, W)`` float32 in [0, 255];
- ``disparity``: ``(T, 1, H, W)`` float32, positive pixels of the left view, NaN-free, 0 where invalid;
- ``valid``: ``(T, 1, H, W)`` bool;
- ``occlusion`` (synthetic only): ``(T, 1, H, W)`` bool, left pixels not visible in the right view;
- ``degraded``, ``dropout`` (synthetic only, :data:`FRAME_FLAGS`): ``(T,)`` bool per-frame flags:
  frames degraded on purpose (defocus + strong noise) and frames whose right view carries no
  stereo signal (the dropout probe), so that metrics can be reported on them alone;
- ``meta``: ``{"dataset": str, "sequence": str, "frames": list[int]}`` (source frame indices).

Datasets without ground truth (South Kensington) omit ``disparity`` and ``valid``.

File-backed datasets subclass :class:`StereoVideoDataset` and only *list* their clips
(:class:`Clip`: file paths per frame); the base class reads, validates, augments and converts.
``ds_a + ds_b`` concatenates, ``k * ds`` oversamples (each repeat draws its own augmentation).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ppmstereo.data import io
from ppmstereo.data.errors import DatasetFormatError

#: Ground truth at or above this disparity is invalid (DynamicStereo's dense-GT rule).
MAX_DISPARITY = 512.0

#: Optional per-frame ``(T,)`` bool flags a sample may carry (metrics are reported on each subset).
FRAME_FLAGS = ("degraded", "dropout")

#: An augmentation: ``(arrays, rng) -> arrays`` on the numpy clip dict (see ``ClipArrays``).
Augmentor = Callable[[Dict[str, np.ndarray], np.random.Generator], Dict[str, np.ndarray]]


@dataclass
class Clip:
    """One sample of a file-backed dataset: per-frame paths, in temporal order.

    ``left``, ``right`` are image paths; ``disparity`` holds one GT path per frame (or ``None`` when
    the dataset has no GT); ``extra`` carries loader-specific per-clip data (occlusion paths,
    the Dynamic Replica disparity scale, ...). ``frames`` are the source frame indices.
    """

    sequence: str
    frames: List[int]
    left: List[Path]
    right: List[Path]
    disparity: Optional[List[Path]] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.frames)
        if len(self.left) != n or len(self.right) != n:
            raise DatasetFormatError(
                f"sequence {self.sequence!r}: {len(self.left)} left / {len(self.right)} right "
                f"paths for {n} frames"
            )
        if self.disparity is not None and len(self.disparity) != n:
            raise DatasetFormatError(
                f"sequence {self.sequence!r}: {len(self.disparity)} disparity paths for {n} frames"
            )

    def reversed(self) -> "Clip":
        """The same clip played backwards (SceneFlow's time-reversal augmentation)."""
        rev = {k: (v[::-1] if isinstance(v, list) else v) for k, v in self.extra.items()}
        return replace(
            self,
            frames=self.frames[::-1],
            left=self.left[::-1],
            right=self.right[::-1],
            disparity=None if self.disparity is None else self.disparity[::-1],
            extra=rev,
        )


# ---------------------------------------------------------------------------------------------
# Samples and batches
# ---------------------------------------------------------------------------------------------


def arrays_to_sample(arrays: Dict[str, np.ndarray], meta: Dict[str, Any]) -> Dict[str, Any]:
    """Numpy clip dict -> contract sample of torch tensors.

    Args:
        arrays: ``left``/``right`` ``(T, H, W, 3)``; optional ``disparity`` ``(T, H, W)`` float,
            ``valid`` ``(T, H, W)`` bool, ``occlusion`` ``(T, H, W)`` bool, :data:`FRAME_FLAGS` ``(T,)`` bool.
        meta: goes to ``sample["meta"]`` unchanged.

    Valid is tightened to finite, ``0 < d < 512`` and disparity is zeroed wherever it is invalid,
    so every dataset honours the contract whatever its file format allows.
    """
    out: Dict[str, Any] = {}
    for key in ("left", "right"):
        img = np.asarray(arrays[key], dtype=np.float32)
        if img.ndim != 4 or img.shape[-1] != 3:
            raise ValueError(f"{key} must be (T, H, W, 3), got {img.shape}")
        out[key] = torch.from_numpy(np.ascontiguousarray(img.transpose(0, 3, 1, 2)))
    if out["left"].shape != out["right"].shape:
        raise ValueError(f"left {tuple(out['left'].shape)} and right {tuple(out['right'].shape)} differ")
    if "disparity" in arrays:
        disp = np.asarray(arrays["disparity"], dtype=np.float32)
        valid = np.asarray(arrays.get("valid", np.ones(disp.shape, bool)), dtype=bool)
        if disp.shape != out["left"].shape[:1] + out["left"].shape[2:] or valid.shape != disp.shape:
            raise ValueError(
                f"disparity {disp.shape} / valid {valid.shape} do not match images "
                f"{tuple(out['left'].shape)}"
            )
        with np.errstate(invalid="ignore"):
            valid = valid & np.isfinite(disp) & (disp > 0) & (disp < MAX_DISPARITY)
        disp = np.where(valid, disp, np.float32(0)).astype(np.float32)
        out["disparity"] = torch.from_numpy(disp[:, None])
        out["valid"] = torch.from_numpy(valid[:, None])
    if "occlusion" in arrays:
        out["occlusion"] = torch.from_numpy(np.asarray(arrays["occlusion"], dtype=bool)[:, None].copy())
    for key in FRAME_FLAGS:
        if key not in arrays:
            continue
        flags = np.asarray(arrays[key], dtype=bool)
        if flags.shape != out["left"].shape[:1]:
            raise ValueError(f"{key} must be ({out['left'].shape[0]},) per-frame flags, got {flags.shape}")
        out[key] = torch.from_numpy(flags.copy())
    out["meta"] = meta
    return out


@dataclass
class StereoVideoBatch:
    """A collated batch of stereo clips.

    Attributes:
        left, right: ``(B, T, 3, H, W)`` float32 in [0, 255].
        disparity: ``(B, T, 1, H, W)`` float32, positive pixels, 0 where invalid; ``None`` without GT.
        valid: ``(B, T, 1, H, W)`` bool; ``None`` without GT.
        occlusion: ``(B, T, 1, H, W)`` bool, or ``None`` unless every sample carries one.
        degraded, dropout: ``(B, T)`` bool per-frame flags (:data:`FRAME_FLAGS`), each ``None``
            unless every sample carries it.
        meta: one ``meta`` dict per clip.
    """

    left: torch.Tensor
    right: torch.Tensor
    disparity: Optional[torch.Tensor] = None
    valid: Optional[torch.Tensor] = None
    occlusion: Optional[torch.Tensor] = None
    degraded: Optional[torch.Tensor] = None
    dropout: Optional[torch.Tensor] = None
    meta: List[Dict[str, Any]] = field(default_factory=list)

    _TENSORS = ("left", "right", "disparity", "valid", "occlusion") + FRAME_FLAGS

    def _map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "StereoVideoBatch":
        kw = {k: (None if getattr(self, k) is None else fn(getattr(self, k))) for k in self._TENSORS}
        return StereoVideoBatch(meta=self.meta, **kw)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "StereoVideoBatch":
        """A copy with every tensor on ``device`` (meta is shared)."""
        return self._map(lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> "StereoVideoBatch":
        """Used by ``DataLoader(pin_memory=True)``."""
        return self._map(lambda t: t.pin_memory())

    @property
    def batch_size(self) -> int:
        return self.left.shape[0]

    @property
    def num_frames(self) -> int:
        return self.left.shape[1]

    @property
    def has_gt(self) -> bool:
        return self.disparity is not None


def collate_stereo(samples: Sequence[Dict[str, Any]]) -> StereoVideoBatch:
    """Stack contract samples to ``(B, T, ...)``; a ``DataLoader`` ``collate_fn`` (picklable).

    Raises:
        ValueError: on an empty list, differing shapes (e.g. clips of different T or size), or a
            mixture where some samples have ground truth and others do not.
    """
    if len(samples) == 0:
        raise ValueError("collate_stereo got no samples")
    shapes = {tuple(s["left"].shape) for s in samples}
    if len(shapes) != 1:
        raise ValueError(f"cannot collate clips of different shapes (T, 3, H, W): {sorted(shapes)}")
    has_gt = ["disparity" in s for s in samples]
    if any(has_gt) and not all(has_gt):
        raise ValueError("cannot collate samples with and without ground-truth disparity")
    kw: Dict[str, Any] = {
        "left": torch.stack([s["left"] for s in samples]),
        "right": torch.stack([s["right"] for s in samples]),
    }
    if all(has_gt):
        kw["disparity"] = torch.stack([s["disparity"] for s in samples])
        kw["valid"] = torch.stack([s["valid"] for s in samples])
    # occlusion is an optional extra (synthetic): kept only when every sample has it.
    if all("occlusion" in s for s in samples):
        kw["occlusion"] = torch.stack([s["occlusion"] for s in samples])
    for key in FRAME_FLAGS:  # per-frame flags (synthetic), likewise optional
        if all(key in s for s in samples):
            kw[key] = torch.stack([s[key] for s in samples])
    return StereoVideoBatch(meta=[s.get("meta", {}) for s in samples], **kw)


# ---------------------------------------------------------------------------------------------
# Datasets
# ---------------------------------------------------------------------------------------------


class StereoVideoDataset(Dataset):
    """Base of every dataset: a list of clips, read and converted to the contract sample.

    Subclasses fill ``self.clips`` with :class:`Clip` s in ``__init__`` (raising on empty or
    inconsistent trees) and may override :meth:`read_gt` (per-frame ``(disparity, valid)``) or
    :meth:`load_arrays` (the whole numpy clip; the synthetic generator does this).

    Args:
        augmentor: applied to the numpy clip with a per-sample ``np.random.Generator`` seeded from
            ``(seed, epoch, index, draw)``, so DataLoader workers are deterministic.
        seed: seed of the augmentation (and of any per-epoch resampling a subclass does).
    """

    dataset_name = "base"
    has_gt = True

    def __init__(self, augmentor: Optional[Augmentor] = None, seed: int = 0) -> None:
        self.clips: List[Clip] = []
        self.augmentor = augmentor
        self.seed = int(seed)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.clips)

    def set_epoch(self, epoch: int) -> None:
        """Reseed per-epoch randomness (augmentation draws; DR temporal strides)."""
        self.epoch = int(epoch)

    def missing_ground_truth(self) -> Optional[str]:
        """Why some clip has no ground truth (naming the file where one is known), or None.
        :func:`~ppmstereo.data.registry.build_dataset` refuses such a dataset for training."""
        return None if self.has_gt else f"{self.dataset_name} has no ground truth"

    # -- reading ------------------------------------------------------------------------------
    def read_gt(self, clip: Clip, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Disparity ``(H, W)`` float32 and valid ``(H, W)`` bool of frame ``i`` of ``clip``."""
        raise NotImplementedError(f"{type(self).__name__} must implement read_gt")

    def load_arrays(self, index: int) -> tuple[Dict[str, np.ndarray], Dict[str, Any]]:
        """The numpy clip dict and meta of clip ``index`` (before augmentation)."""
        clip = self.clips[index]
        left = np.stack([io.read_image(p) for p in clip.left])
        right = np.stack([io.read_image(p) for p in clip.right])
        if left.shape != right.shape:
            raise DatasetFormatError(
                f"sequence {clip.sequence!r}: left frames {left.shape} and right frames "
                f"{right.shape} differ in size (first left file {clip.left[0]})"
            )
        arrays: Dict[str, np.ndarray] = {"left": left, "right": right}
        if self.has_gt and clip.disparity is not None:
            gts = [self.read_gt(clip, i) for i in range(len(clip.frames))]
            disp = np.stack([g[0] for g in gts])
            if disp.shape != left.shape[:3]:
                raise DatasetFormatError(
                    f"sequence {clip.sequence!r}: disparity {disp.shape} does not match images "
                    f"{left.shape[:3]} (e.g. {clip.left[0]})"
                )
            arrays["disparity"] = disp
            arrays["valid"] = np.stack([g[1] for g in gts])
        meta = {"dataset": self.dataset_name, "sequence": clip.sequence, "frames": list(clip.frames)}
        return arrays, meta

    # -- sampling -----------------------------------------------------------------------------
    def sample_rng(self, index: int, draw: int = 0) -> np.random.Generator:
        """The generator of one sample draw: a pure function of (seed, epoch, index, draw)."""
        return np.random.default_rng([self.seed, self.epoch, int(index), int(draw)])

    def get_sample(self, index: int, draw: int = 0) -> Dict[str, Any]:
        """Sample ``index``; ``draw`` distinguishes repeats of an oversampled dataset."""
        if not 0 <= index < len(self):
            raise IndexError(f"{type(self).__name__} index {index} out of range [0, {len(self)})")
        arrays, meta = self.load_arrays(index)
        if self.augmentor is not None:
            arrays = self.augmentor(arrays, self.sample_rng(index, draw))
        return arrays_to_sample(arrays, meta)

    def __getitem__(self, index: int) -> Dict[str, Any]:
        return self.get_sample(index)

    def __add__(self, other: Dataset) -> "ConcatStereo":
        return ConcatStereo([self, other])

    def __mul__(self, k: int) -> "RepeatStereo":
        return RepeatStereo(self, k)

    __rmul__ = __mul__


class RepeatStereo(Dataset):
    """``k`` repeats of a dataset; repeat ``r`` of index ``i`` uses augmentation draw ``r``."""

    def __init__(self, dataset: StereoVideoDataset, k: int) -> None:
        if int(k) < 1:
            raise ValueError(f"repeat must be >= 1, got {k}")
        self.dataset, self.k = dataset, int(k)

    def __len__(self) -> int:
        return self.k * len(self.dataset)

    def __getitem__(self, index: int) -> Dict[str, Any]:
        n = len(self.dataset)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range [0, {len(self)})")
        return self.dataset.get_sample(index % n, draw=index // n)

    def set_epoch(self, epoch: int) -> None:
        self.dataset.set_epoch(epoch)

    def missing_ground_truth(self) -> Optional[str]:
        return ground_truth_gap(self.dataset)

    def __add__(self, other: Dataset) -> "ConcatStereo":
        return ConcatStereo([self, other])


class ConcatStereo(Dataset):
    """Concatenation of datasets that forwards :meth:`set_epoch` and recomputes offsets."""

    def __init__(self, datasets: Sequence[Dataset]) -> None:
        flat: List[Dataset] = []
        for ds in datasets:
            flat.extend(ds.datasets if isinstance(ds, ConcatStereo) else [ds])
        if not flat:
            raise ValueError("ConcatStereo needs at least one dataset")
        self.datasets = flat
        self._offsets = np.cumsum([len(d) for d in flat]).tolist()

    def __len__(self) -> int:
        return self._offsets[-1]

    def __getitem__(self, index: int) -> Dict[str, Any]:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range [0, {len(self)})")
        part = int(np.searchsorted(self._offsets, index, side="right"))
        start = 0 if part == 0 else self._offsets[part - 1]
        return self.datasets[part][index - start]

    def missing_ground_truth(self) -> Optional[str]:
        return next((why for why in (ground_truth_gap(d) for d in self.datasets) if why), None)

    def set_epoch(self, epoch: int) -> None:
        for ds in self.datasets:
            if hasattr(ds, "set_epoch"):
                ds.set_epoch(epoch)
        self._offsets = np.cumsum([len(d) for d in self.datasets]).tolist()

    def __add__(self, other: Dataset) -> "ConcatStereo":
        return ConcatStereo([self, other])


def ground_truth_gap(dataset: Dataset) -> Optional[str]:
    """``dataset.missing_ground_truth()`` for any dataset (None for one without the method)."""
    check = getattr(dataset, "missing_ground_truth", None)
    return check() if callable(check) else None


def require_dir(path: Path, layout: str) -> Path:
    """Return ``path`` if it is a directory, else raise ``FileNotFoundError`` naming the layout."""
    if not Path(path).is_dir():
        raise FileNotFoundError(f"dataset directory not found: {path}\nexpected layout:\n{layout}")
    return Path(path)


def require_file(path: Path, layout: str) -> Path:
    """Return ``path`` if it is a file, else raise ``FileNotFoundError`` naming the layout."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"dataset file not found: {path}\nexpected layout:\n{layout}")
    return Path(path)
