"""Bank-style memory policies: ``latest``, ``memflow``, ``xmem``, ``rmem`` (paper Table 2).

These treat the clip as a stream written in time order into a bank of fixed capacity. At every
read-out the write sequence 0, 1, ..., T-1 is replayed: frame t is written (the newest frame
always enters; a full bank first evicts one entry), then query frame t reads what the bank holds.
Eviction uses the statistics of earlier read-outs (``MemoryState.extra``), so the T queries of
one iteration are still read in one batched attention call; the attention mass each entry
receives is then folded into the statistics (``observe``), and the next iteration's replay
evicts accordingly. The replay touches only (B, K) index tensors, on the device of the clip, and
never reads a value back to the host: no synchronisation per iteration on a GPU. A clip of at
most K frames never evicts, so there the read-out skips the per-slot mass and ``observe`` leaves
the statistics as they are.

:class:`FrameBank` is the bank itself, usable on its own for scripted write/read sequences.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import torch
from torch import Tensor

from ppmstereo.spec.builtins import RMemOptions  # the options live on the torch-free floor

from .base import FrameSelector, MemoryKeys, MemoryState, Selection


class FrameBank:
    """A batched bank of frame indices with ``capacity`` slots.

    Args:
        capacity: number of slots K.
        batch: B independent banks written in lock step.
        protect_first: frame 0 is never evicted (unless capacity is 1: the newest frame always
            enters, and then has to replace it).
    """

    def __init__(self, capacity: int, batch: int = 1, protect_first: bool = False,
                 device: Optional[torch.device] = None) -> None:
        if capacity < 1:
            raise ValueError(f"bank capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.protect_first = protect_first
        self.frames = torch.full((batch, capacity), -1, dtype=torch.long, device=device)
        self.size = 0

    @property
    def full(self) -> bool:
        return self.size == self.capacity

    def write(self, frame: int, priority: Optional[Tensor] = None) -> Tensor:
        """Store ``frame``; when full, first evict the entry of lowest ``priority``.

        Args:
            frame: the frame index being written (frames are written in time order).
            priority: (B, capacity) float per current slot, lower = evicted first; ties go to
                the oldest frame. None = evict the oldest (FIFO).
        Returns:
            (B,) long: the evicted frame per batch element, -1 where nothing was evicted.
        """
        b = self.frames.shape[0]
        if not self.full:
            self.frames[:, self.size] = frame
            self.size += 1
            return torch.full((b,), -1, dtype=torch.long, device=self.frames.device)
        pri = self.frames.float() if priority is None else priority.detach().float().to(self.frames.device)
        if pri.shape != self.frames.shape:
            raise ValueError(f"priority must have shape {tuple(self.frames.shape)}, got {tuple(pri.shape)}")
        if self.protect_first and self.capacity > 1:
            pri = pri.masked_fill(self.frames == 0, math.inf)
        lowest = pri == pri.min(dim=-1, keepdim=True).values
        # Oldest frame among the lowest-priority entries (frame indices grow with time).
        slot = self.frames.masked_fill(~lowest, torch.iinfo(torch.long).max).argmin(dim=-1)
        rows = torch.arange(b, device=self.frames.device)
        evicted = self.frames[rows, slot].clone()
        self.frames[rows, slot] = frame
        return evicted

    def read(self) -> tuple[Tensor, Tensor]:
        """(B, capacity) frame indices and (B, capacity) validity; empty slots hold frame 0."""
        valid = self.frames >= 0
        return self.frames.clamp_min(0), valid

    def contents(self) -> list[list[int]]:
        """Sorted frame indices held per batch element (for tests and visualisation)."""
        return [sorted(int(f) for f in row if f >= 0) for row in self.frames]


def scatter_reads(
    policy: str, selection: Selection, mass: Optional[Tensor], mass_into: Tensor, reads_into: Tensor
) -> tuple[Tensor, Tensor]:
    """Add each read slot's attention mass and one read to its frame's (B, T) statistics.

    Args:
        policy: the policy name, for the error when ``mass`` is missing.
        selection: the (B, T, K) read; invalid slots add nothing.
        mass: (B, T, K) attention mass per read slot (required).
        mass_into, reads_into: (B, T) tensors the masses and read counts are scatter-added onto.
    Returns:
        (B, T) ``mass_into`` plus the masses, (B, T) ``reads_into`` plus the read counts.
    """
    if mass is None:
        raise ValueError(f"{policy} needs the attention mass of each read")
    b = mass.shape[0]
    ok = torch.ones_like(mass) if selection.valid is None else selection.valid.to(mass.dtype)
    idx = selection.indices.reshape(b, -1)
    mass_sum = mass_into.scatter_add(1, idx, (mass * ok).reshape(b, -1))
    return mass_sum, reads_into.scatter_add(1, idx, ok.reshape(b, -1))


def never_evicts(selection: Selection, capacity: int) -> bool:
    """A clip of at most ``capacity`` frames fills the bank without evicting (its (B, T, K') read)."""
    return selection.indices.shape[1] <= capacity


class BankSelector(FrameSelector):
    """Shared replay for bank-style policies; subclasses define ``priority`` (and statistics)."""

    capacity: int
    protect_first: bool = False
    needs_valid = True  # a bank that is not full yet has empty slots

    def __init__(self, k: int) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.capacity = k

    @classmethod
    def from_config(cls, cfg: Any, options: Any) -> "BankSelector":
        return cls(cfg.k)

    def priority(self, frames: Tensor, extra: dict[str, Tensor], training: bool) -> Optional[Tensor]:
        """(B, capacity) eviction priority of the bank's current entries; None = oldest first."""
        return None

    def replay(self, batch: int, frames: int, extra: dict[str, Tensor], training: bool,
               device: Optional[torch.device] = None) -> tuple[Tensor, Tensor]:
        """Write frames 0..T-1 in order; read after each write. Returns two (B, T, K') on ``device``."""
        bank = FrameBank(min(self.capacity, frames), batch, self.protect_first, device)
        stats = {name: x.detach().to(bank.frames.device) for name, x in extra.items()}
        indices, valid = [], []
        for t in range(frames):
            pri = self.priority(bank.frames.clamp_min(0), stats, training) if bank.full else None
            bank.write(t, pri)
            idx, ok = bank.read()
            indices.append(idx)
            valid.append(ok)
        return torch.stack(indices, dim=1), torch.stack(valid, dim=1)

    def select(self, keys: MemoryKeys, confidence: Optional[Tensor], state: MemoryState, *,
               training: bool) -> Selection:
        b, t = keys.q.shape[:2]
        indices, valid = self.replay(b, t, state.extra, training, keys.q.device)
        return Selection(indices=indices, valid=valid)  # empty slots masked; no host check


class LatestSelector(BankSelector):
    """``latest``: query t reads the K most recent frames up to itself, t-K+1..t (FIFO bank).

    Stores nothing beyond the bank; evicts the oldest entry when full; early queries read fewer
    frames (t+1 < K), the empty slots are masked.
    """


class MemFlowSelector(LatestSelector):
    """``memflow``: MemFlow's memory for optical flow, a FIFO of one past frame.

    Query t reads its own frame and the previous one {t-1, t} (frame 0 reads itself), as MemFlow
    attends over the current frame's keys together with its one-frame memory. Ignores memory.k.
    """

    def __init__(self) -> None:
        super().__init__(2)

    @classmethod
    def from_config(cls, cfg: Any, options: Any) -> "MemFlowSelector":
        return cls()


class XMemSelector(BankSelector):
    """``xmem``: XMem-style working memory of K frames with least-frequently-used eviction.

    Stores per frame the attention mass accumulated over all reads (``usage_sum``) and the
    number of reads it took part in (``reads``); usage = usage_sum / reads (mean mass per read).
    Evicts, when a new frame arrives at a full bank, the entry of lowest usage (ties: the oldest);
    the first frame and the newest (incoming) frame are protected. Query t reads the bank.
    """

    needs_mass = True
    protect_first = True

    extra_frame_axes = {"usage_sum": 1, "reads": 1}

    def init_extra(self, batch: int, frames: int, device: torch.device) -> dict[str, Tensor]:
        zeros = torch.zeros(batch, frames, device=device)
        return {"usage_sum": zeros, "reads": zeros.clone()}

    def priority(self, frames: Tensor, extra: dict[str, Tensor], training: bool) -> Tensor:
        usage = extra["usage_sum"] / extra["reads"].clamp_min(1.0)
        return usage.gather(1, frames)

    def observe(self, selection: Selection, mass: Optional[Tensor], extra: dict[str, Tensor]) -> dict[str, Tensor]:
        if mass is None and never_evicts(selection, self.capacity):
            return extra  # a clip of at most K frames: nothing is evicted, no mass was computed
        usage_sum, reads = scatter_reads("xmem", selection, mass, extra["usage_sum"], extra["reads"])
        return {"usage_sum": usage_sum, "reads": reads}


class RMemSelector(BankSelector):
    """``rmem``: RMem-style restricted memory bank of K frames.

    Stores per frame a relevance (attention mass per read, EMA-smoothed with factor ``ema``
    over read-outs: rel <- ema * rel + (1 - ema) * mean mass of this read-out; the first read
    sets it) and its read count t_k. The first frame is never evicted and the newest always
    enters. In training the oldest other entry is evicted; at test the entry with the lowest
    upper confidence bound ``rel_k + ucb_c * sqrt(ln(sum_j t_j) / (t_k + ucb_offset))`` is.
    Query t reads the bank.
    """

    needs_mass = True
    protect_first = True

    def __init__(self, k: int, *, ema: float = 0.8, ucb_c: float = 1.5, ucb_offset: float = 8.0) -> None:
        super().__init__(k)
        self.ema = ema
        self.ucb_c = ucb_c
        self.ucb_offset = ucb_offset

    @classmethod
    def from_config(cls, cfg: Any, options: RMemOptions) -> "RMemSelector":
        return cls(cfg.k, ema=options.usage_ema, ucb_c=options.ucb_c, ucb_offset=options.ucb_offset)

    extra_frame_axes = {"relevance": 1, "reads": 1}

    def init_extra(self, batch: int, frames: int, device: torch.device) -> dict[str, Tensor]:
        zeros = torch.zeros(batch, frames, device=device)
        return {"relevance": zeros, "reads": zeros.clone()}

    def ucb(self, extra: dict[str, Tensor]) -> Tensor:
        """(B, T) upper confidence bound of every frame."""
        reads = extra["reads"]
        total = reads.sum(dim=-1, keepdim=True).clamp_min(1.0)
        return extra["relevance"] + self.ucb_c * torch.sqrt(torch.log(total) / (reads + self.ucb_offset))

    def priority(self, frames: Tensor, extra: dict[str, Tensor], training: bool) -> Optional[Tensor]:
        if training:
            return None  # oldest first
        return self.ucb(extra).gather(1, frames)

    def observe(self, selection: Selection, mass: Optional[Tensor], extra: dict[str, Tensor]) -> dict[str, Tensor]:
        if mass is None and never_evicts(selection, self.capacity):
            return extra  # a clip of at most K frames: nothing is evicted, no mass was computed
        mass_sum, n = scatter_reads(
            "rmem", selection, mass, torch.zeros_like(extra["relevance"]), torch.zeros_like(extra["reads"])
        )
        mean_mass = mass_sum / n.clamp_min(1.0)
        old = extra["relevance"]
        smoothed = torch.where(extra["reads"] > 0, self.ema * old + (1.0 - self.ema) * mean_mass, mean_mass)
        return {"relevance": torch.where(n > 0, smoothed, old), "reads": extra["reads"] + n}
