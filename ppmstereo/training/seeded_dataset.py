"""The training dataset's wrapper that seeds every sample from ``(seed, epoch, index)``."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from ppmstereo.data.faults import ON_ERROR, load_or_replace
from ppmstereo.errors import UserError


class SeededDataset(Dataset):
    """Seed the RNGs from ``(seed, epoch, index)`` around every ``__getitem__`` of ``inner``.

    Random augmentation then depends on the sample alone, not on which worker loads it or on
    whether the run was resumed; the caller's RNG states are restored afterwards.
    """

    def __init__(self, inner: Dataset, seed: int, on_error: str = "raise") -> None:
        if on_error not in ON_ERROR:
            raise UserError(f"data.on_error must be one of {ON_ERROR}, got {on_error!r}")
        self.inner, self.seed, self.epoch, self.on_error = inner, seed, 0, on_error

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        if hasattr(self.inner, "set_epoch"):
            self.inner.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int) -> Any:
        saved = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        sample_seed = int(np.random.SeedSequence([self.seed, self.epoch, index]).generate_state(1)[0])
        random.seed(sample_seed)
        np.random.seed(sample_seed)
        torch.random.default_generator.manual_seed(sample_seed)  # CPU only: leave CUDA's alone
        try:
            # a replacement is read under this index's seeds: a resumed run replaces it the same way
            return load_or_replace(self.inner.__getitem__, index, len(self.inner), self.seed, self.epoch,
                                   self.on_error)
        finally:
            random.setstate(saved[0])
            np.random.set_state(saved[1])
            torch.set_rng_state(saved[2])
