"""Clip-level memory policies: ``ppm`` (ours), ``full`` and ``random`` (paper Table 2).

These read any frame of the clip (past and future, as the released code does). The bank-style
policies that treat the clip as a time-ordered stream (``latest``, ``memflow``, ``xmem``,
``rmem``) are in ``bank.py``.
"""

from __future__ import annotations

from typing import Any, Optional

import torch
from torch import Tensor

from ppmstereo.spec.builtins import PPMOptions, RandomOptions  # the options live on the torch-free floor

from .base import FrameSelector, MemoryKeys, MemoryState, Selection
from .pick import top_k
from .qam import QualityAssessment, build_qam


def all_frames(batch: int, frames: int, device: torch.device) -> Tensor:
    """(B, T, T) indices where every query reads every frame 0..T-1."""
    return torch.arange(frames, device=device).expand(batch, frames, frames)


class FullSelector(FrameSelector):
    """``full``: every query frame reads every frame of the clip. Stores nothing, never evicts.

    Cost grows with T (T*h*w keys per query); the reference point for PPM's fixed-K read-out.
    """

    def select(self, keys: MemoryKeys, confidence: Optional[Tensor], state: MemoryState, *,
               training: bool) -> Selection:
        b, t = keys.q.shape[:2]
        return Selection(indices=all_frames(b, t, keys.q.device))


class RandomSelector(FrameSelector):
    """``random``: each query reads K frames of the clip drawn uniformly without replacement.

    Stores nothing. The draw at read-out n uses a CPU generator seeded with
    ``(seed, n)``, so the same seed and call sequence give the same frames on any device.
    """

    def __init__(self, k: int, seed: int = 0) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = k
        self.seed = seed

    @classmethod
    def from_config(cls, cfg: Any, options: RandomOptions) -> "RandomSelector":
        return cls(cfg.k, seed=options.seed)

    def select(self, keys: MemoryKeys, confidence: Optional[Tensor], state: MemoryState, *,
               training: bool) -> Selection:
        b, t = keys.q.shape[:2]
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + state.iteration)
        order = torch.rand(b, t, t, generator=gen).argsort(dim=-1)
        picked = order[..., : min(self.k, t)].sort(dim=-1).values
        return Selection(indices=picked.to(keys.q.device))


class PPMSelector(FrameSelector):
    """``ppm`` (ours): QAM scores, then the top-K frames per query (Algorithm 1).

    Stores the per-query selection counts (``MemoryState.counts``, updated by the read-out) that
    feed the redundancy term. Nothing is evicted: every frame of the clip is a candidate at every
    iteration; the K best-scoring frames are read (``pick: false`` reads all T, still
    weighted by their scores if play is on).

    Args:
        k: frames per query (K >= T reads all frames).
        pick: top-K on/off.
        qam: the quality assessment with its terms (:func:`~ppmstereo.memory.qam.build_qam`;
            default: the paper's, every term on).
    """

    def __init__(self, k: int, *, pick: bool = True, qam: Optional[QualityAssessment] = None) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = k
        self.pick = pick
        self.qam = qam if qam is not None else build_qam()

    @classmethod
    def from_config(cls, cfg: Any, options: PPMOptions) -> "PPMSelector":
        qam = build_qam(options.similarity, options.redundancy, options.use_confidence, options.pool_size)
        return cls(cfg.k, pick=options.pick, qam=qam)

    def scores(self, keys: MemoryKeys, confidence: Optional[Tensor], state: MemoryState) -> Tensor:
        """(B, T, T) QAM scores S for every query/candidate pair."""
        return self.qam(keys.q, keys.k, confidence, state.counts)

    def select(self, keys: MemoryKeys, confidence: Optional[Tensor], state: MemoryState, *,
               training: bool) -> Selection:
        b, t = keys.q.shape[:2]
        scores = self.scores(keys, confidence, state)
        if not self.pick or self.k >= t:
            return Selection(indices=all_frames(b, t, scores.device), scores=scores)
        indices, values = top_k(scores, self.k)
        return Selection(indices=indices, scores=values)
