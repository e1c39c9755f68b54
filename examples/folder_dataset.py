"""A dataset of your own in one file: stereo videos as folders of PNG frames with PFM disparity.

Directory tree (``root`` = ``data.roots.stereo_folders``)::

    <root>/<sequence>/left/<frame>.png
    <root>/<sequence>/right/<frame>.png
    <root>/<sequence>/disparity/<frame>.pfm     (left-view disparity, px; non-finite = invalid)

    python train.py imports=[examples/folder_dataset.py] data.roots.stereo_folders=/data/mine
        "data.train=[{name: stereo_folders, split: train, sample_len: 5}]"      (one command; docs/architecture.md)

``data.roots`` is an open mapping, so the root needs no schema edit; the spec's common fields
(``split``, ``sample_len``, ``first_n_frames``, ``sequences``, ``repeat``) apply as for every dataset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ppmstereo.data import Clip, DatasetFormatError, StereoVideoDataset, dataset_root, io, register_dataset
from ppmstereo.data.base import Augmentor, require_dir
from ppmstereo.data.sceneflow import frame_windows

LAYOUT = __doc__.split("::", 1)[1].split("    python", 1)[0].rstrip()


class StereoFolders(StereoVideoDataset):
    """Every ``<sequence>/left`` folder under ``root``; clips of ``sample_len`` frames (training:
    every start frame; otherwise non-overlapping, ``-1`` = the whole sequence)."""

    dataset_name = "stereo_folders"

    def __init__(self, root: str | Path, split: str = "train", sample_len: int = 5, first_n_frames: int = -1,
                 sequences: Sequence[str] = (), augmentor: Optional[Augmentor] = None, seed: int = 0) -> None:
        super().__init__(augmentor=augmentor, seed=seed)
        root = require_dir(Path(root), LAYOUT)
        for seq_dir in sorted(p.parent for p in root.glob("*/left")):
            if sequences and seq_dir.name not in sequences:
                continue
            names = [p.stem for p in sorted((seq_dir / "left").glob("*.png"))]
            paths = {view: [seq_dir / view / f"{n}{ext}" for n in names]
                     for view, ext in (("left", ".png"), ("right", ".png"), ("disparity", ".pfm"))}
            missing = [p for view in ("right", "disparity") for p in paths[view] if not p.is_file()]
            if missing:
                raise DatasetFormatError(f"{seq_dir}: {len(missing)} files missing, e.g. {missing[0]}")
            for w in frame_windows(len(names), sample_len, split == "train", first_n_frames):
                self.clips.append(Clip(seq_dir.name, w, *([paths[v][i] for i in w] for v in ("left", "right", "disparity"))))
        if not self.clips:
            raise FileNotFoundError(f"no sequences (*/left/*.png) under {root}\nexpected layout:\n{LAYOUT}")

    def read_gt(self, clip: Clip, i: int) -> tuple[np.ndarray, np.ndarray]:
        disparity = io.read_pfm(clip.disparity[i]).astype(np.float32)
        valid = np.isfinite(disparity)
        return np.where(valid, disparity, 0.0).astype(np.float32), valid


@register_dataset("stereo_folders", summary="stereo videos as folders of PNG frames with PFM disparity")
def stereo_folders(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> StereoFolders:
    return StereoFolders(dataset_root(data_cfg, "stereo_folders"), split=spec.split, sample_len=spec.sample_len,
                         first_n_frames=spec.first_n_frames, sequences=list(spec.sequences), augmentor=augmentor,
                         seed=data_cfg.augment.seed)
