"""The lean, checked index of one Dynamic Replica split, and its cache.

The split's ``frame_annotations_<split>.jgz`` holds one dict per (sequence, camera, frame) with
every field of the release's schema (flows, masks, trajectories, meta): about 5.7 KB of Python
objects an annotation, 1.6 GB for the train split (docs/benchmarks.md). A clip needs four things per frame: the left and right image
paths, the depth path and the disparity scale ``S = fx · B`` of the frame's left/right viewpoints
(``io.dr_disparity_scale``), plus the image size. :func:`read_index` keeps only those, in flat
numpy arrays (a few objects whatever the split's size, so forked loader workers do not copy them
page by page as reference counts change), and checks the files once:

- existence is read from one directory listing per image/depth folder, not one ``stat`` a file
  (DR train: 1 452 listings instead of 435 600 calls);
- the result is cached next to the annotation file (``.ppmstereo_index_<split>.npz``, or under
  ``$XDG_CACHE_HOME/ppmstereo`` where the dataset is read-only), keyed by the annotation file's
  path, size and modification time and the split folder's entries, so a requeued
  run, and every rank after the first, reads a few arrays instead of the JSON and the tree.
  A split with a problem (a missing image, partial depth) is never cached: it is checked again.

Delete the cache file to force a re-check after editing files inside a sequence folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from ppmstereo.data import io
from ppmstereo.data.errors import DatasetFormatError

INDEX_VERSION = 1
#: How a sequence's problem is raised: a listed file that is not there, or files that disagree.
PROBLEM_KINDS = {"missing": FileNotFoundError, "format": DatasetFormatError}
_ARRAYS = ("names", "offsets", "numbers", "left", "right", "depth", "scales", "sizes", "problems", "no_depth")


@dataclass
class DRIndex:
    """Per-frame arrays of a split, sequences in sorted order (sequence ``s`` owns frames
    ``offsets[s]:offsets[s+1]``, sorted by ``frame_number``). Paths are bytes relative to the
    split folder; ``depth`` is ``b""`` for a frame whose depth is not listed or not on disk.

    ``problems[s]``: why sequence ``s`` cannot be read (``b""`` if it can), as ``kind<TAB>message``
    with a kind of :data:`PROBLEM_KINDS`; ``no_depth[s]``: why it has no ground truth (``b""`` if
    every frame has its depth file), naming the file.
    """

    names: np.ndarray  # (S,) bytes
    offsets: np.ndarray  # (S+1,) int64
    numbers: np.ndarray  # (N,) int64 frame_number
    left: np.ndarray  # (N,) bytes
    right: np.ndarray  # (N,) bytes
    depth: np.ndarray  # (N,) bytes
    scales: np.ndarray  # (N,) float64 disparity scale of each frame's viewpoints
    sizes: np.ndarray  # (N, 2) int32 image.size [H, W] of the left view
    problems: np.ndarray  # (S,) bytes
    no_depth: np.ndarray  # (S,) bytes

    def problem(self, s: int) -> Optional[Exception]:
        """The error that reading sequence ``s`` raises (None: it can be read)."""
        if not self.problems[s]:
            return None
        kind, _, message = self.problems[s].decode().partition("\t")
        return PROBLEM_KINDS[kind](message)


def read_index(index: Path, split_dir: Path, cache: bool = True) -> DRIndex:
    """The checked index of ``split_dir`` from ``index``, from the cache when it is current."""
    if not cache:
        return _build(index, split_dir)
    key = _cache_key(index, split_dir)
    for path in _cache_paths(index):
        found = _load_cached(path, key)
        if found is not None:
            return found
    built = _build(index, split_dir)
    if not built.problems.any():
        _save_cached(index, key, built)
    return built


# -- building ------------------------------------------------------------------------------------


def _build(index: Path, split_dir: Path) -> DRIndex:
    grouped: Dict[str, Dict[str, List[tuple]]] = defaultdict(lambda: defaultdict(list))
    for ann in io.iter_dr_annotations(index):
        try:
            grouped[ann["sequence_name"]][ann["camera_name"]].append(_lean(ann))
        except (KeyError, TypeError):
            raise DatasetFormatError(f"annotation without sequence_name/camera_name/image.path in {index}") from None
    listing = _Listing(split_dir)
    columns: Dict[str, list] = {k: [] for k in ("numbers", "left", "right", "depth", "scales", "sizes")}
    names, offsets, problems, no_depth = [], [0], [], []
    for name in sorted(grouped):
        problem, missing = _add_sequence(name, grouped.pop(name), index, listing, columns)
        names.append(name)
        problems.append(problem)
        no_depth.append(missing)
        offsets.append(len(columns["numbers"]))
    return DRIndex(
        names=np.array([n.encode() for n in names], dtype=bytes), offsets=np.array(offsets, np.int64),
        numbers=np.array(columns["numbers"], np.int64), left=np.array(columns["left"], dtype=bytes),
        right=np.array(columns["right"], dtype=bytes), depth=np.array(columns["depth"], dtype=bytes),
        scales=np.array(columns["scales"], np.float64), sizes=np.array(columns["sizes"], np.int32).reshape(-1, 2),
        problems=np.array([p.encode() for p in problems], dtype=bytes),
        no_depth=np.array([m.encode() for m in no_depth], dtype=bytes),
    )


def _lean(ann: Dict[str, Any]) -> tuple:
    """(frame_number, image path, size, depth path or None, viewpoint, scale_adjustment)."""
    depth = ann.get("depth") or {}
    return (ann.get("frame_number", 0), ann["image"]["path"], tuple(ann["image"]["size"]), depth.get("path"),
            ann["viewpoint"], depth.get("scale_adjustment", 1.0))


def _add_sequence(name: str, cams: Dict[str, List[tuple]], index: Path, listing: "_Listing",
                  columns: Dict[str, list]) -> tuple[str, str]:
    """Append one sequence's frames to ``columns``; returns (problem, missing-depth reason)."""
    if set(cams) != {"left", "right"}:
        raise DatasetFormatError(f"sequence {name!r} in {index} has cameras {sorted(cams)}, expected left and right")
    left = sorted(cams["left"], key=lambda a: a[0])
    right = sorted(cams["right"], key=lambda a: a[0])
    if [a[0] for a in left] != [a[0] for a in right]:
        raise DatasetFormatError(
            f"sequence {name!r} in {index}: {len(left)} left and {len(right)} right frames with different frame_numbers"
        )
    if left and left[0][5] not in (None, 1.0):
        warnings.warn(f"sequence {name!r}: depth.scale_adjustment = {left[0][5]} is ignored (as in DynamicStereo)")
    for ann in (*left, *right):
        if not listing.has(ann[1]):
            return f"missing\tDynamic Replica image listed in {index} not found: {listing.root / ann[1]}", ""
    depths = [a[3] if a[3] is not None and listing.has(a[3]) else None for a in left]
    gaps = [(a[0], a[3]) for a, d in zip(left, depths) if d is None]
    missing = ""
    if gaps:
        number, rel = gaps[0]
        where = f"{listing.root / rel} not found" if rel is not None else "no depth.path in the index"
        if len(gaps) < len(left):
            return (f"format\tsequence {name!r}: depth files exist for only {len(left) - len(gaps)}/{len(left)} frames "
                    f"(frame {number}: {where})"), ""
        missing = f"Dynamic Replica depth for {name!r} frame {number} missing: {where}"
        depths = [None] * len(left)
    for a, b, d in zip(left, right, depths):
        columns["numbers"].append(a[0])
        columns["left"].append(a[1].encode())
        columns["right"].append(b[1].encode())
        columns["depth"].append(b"" if d is None else d.encode())
        columns["sizes"].append(a[2])
        columns["scales"].append(io.dr_disparity_scale(
            {"viewpoint": a[4], "image": {"size": a[2]}, "sequence_name": name},
            {"viewpoint": b[4], "image": {"size": b[2]}, "sequence_name": name}))
    return "", missing


class _Listing:
    """Which files exist, from one ``scandir`` per folder (relative paths under ``root``)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._dirs: Dict[str, frozenset] = {}

    def has(self, rel: str) -> bool:
        folder, _, base = rel.rpartition("/")
        if folder not in self._dirs:
            try:
                with os.scandir(self.root / folder) as entries:
                    self._dirs[folder] = frozenset(e.name for e in entries if e.is_file())
            except (FileNotFoundError, NotADirectoryError):
                self._dirs[folder] = frozenset()
        return base in self._dirs[folder]


# -- the cache -----------------------------------------------------------------------------------


def _cache_key(index: Path, split_dir: Path) -> str:
    """The annotation file's path, size and mtime and the split folder's entries (one listing;
    not its mtime, which writing the cache there changes)."""
    st = index.stat()
    entries = sorted(name for name in os.listdir(split_dir) if not name.startswith(".ppmstereo_index_"))
    digest = hashlib.sha1("\n".join(entries).encode()).hexdigest()
    return json.dumps({"version": INDEX_VERSION, "index": str(index.resolve()), "size": st.st_size,
                       "mtime_ns": st.st_mtime_ns, "split_entries": digest}, sort_keys=True)


def _cache_paths(index: Path) -> List[Path]:
    """Next to the annotation file, then the user's cache (for a read-only dataset)."""
    split = index.name[len("frame_annotations_"):].split(".")[0]
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ppmstereo"
    digest = hashlib.sha1(str(index.resolve()).encode()).hexdigest()[:16]
    return [index.parent / f".ppmstereo_index_{split}.npz", user / f"dynamic_replica_{digest}.npz"]


def _load_cached(path: Path, key: str) -> Optional[DRIndex]:
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            return DRIndex(**{k: data[k] for k in _ARRAYS})
    except (OSError, KeyError, ValueError, EOFError):  # absent, stale format or torn: rebuild
        return None


def _save_cached(index: Path, key: str, built: DRIndex) -> Optional[Path]:
    """Write the cache atomically at the first writable place; None (and a warning) if none is."""
    errors = []
    for path in _cache_paths(index):
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                np.savez(f, key=np.array(key), **{k: getattr(built, k) for k in _ARRAYS})
            os.replace(tmp, path)
            return path
        except OSError as exc:
            errors.append(f"{path}: {exc}")
            tmp.unlink(missing_ok=True)
    warnings.warn(f"Dynamic Replica index not cached ({'; '.join(errors)}): every start re-reads {index}")
    return None
