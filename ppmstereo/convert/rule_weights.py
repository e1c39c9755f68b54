"""Rule-made weights: a deterministic state dict from a manifest alone (the equivalence rule).

Every tensor ``(name, shape)`` gets, with ``seed = 0`` by default::

    g = torch.Generator().manual_seed(zlib.crc32(name.encode()) + 1000003 * seed)
    u = torch.rand(shape, generator=g, dtype=torch.float64) * 2 - 1      # U(-1, 1)
    value = 0.5                        one element (e.g. aggregator.beta: read-out switched on)
            u / sqrt(prod(shape[1:]))  last name part "weight", 2-D or more (fan-in bound)
            1 + 0.1 * u                last name part "weight", 1-D (norm scales)
            1                          last name part "running_var"
            0                          last name part "running_mean"
            0.1 * u                    anything else (biases, embeddings, GRN gamma/beta, ...)

then cast to float32. The released code's reference outputs were computed with these weights,
so a state dict made here, saved as ``{"model": sd}``, stands in for a released checkpoint.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path
from typing import Sequence, Union

import torch

from ppmstereo.convert.manifest import Manifest

SEED_STRIDE = 1000003  # generator seed = crc32(name) + SEED_STRIDE * seed


def rule_generator(name: str, seed: int = 0) -> torch.Generator:
    """The CPU generator of tensor ``name``: seeded by the CRC-32 of its UTF-8 name."""
    return torch.Generator().manual_seed(zlib.crc32(name.encode("utf-8")) + SEED_STRIDE * seed)


def rule_tensor(name: str, shape: Sequence[int], seed: int = 0) -> torch.Tensor:
    """The rule's float32 value of one tensor (see the module docstring for the cases)."""
    shape = tuple(int(s) for s in shape)
    last = name.rsplit(".", 1)[-1]
    if math.prod(shape) == 1:
        return torch.full(shape, 0.5, dtype=torch.float32)
    if last == "running_var":
        return torch.ones(shape, dtype=torch.float32)
    if last == "running_mean":
        return torch.zeros(shape, dtype=torch.float32)
    u = torch.rand(shape, generator=rule_generator(name, seed), dtype=torch.float64) * 2 - 1
    if last == "weight" and len(shape) >= 2:
        value = u / math.sqrt(math.prod(shape[1:]))
    elif last == "weight":
        value = 1 + 0.1 * u
    else:
        value = 0.1 * u
    return value.to(torch.float32)


def rule_state_dict(manifest: Manifest, seed: int = 0) -> dict[str, torch.Tensor]:
    """Every tensor of ``manifest`` made by the rule, in manifest order."""
    return {t.name: rule_tensor(t.name, t.shape, seed) for t in manifest.tensors}


def save_rule_checkpoint(manifest: Manifest, path: Union[str, Path], seed: int = 0) -> Path:
    """Write ``{"model": rule_state_dict(manifest, seed)}``: a stand-in for a released file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": rule_state_dict(manifest, seed)}, path)
    return path


__all__ = [
    "SEED_STRIDE",
    "rule_generator",
    "rule_state_dict",
    "rule_tensor",
    "save_rule_checkpoint",
]
