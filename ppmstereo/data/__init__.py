"""Data: one sample contract, file formats, datasets, augmentation (docs/data.md).

``build_dataset(cfg.data, split)`` builds a configured mixture; ``collate_stereo`` stacks
samples into a :class:`StereoVideoBatch`.
"""

from ppmstereo.data.base import (
    Clip,
    ConcatStereo,
    RepeatStereo,
    StereoVideoBatch,
    StereoVideoDataset,
    collate_stereo,
)
from ppmstereo.data.errors import CorruptFileError, DatasetFormatError
from ppmstereo.data.registry import (
    build_augmentor, build_dataset, build_spec_dataset, dataset_root, register_dataset,
)
from ppmstereo.data.synthetic import SyntheticStereoVideo

__all__ = [
    "Clip",
    "ConcatStereo",
    "CorruptFileError",
    "DatasetFormatError",
    "RepeatStereo",
    "StereoVideoBatch",
    "StereoVideoDataset",
    "SyntheticStereoVideo",
    "build_augmentor",
    "build_dataset",
    "build_spec_dataset",
    "collate_stereo",
    "dataset_root",
    "register_dataset",
]
