"""A memory policy of your own in one file: ``lru``, a bank of K frames that evicts the frame whose
last read is the oldest (least recently used), with one hyperparameter.

    python train.py imports=[examples/lru_policy.py] model.memory.policy=lru      (docs/architecture.md)
    python evaluate.py imports=[examples/lru_policy.py] checkpoint=runs/default/checkpoints/last.pt

Nothing else changes: the config check, the builder, the read-out and ``tools/gpu_check.py``
read the catalog; the options live under ``model.memory.options.lru``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import torch
from torch import Tensor

from ppmstereo.memory import register_policy
from ppmstereo.memory.bank import BankSelector
from ppmstereo.memory.base import Selection


@dataclass(frozen=True)
class LRUOptions:
    """``model.memory.options.lru``."""

    protect_first: bool = True  # never evict frame 0 (a long video's anchor)


@register_policy("lru", options=LRUOptions, summary="bank of K frames, least recently read evicted")
class LRUSelector(BankSelector):
    """Stores per frame the latest query frame that read it (``last_read``, -1: never read); a
    full bank evicts the entry read least recently (ties: the oldest). Query t reads the bank."""

    extra_frame_axes = {"last_read": 1}  # (B, T): carried to the next window like any frame axis

    def __init__(self, k: int, protect_first: bool = True) -> None:
        super().__init__(k)  # the bank's capacity, k checked
        self.protect_first = protect_first

    @classmethod
    def from_config(cls, cfg: Any, options: LRUOptions) -> "LRUSelector":
        return cls(cfg.k, protect_first=options.protect_first)

    def init_extra(self, batch: int, frames: int, device: torch.device) -> dict[str, Tensor]:
        return {"last_read": torch.full((batch, frames), -1.0, device=device)}

    def priority(self, frames: Tensor, extra: dict[str, Tensor], training: bool) -> Optional[Tensor]:
        return extra["last_read"].gather(1, frames)  # the lowest is evicted

    def observe(self, selection: Selection, mass: Optional[Tensor], extra: dict[str, Tensor]) -> dict[str, Tensor]:
        b, t, k = selection.indices.shape
        query = torch.arange(t, device=selection.indices.device, dtype=torch.float32).view(1, t, 1).expand(b, t, k)
        if selection.valid is not None:
            query = torch.where(selection.valid, query, torch.full_like(query, -1.0))
        last = extra["last_read"].scatter_reduce(1, selection.indices.reshape(b, -1), query.reshape(b, -1), "amax")
        return {"last_read": last}
