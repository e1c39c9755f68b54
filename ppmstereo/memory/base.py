"""The memory interface shared by every policy (PPM and the ablation baselines).

One :class:`MemoryReadout` module lives at each scale of the cascade. Per scale it is used as:

    keys  = memory.prepare(inp)                          # once per scale: q, k = to_qk(inp)
    state = memory.init_state(batch, frames, device)     # or a state carried from a previous window
    for n in range(iters):                               # each refinement iteration n
        f_cost = motion_encoder(corr, disp)              # (B, T, C, h, w)
        v      = memory.values(f_cost)                   # (B, T, C, h, w)  v = to_v(F_cost)
        u      = confidence_head(net, v)                 # (B, T, 1, h, w)  in (0, 1)
        f_agg, state = memory(f_cost, v, u, keys, state) # (B, T, C, h, w)
        ...                                              # GRU on [inp, F_cost, F_agg]

``memory.out_channels == memory.value_dim`` (F_agg has the channels of F_cost).

The state is an explicit object passed in and returned, never kept on ``self`` (docs/architecture.md), so
that a caller can carry it across windows of a long video.

Policies differ only in *which frames* each query frame reads. That choice is a
:class:`FrameSelector` (``policies.py`` for the stateless ones and PPM, ``bank.py`` for the
bank-style ones); the projections, play and attention read-out are shared
(:class:`ppmstereo.memory.readout.AttentionMemory`). A new policy is one new selector class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import torch
from torch import Tensor, nn


@dataclass
class MemoryKeys:
    """Per-scale query/key projections of the static context feature.

    Attributes:
        q: (B, T, D, h, w) queries.
        k: (B, T, D, h, w) keys.
    """

    q: Tensor
    k: Tensor


@dataclass
class MemoryState:
    """Everything a memory policy remembers between iterations (and windows).

    Attributes:
        counts: (B, T, T) float; ``counts[b, t, m]`` = number of times frame m was picked for
            query frame t in earlier iterations (PPM redundancy term, Algorithm 1). Counts start
            at 0; the released-code redundancy adds its own offset of 1.
        iteration: number of read-outs done with this state.
        extra: policy-specific tensors (e.g. usage statistics for ``xmem`` / ``rmem``).
        trace: when tracing is on, one (B, T, K) LongTensor of picked frame indices per read-out
            (-1 marks an empty slot, e.g. a bank that is not full yet).
        stats: when diagnostics are on, one :class:`ppmstereo.memory.stats.ReadoutStats` per
            read-out (alpha, attention entropy, read-out share, picks and attention mass); None =
            off, nothing is computed. Policies without a read-out (``none``) add nothing.
        stats_queries: query positions per frame whose attention rows the diagnostics compute
            exactly (an evenly spaced subsample).
    """

    counts: Tensor
    iteration: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    trace: Optional[list[Tensor]] = None
    stats: Optional[list[Any]] = None
    stats_queries: int = 256


@dataclass
class Selection:
    """The frames each query frame reads at one read-out.

    Attributes:
        indices: (B, T, K) long; ``indices[b, t, j]`` = frame read in slot j by query frame t.
            Always a valid frame index (empty slots hold a placeholder and are masked).
        valid: (B, T, K) bool, or None when every slot is used.
        scores: (B, T, K) float QAM scores of the read frames (PPM), or None; ``play`` turns
            them into key weights.
    """

    indices: Tensor
    valid: Optional[Tensor] = None
    scores: Optional[Tensor] = None


class FrameSelector:
    """Chooses the frames each query reads; one subclass per memory policy.

    Subclasses document what they store (``init_extra``), when they evict and how they select
    (``select``), and how they learn from a read (``observe``). Selectors hold no tensors of
    their own: everything that changes lives in :class:`MemoryState`.
    """

    #: set when ``observe`` needs the attention mass each read slot received
    needs_mass: bool = False

    def init_extra(self, batch: int, frames: int, device: torch.device) -> dict[str, Tensor]:
        """Policy statistics for a fresh state (stored in ``MemoryState.extra``)."""
        return {}

    def select(
        self,
        keys: MemoryKeys,
        confidence: Optional[Tensor],
        state: MemoryState,
        *,
        training: bool,
    ) -> Selection:  # pragma: no cover - interface
        """Pick frames for every query frame. ``confidence``: (B, T, 1, h, w) or None."""
        raise NotImplementedError

    def observe(
        self, selection: Selection, mass: Optional[Tensor], extra: dict[str, Tensor]
    ) -> dict[str, Tensor]:
        """New statistics after a read. ``mass``: (B, T, K) attention mass per read slot."""
        return extra


class MemoryReadout(nn.Module):
    """Base class: projections and the read-out contract; subclasses choose the frames."""

    out_channels: int
    value_dim: int
    qk_dim: int

    def prepare(self, inp: Tensor) -> MemoryKeys:  # pragma: no cover - interface
        raise NotImplementedError

    def values(self, f_cost: Tensor) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def init_state(
        self, batch: int, frames: int, device: torch.device, trace: bool = False,
        stats: bool = False, stats_queries: int = 256,
    ) -> MemoryState:
        """A fresh state; ``trace`` records the picks, ``stats`` the read-out diagnostics."""
        counts = torch.zeros(batch, frames, frames, device=device)
        return MemoryState(
            counts=counts, trace=[] if trace else None, stats=[] if stats else None,
            stats_queries=stats_queries,
        )

    def forward(
        self,
        f_cost: Tensor,
        v: Tensor,
        confidence: Tensor,
        keys: MemoryKeys,
        state: MemoryState,
    ) -> tuple[Tensor, MemoryState]:  # pragma: no cover - interface
        raise NotImplementedError


def check_video(name: str, x: Tensor, channels: Optional[int] = None) -> None:
    """Raise a ValueError unless ``x`` is (B, T, C, h, w) (with ``C == channels`` if given)."""
    if x.dim() != 5 or (channels is not None and x.shape[2] != channels):
        want = f"(B, T, {channels if channels is not None else 'C'}, h, w)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
