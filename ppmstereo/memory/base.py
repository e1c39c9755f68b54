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
(:class:`ppmstereo.memory.readout.AttentionMemory`). A new policy is one new selector class,
registered with ``@register_policy`` (``registry.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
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
        extra_frame_axes: for each ``extra`` tensor, how many of its axes after the batch axis
            index frames of the window (1: ``(B, T)``, 2: ``(B, T, T)``; absent or 0: not per
            frame); the selector declares them (:attr:`FrameSelector.extra_frame_axes`).
    """

    counts: Tensor
    iteration: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    trace: Optional[list[Tensor]] = None
    stats: Optional[list[Any]] = None
    stats_queries: int = 256
    extra_frame_axes: dict[str, int] = field(default_factory=dict)

    def carried(self, shift: int, frames: int) -> "MemoryState":
        """This state fitted to the next window of the same video (streaming inference).

        The state indexes frames by their position in its window: ``counts[b, t, m]`` is how
        often frame ``m`` was picked for query frame ``t``, and the per-frame extras follow
        :attr:`extra_frame_axes`. The next window starts ``shift`` frames later, so its position
        ``p`` holds this window's frame ``p + shift``: every entry moves to the position of its
        frame, entries about frames that left are dropped, new frames start at zero (as in a
        fresh state). ``iteration`` is kept; the trace and the diagnostics are per window and
        restart (empty if they were on).

        Raises:
            ValueError: for a negative shift, ``counts`` that are not ``(B, T, T)``, or an extra
                whose shape does not match its declared frame axes (naming the key).
        """
        if shift < 0 or frames < 1:
            raise ValueError(f"need shift >= 0 and frames >= 1, got shift={shift}, frames={frames}")
        old = self.counts.shape[1]
        if self.counts.dim() != 3 or self.counts.shape[2] != old:
            raise ValueError(f"memory state counts must be (B, T, T), got {tuple(self.counts.shape)}")
        extra = {}
        for key, value in self.extra.items():
            axes = self.extra_frame_axes.get(key, 0)
            if not isinstance(value, Tensor) or axes == 0:
                if isinstance(value, Tensor) and value.dim() > 1 and old in value.shape[1:]:
                    raise ValueError(f"memory state extra[{key!r}] {tuple(value.shape)} looks per frame but "
                                     "its selector declares no frame axes (FrameSelector.extra_frame_axes)")
                extra[key] = value
            elif tuple(value.shape[1:1 + axes]) != (old,) * axes:
                raise ValueError(f"memory state extra[{key!r}] has shape {tuple(value.shape)}; its {axes} "
                                 f"frame axes should have size {old}")
            else:
                extra[key] = shift_frames(value, axes, shift, frames)
        return replace(
            self, counts=shift_frames(self.counts, 2, shift, frames), extra=extra,
            trace=None if self.trace is None else [], stats=None if self.stats is None else [],
        )


def shift_frames(x: Tensor, dims: int, shift: int, frames: int) -> Tensor:
    """Re-index the ``dims`` frame axes after the batch axis of ``x`` ``(B, T_old, [T_old,] ...)``.

    Position ``p`` of the new window is the frame at old position ``p + shift``; positions whose
    frame the old window did not hold get zeros.
    """
    old = x.shape[1]
    out = x.new_zeros(x.shape[0], *([frames] * dims), *x.shape[1 + dims :])
    n = max(0, min(old - shift, frames))
    if n > 0:
        src = (slice(None),) + (slice(shift, shift + n),) * dims
        dst = (slice(None),) + (slice(0, n),) * dims
        out[dst] = x[src]
    return out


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

    #: set when ``select`` returns a valid mask (a bank's empty slots): the read-out masks them
    needs_valid: bool = False
    #: set when ``observe`` needs the attention mass each read slot received
    needs_mass: bool = False
    #: ``init_extra``'s keys -> their number of frame axes after the batch axis (for
    #: :meth:`MemoryState.carried`); keys not listed are not per frame
    extra_frame_axes: dict[str, int] = {}

    @classmethod
    def from_config(cls, cfg: Any, options: Any) -> "FrameSelector":
        """The selector of a ``model.memory`` node ``cfg`` (``cfg.k``: frames read) and this policy's
        options (its registered dataclass, :mod:`ppmstereo.memory.registry`)."""
        return cls()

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
