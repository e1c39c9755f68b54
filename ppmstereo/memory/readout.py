"""Read-out: global spatio-temporal attention over the picked frames (paper §3.6, Algorithm 1 l. 12).

    F_agg = F_cost + alpha * softmax(q k'^T / sqrt(D)) v'

Every query pixel of frame t attends to all K*h*w key positions of the K frames picked for t
(single head, as the release). The T queries of a clip are batched: the attention is one
``scaled_dot_product_attention`` call over ``B*T`` sequences of ``h*w`` queries and ``K*h*w``
keys, so its cost is linear in T at fixed K. ``alpha`` is a learnable scalar initialised at 0 in
the release (``alpha_init``), so a fresh model starts as the no-memory baseline.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import replace
from typing import Iterator, Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ppmstereo.spec.choices import QK_INITS, READOUT_DTYPES, V_INITS  # noqa: F401  (re-exported)

from .base import FrameSelector, MemoryKeys, MemoryReadout, MemoryState, Selection, check_video
from .pick import add_counts
from .play import WEIGHT_FUNCTIONS, slot_mask
from .stats import ReadoutStats, attention_probe, readout_share


HEAD_MULTIPLE = 8  # the fused SDPA kernels (flash, memory-efficient) want head sizes divisible by 8


def fused_head_size(qk_dim: int, value_dim: int) -> int:
    """The one head size q, k and v are padded to: the larger of the two, rounded up to 8."""
    return -(-max(qk_dim, value_dim) // HEAD_MULTIPLE) * HEAD_MULTIPLE


# READOUT_DTYPES: auto = the dtype autocast gives (fp32 without it) | bf16 = always bf16, as the
# release's flash call


def attend(
    q: Tensor,
    k: Tensor,
    v: Tensor,
    *,
    valid: Optional[Tensor] = None,
    scale: Optional[float] = None,
    with_mass: bool = False,
) -> tuple[Tensor, Optional[Tensor]]:
    """Softmax attention from every query position to all positions of K frames.

    One ``scaled_dot_product_attention`` call whose q, k and v share one head size divisible by
    8, so that PyTorch can take a fused kernel (flash attention needs equal sizes, the
    memory-efficient kernel multiples of 8) instead of the math path, which materialises the
    (L, K*S) score matrix and keeps it for backward. Where the sizes differ, q and k are padded
    with zero channels (the logits do not change; the scale is passed explicitly, from the true
    D) and v with zero channels, which the output drops. The per-slot mass comes out of the
    same call: K one-hot slot indicators appended to v as extra channels.

    Args:
        q: (N, L, D) queries (N = B*T sequences, L = h*w positions).
        k: (N, K, S, D) keys of K frames with S positions each.
        v: (N, K, S, C) values.
        valid: (N, K) bool, False = slot not attended; None = all attended. Every row needs at
            least one valid slot. Read on the device: no host synchronisation.
        scale: softmax scale; None = 1/sqrt(D).
        with_mass: also return the attention mass each slot receives, averaged over the queries.
    Returns:
        out (N, L, C), and mass (N, K) (rows sum to 1) or None.
    """
    n, kk, s, d = k.shape
    c = v.shape[-1]
    keys = k.reshape(n, kk * s, d)
    vals = v.reshape(n, kk * s, c)
    if with_mass:
        eye = torch.eye(kk, dtype=vals.dtype, device=vals.device).repeat_interleave(s, dim=0)
        vals = torch.cat([vals, eye.expand(n, kk * s, kk)], dim=-1)
    width = vals.shape[-1]
    p = fused_head_size(d, width)
    scale = 1.0 / math.sqrt(d) if scale is None else scale
    if p != d:
        q, keys = F.pad(q, (0, p - d)), F.pad(keys, (0, p - d))
    if p != width:
        vals = F.pad(vals, (0, p - width))
    mask = None if valid is None else valid.repeat_interleave(s, dim=1)[:, None, None, :]  # (N, 1, 1, K*S)
    # Contiguous rows: the fused kernels need a unit stride on the last axis.
    q, keys, vals = (x.contiguous()[:, None] for x in (q, keys, vals))
    out = F.scaled_dot_product_attention(q, keys, vals, attn_mask=mask, scale=scale)[:, 0]
    mass = out[..., c:c + kk].mean(dim=1) if with_mass else None
    return out[..., :c], mass


@torch.no_grad()
def init_qk(weight: Tensor, mode: str = "default", gain: float = 1.0) -> Tensor:
    """Initialise the (2D, C, 1, 1) ``to_qk`` weight in place (rows [:D] = q, [D:] = k).

    ``default`` keeps the conv's own init (independent q and k); ``tied`` copies the q rows onto
    the k rows. Both are then multiplied by ``gain``. Returns ``weight``.
    """
    if mode not in QK_INITS:
        raise ValueError(f"qk_init must be one of {QK_INITS}, got {mode!r}")
    if mode == "tied":
        d = weight.shape[0] // 2
        weight[d:] = weight[:d]
    if gain != 1.0:
        weight.mul_(gain)
    return weight


@torch.no_grad()
def init_v(weight: Tensor, mode: str = "default") -> Tensor:
    """Initialise the (C, C, 1, 1) ``to_v`` weight in place: ``default`` keeps the conv's own init,
    ``identity`` sets v = F_cost (so the read-out starts as an attention-weighted average of the
    picked frames' cost features, in F_cost's own coordinates). Returns ``weight``."""
    if mode not in V_INITS:
        raise ValueError(f"v_init must be one of {V_INITS}, got {mode!r}")
    if mode == "identity":
        if weight.shape[0] != weight.shape[1] or weight.shape[2:] != (1, 1):
            raise ValueError(f"identity v_init needs a square 1x1 weight, got {tuple(weight.shape)}")
        weight.copy_(torch.eye(weight.shape[0], dtype=weight.dtype)[..., None, None])
    return weight


def gather_frames(x: Tensor, indices: Tensor) -> Tensor:
    """x[b, indices[b, t, j]] for every (b, t, j). (B, T, ...) , (B, T, K) -> (B, T, K, ...)."""
    b = torch.arange(x.shape[0], device=x.device)[:, None, None]
    return x[b, indices]


class _ProjectedValues(MemoryReadout):
    """Shared ``values``: the per-frame 1x1 projection ``to_v`` (set by the subclass)."""

    to_v: nn.Conv2d

    def values(self, f_cost: Tensor) -> Tensor:
        """v = to_v(F_cost). (B, T, value_dim, h, w) -> same shape."""
        check_video("f_cost", f_cost, self.value_dim)
        b, t = f_cost.shape[:2]
        return self.to_v(f_cost.flatten(0, 1)).unflatten(0, (b, t))


class NoMemory(_ProjectedValues):
    """``policy: none``: no read-out, F_agg = F_cost (the baseline of Table 2).

    Stores nothing and selects nothing. With ``with_values`` it keeps the ``to_v`` projection so
    that the confidence head sees the same input as with memory; DynamicStereo has neither.
    """

    def __init__(self, context_dim: int, value_dim: int, with_values: bool = True, v_init: str = "default") -> None:
        super().__init__()
        self.value_dim = value_dim
        self.out_channels = value_dim
        self.qk_dim = context_dim
        if with_values:
            self.to_v = nn.Conv2d(value_dim, value_dim, 1, bias=False)
            init_v(self.to_v.weight, v_init)  # as with memory: the confidence head sees the same v

    def prepare(self, inp: Tensor) -> MemoryKeys:
        check_video("inp", inp)
        return MemoryKeys(q=inp, k=inp)  # unused; no projection, no copy

    def forward(
        self,
        f_cost: Tensor,
        v: Tensor,
        confidence: Optional[Tensor],
        keys: MemoryKeys,
        state: MemoryState,
    ) -> tuple[Tensor, MemoryState]:
        check_video("f_cost", f_cost, self.value_dim)
        return f_cost, replace(state, iteration=state.iteration + 1)


class AttentionMemory(_ProjectedValues):
    """Projections, play and attention read-out; the frames come from a :class:`FrameSelector`.

    Args:
        context_dim: channels of ``inp`` (keys/queries are projected from it).
        value_dim: channels of F_cost (= values = output).
        qk_dim: query/key channels D.
        selector: the memory policy (which frames each query reads).
        pe: temporal position encoding module ``pe(T) -> (T, D)``, or None (play's P off).
        weight_mode: ``sum`` | ``mean`` for the play weights, or ``none`` / None to leave keys
            unweighted (its function is chosen here, once).
            Weights are applied only when the selector provides scores (PPM).
        softmax_scale: None = 1/sqrt(D); a float = that constant (released code).
        qk_init: initialisation of ``to_qk`` (neither the paper nor the release specifies one):
            ``default`` = PyTorch's conv init, q and k independent (released); ``tied`` (ours) =
            the same random rows for q and k, so that at the start ``q_t . k_m`` is a
            similarity of the context features (positive semi-definite) instead of a random
            bilinear form; the two halves then train independently.
        qk_init_gain: factor on the initial ``to_qk`` weights (ours; 1 = the default scale). The
            the logits scale with its square: at 1 on the tiny preset they have a std of ~0.01 and
            the attention is uniform (entropy / log #keys = 0.99998; docs/results.md).
        v_init: initialisation of ``to_v`` (ours): ``default`` (PyTorch's conv init, released) or
            ``identity`` (v = F_cost at the start).
        alpha_init: the read-out gain at the start. 0 (released) = the no-memory baseline; ours
            otherwise: with alpha = 0 the read-out's q, k, v and PE get no gradient (each is
            scaled by alpha), so they train only after alpha has moved (docs/memory.md).
    """

    def __init__(
        self,
        *,
        context_dim: int,
        value_dim: int,
        qk_dim: int,
        selector: FrameSelector,
        pe: Optional[nn.Module] = None,
        weight_mode: Optional[str] = "sum",
        softmax_scale: Optional[float] = None,
        qk_init: str = "default",
        qk_init_gain: float = 1.0,
        v_init: str = "default",
        alpha_init: float = 0.0,
        readout_dtype: str = "auto",
    ) -> None:
        super().__init__()
        if not math.isfinite(alpha_init):
            raise ValueError(f"alpha_init must be a finite number, got {alpha_init}")
        if readout_dtype not in READOUT_DTYPES:
            raise ValueError(f"readout_dtype must be one of {READOUT_DTYPES}, got {readout_dtype!r}")
        self.readout_dtype = readout_dtype
        if qk_init not in QK_INITS:
            raise ValueError(f"qk_init must be one of {QK_INITS}, got {qk_init!r}")
        if not qk_init_gain > 0:
            raise ValueError(f"qk_init_gain must be > 0, got {qk_init_gain}")
        self.context_dim = context_dim
        self.value_dim = value_dim
        self.out_channels = value_dim
        self.qk_dim = qk_dim
        self.selector = selector
        if weight_mode is not None and weight_mode not in WEIGHT_FUNCTIONS:
            raise ValueError(f"weights must be one of {', '.join(WEIGHT_FUNCTIONS)}; got {weight_mode!r}")
        self.weight_fn = WEIGHT_FUNCTIONS[weight_mode] if weight_mode is not None else None
        self.softmax_scale = softmax_scale
        self.to_qk = nn.Conv2d(context_dim, 2 * qk_dim, 1, bias=False)  # released: no bias
        init_qk(self.to_qk.weight, qk_init, qk_init_gain)
        self.to_v = nn.Conv2d(value_dim, value_dim, 1, bias=False)
        init_v(self.to_v.weight, v_init)
        self.pe = pe
        # The residual gate starts closed in the released code (`beta = zeros(1)`); alpha_init is ours.
        self.alpha = nn.Parameter(torch.full((1,), float(alpha_init)))

    def prepare(self, inp: Tensor) -> MemoryKeys:
        """q, k = to_qk(inp). (B, T, context_dim, h, w) -> two (B, T, qk_dim, h, w)."""
        check_video("inp", inp, self.context_dim)
        b, t = inp.shape[:2]
        q, k = self.to_qk(inp.flatten(0, 1)).unflatten(0, (b, t)).chunk(2, dim=2)
        return MemoryKeys(q=q, k=k)

    def init_state(
        self, batch: int, frames: int, device: torch.device, trace: bool = False,
        stats: bool = False, stats_queries: int = 256,
    ) -> MemoryState:
        state = super().init_state(batch, frames, device, trace, stats, stats_queries)
        state.extra = self.selector.init_extra(batch, frames, device)
        state.extra_frame_axes = dict(self.selector.extra_frame_axes)
        return state

    def _check(self, f_cost: Tensor, v: Tensor, confidence: Optional[Tensor], keys: MemoryKeys,
               state: MemoryState) -> None:
        check_video("f_cost", f_cost, self.value_dim)
        b, t, _, h, w = f_cost.shape
        if v.shape != f_cost.shape:
            raise ValueError(f"v must have the shape of f_cost {tuple(f_cost.shape)}, got {tuple(v.shape)}")
        if confidence is not None and confidence.shape != (b, t, 1, h, w):
            raise ValueError(f"confidence must have shape {(b, t, 1, h, w)}, got {tuple(confidence.shape)}")
        for name, x in (("keys.q", keys.q), ("keys.k", keys.k)):
            if x.shape != (b, t, self.qk_dim, h, w):
                raise ValueError(f"{name} must have shape {(b, t, self.qk_dim, h, w)}, got {tuple(x.shape)}")
        if state.counts.shape != (b, t, t):
            raise ValueError(
                f"state.counts must have shape {(b, t, t)} for this clip, got {tuple(state.counts.shape)}"
                " (was the state made for another batch size or clip length?)"
            )

    def readout(self, v: Tensor, keys: MemoryKeys, selection: Selection) -> tuple[Tensor, Optional[Tensor]]:
        """Play + attention for a given selection, without the residual gate.

        Args:
            v: (B, T, C, h, w) values; keys: (B, T, D, h, w) each; selection: (B, T, K) fields.
        Returns:
            (B, T, C, h, w) attention output, and (B, T, K) mass per slot if the selector needs it.
        """
        return self._attend(v, self.play(v, keys, selection))

    def play(
        self, v: Tensor, keys: MemoryKeys, selection: Selection
    ) -> tuple[Tensor, Tensor, Tensor, Optional[Tensor]]:
        """The attention inputs after play: q_t + P_t, k'_m = S̄ k_m + P_m and the picked values.

        Returns:
            q (B*T, h*w, D), k (B*T, K, h*w, D), v (B*T, K, h*w, C), valid (B*T, K) or None.
        """
        b, t, c, h, w = v.shape
        d = self.qk_dim
        idx = selection.indices
        kk = idx.shape[-1]
        # Go channels-last once per frame (T copies), then gather the K frames of every query
        # (T*K copies); the attention then sees contiguous (B*T, K*h*w, D) sequences.
        q = keys.q.flatten(3).transpose(-1, -2)  # (B, T, hw, D)
        k_sel = gather_frames(keys.k.flatten(3).transpose(-1, -2), idx)  # (B, T, K, hw, D)
        v_sel = gather_frames(v.flatten(3).transpose(-1, -2), idx)  # (B, T, K, hw, C)
        if self.weight_fn is not None and selection.scores is not None:
            wts = self.weight_fn(selection.scores, slot_mask(selection.scores, selection.valid))
            wts = wts.to(k_sel.dtype)[..., None, None]  # k'_m = S̄ k_m
        else:
            wts = None
        if self.pe is not None:
            pe = self.pe(t).to(device=q.device, dtype=q.dtype)  # (T, D)
            q = q + pe[None, :, None, :]  # q_t + P_t
            pe_sel = pe[idx][..., None, :]  # P_m, (B, T, K, 1, D)
            k_sel = k_sel + pe_sel if wts is None else torch.addcmul(pe_sel, k_sel, wts)
        elif wts is not None:
            k_sel = k_sel * wts
        qf = q.reshape(b * t, h * w, d)
        kf = k_sel.reshape(b * t, kk, h * w, d)
        vf = v_sel.reshape(b * t, kk, h * w, c)
        valid = None if selection.valid is None else selection.valid.reshape(b * t, kk)
        return qf, kf, vf, valid

    def _attend(
        self, v: Tensor, played: tuple[Tensor, Tensor, Tensor, Optional[Tensor]]
    ) -> tuple[Tensor, Optional[Tensor]]:
        """softmax(q k'^T / sqrt(D)) v' of :meth:`play`'s output, back to (B, T, C, h, w)."""
        b, t, c, h, w = v.shape
        qf, kf, vf, valid = played
        # The per-slot mass only where the policy uses it: a bank of K slots evicts only when the
        # clip has more than K frames (at training T = K it never does).
        with_mass = self.selector.needs_mass and t > kf.shape[1]
        if self.readout_dtype == "bf16":  # the release: q, k, v cast to bf16, the output to fp32
            qf, kf, vf = (x.to(torch.bfloat16) for x in (qf, kf, vf))
        out, mass = attend(qf, kf, vf, valid=valid, scale=self.softmax_scale, with_mass=with_mass)
        if self.readout_dtype == "bf16":
            out, mass = out.float(), (None if mass is None else mass.float())
        out = out.reshape(b, t, h, w, c).permute(0, 1, 4, 2, 3)
        return out, (None if mass is None else mass.reshape(b, t, kf.shape[1]))

    def forward(
        self,
        f_cost: Tensor,
        v: Tensor,
        confidence: Optional[Tensor],
        keys: MemoryKeys,
        state: MemoryState,
    ) -> tuple[Tensor, MemoryState]:
        """One read-out at one iteration.

        Args:
            f_cost: (B, T, C, h, w) cost features F_cost; v: (B, T, C, h, w) values.
            confidence: (B, T, 1, h, w) confidence u (needed by PPM's confidence term).
            keys: from :meth:`prepare`; state: from :meth:`init_state` or the previous call.
        Returns:
            F_agg (B, T, C, h, w) and the new state (counts, policy statistics, trace).
        """
        self._check(f_cost, v, confidence, keys, state)
        # Indices are discrete; the picked scores keep their gradient (play weights depend on
        # them, as in the release, so the confidence head also learns through the read-out).
        selection = self.selector.select(keys, confidence, state, training=self.training)
        played = self.play(v, keys, selection)
        out, mass = self._attend(v, played)
        f_agg = f_cost + self.alpha.to(f_cost.dtype) * out.to(f_cost.dtype)
        counts = add_counts(state.counts, selection.indices, selection.valid)
        extra = self.selector.observe(selection, None if mass is None else mass.detach(), state.extra)
        picked = selection.indices
        if selection.valid is not None:
            picked = picked.masked_fill(~selection.valid, -1)
        trace = state.trace if state.trace is None else [*state.trace, picked.detach()]
        stats = state.stats
        if stats is not None:  # diagnostics: only when the caller's state asks for them
            stats = [*stats, self._stats(played, out, f_cost, picked, state.stats_queries, confidence)]
        return f_agg, replace(
            state, counts=counts, iteration=state.iteration + 1, extra=extra, trace=trace, stats=stats
        )

    @torch.no_grad()
    def _stats(self, played: tuple[Tensor, Tensor, Tensor, Optional[Tensor]], out: Tensor, f_cost: Tensor,
               picked: Tensor, queries: int, confidence: Optional[Tensor] = None) -> ReadoutStats:
        """:class:`ReadoutStats` of one read-out (exact rows for ``queries`` probed positions)."""
        b, t, kk = picked.shape
        qf, kf, _, valid = played
        entropy, logit_std, mass = attention_probe(qf, kf, valid=valid, scale=self.softmax_scale, queries=queries)
        return ReadoutStats(
            alpha=self.alpha.detach().float().reshape(()).clone(),
            entropy=entropy.reshape(b, t),
            logit_std=logit_std.reshape(b, t),
            share=readout_share(self.alpha, out, f_cost),
            picked=picked.detach(),
            mass=mass.reshape(b, t, kk),
            confidence=None if confidence is None else confidence.detach().float().mean((2, 3, 4)),
        )


@contextmanager
def readout_knocked_out(model: nn.Module) -> Iterator[int]:
    """Every read-out of ``model`` switched off while the block runs: each
    :class:`AttentionMemory`'s alpha is set to 0, so F_agg = F_cost and everything else is as
    trained; the alphas are restored afterwards, also on an error. Yields how many read-outs it
    switched off. Against the same model with the read-out on, this says how much the trained
    network *uses* the memory (a causal test; alpha's size alone does not say it, since the layers
    after it can scale its output)."""
    memories = [m for m in model.modules() if isinstance(m, AttentionMemory)]
    saved = [m.alpha.detach().clone() for m in memories]
    try:
        with torch.no_grad():
            for m in memories:
                m.alpha.zero_()
        yield len(memories)
    finally:
        with torch.no_grad():
            for m, a in zip(memories, saved):
                m.alpha.copy_(a)
