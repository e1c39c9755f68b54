"""What the memory does: diagnostics of the read-out, off unless a state asks for them.

    F_agg = F_cost + alpha * softmax(q k'^T / sqrt(D)) v'

For one read-out, :func:`readout_stats` records

* ``alpha``: the read-out gain;
* ``entropy``: the entropy of the attention rows divided by ``log(#keys)`` (1 = uniform over
  every key position of the picked frames, the state at which the read-out is a per-channel mean
  of ``v``; 0 = one key). ``scaled_dot_product_attention`` returns no weights, so the rows are
  computed exactly, with an explicit softmax, for a fixed, evenly spaced subsample of at most
  ``queries`` query positions per frame (:func:`probe_positions`). Cheap: ``queries x K*h*w``
  logits per frame instead of ``h*w x K*h*w``;
* ``logit_std``: the standard deviation of those rows' logits over their keys;
* ``share``: ``||alpha * out_t|| / ||F_cost_t||`` per frame (Frobenius norms over C, h, w): how
  much of the GRU's memory input the read-out actually changes;
* ``picked``: the frames each query frame read (``-1`` = empty slot), and ``mass``: the attention
  mass each read slot received, averaged over the probed queries (rows sum to 1);
* ``confidence``: the mean confidence u of each frame at this read-out (PPM's QAM reads it).

A :class:`~ppmstereo.memory.MemoryState` carries them in its optional ``stats`` list (one
:class:`ReadoutStats` per read-out, like ``trace``); ``state.stats is None`` (the default) costs
nothing. :func:`summarize_states` turns the per-scale states of one forward pass into scalars for
logging, :func:`stats_record` into a JSON-able record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import torch
from torch import Tensor

#: default number of probed query positions per frame
PROBE_QUERIES = 256


@dataclass
class ReadoutStats:
    """Diagnostics of one read-out (all tensors detached, on the state's device).

    Attributes:
        alpha: () the read-out gain.
        entropy: (B, T) mean normalised attention entropy of the probed queries of each frame.
        logit_std: (B, T) mean standard deviation of the probed rows' logits.
        share: (B, T) ``||alpha * out_t|| / ||F_cost_t||``.
        picked: (B, T, K) long, frames read by each query frame, -1 for an empty slot.
        mass: (B, T, K) attention mass per read slot (0 on empty slots), rows sum to 1.
        confidence: (B, T) mean confidence u per frame, or None (a network without confidence head).
    """

    alpha: Tensor
    entropy: Tensor
    logit_std: Tensor
    share: Tensor
    picked: Tensor
    mass: Tensor
    confidence: Optional[Tensor] = None


def probe_positions(positions: int, queries: int = PROBE_QUERIES, device: Optional[torch.device] = None) -> Tensor:
    """``min(queries, positions)`` distinct, evenly spaced indices in ``[0, positions)`` (fixed)."""
    if positions < 1 or queries < 1:
        raise ValueError(f"need positions >= 1 and queries >= 1, got {positions}, {queries}")
    n = min(queries, positions)
    return torch.div(torch.arange(n, device=device) * positions, n, rounding_mode="floor")


@torch.no_grad()
def attention_probe(
    q: Tensor,
    k: Tensor,
    *,
    valid: Optional[Tensor] = None,
    scale: Optional[float] = None,
    queries: int = PROBE_QUERIES,
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact attention rows of a subsample of the queries of :func:`ppmstereo.memory.attend`.

    Args:
        q: (N, L, D) queries; k: (N, K, S, D) keys of K slots with S positions each.
        valid: (N, K) bool or None (as ``attend``); scale: None = 1/sqrt(D).
        queries: at most this many query positions per sequence (:func:`probe_positions`).
    Returns:
        entropy (N,) mean over the probed rows of entropy / log(#valid keys) (0 when one key),
        logit_std (N,) mean std of a row's logits over its valid keys,
        mass (N, K) mean attention mass per slot.
    """
    n, kk, s, d = k.shape
    ok = torch.ones(n, kk, dtype=torch.bool, device=q.device) if valid is None else valid.bool()
    pos = probe_positions(q.shape[1], queries, q.device)
    # Chunks of sequences bound the (chunk, P, K*S) logits to ~16 M entries (large frames).
    step = max(1, _MAX_LOGITS // max(1, len(pos) * kk * s))
    parts = [
        _probe_rows(q[i : i + step, pos], k[i : i + step], ok[i : i + step], d ** -0.5 if scale is None else scale)
        for i in range(0, n, step)
    ]
    return tuple(torch.cat(x) for x in zip(*parts))  # type: ignore[return-value]


_MAX_LOGITS = 1 << 24


def _probe_rows(qs: Tensor, k: Tensor, ok: Tensor, scale: float) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`attention_probe` for probed queries ``qs`` (n, P, D), keys (n, K, S, D), ok (n, K)."""
    n, kk, s, d = k.shape
    logits = torch.einsum("nld,nsd->nls", qs.float(), k.reshape(n, kk * s, d).float()) * scale  # (n, P, K*S)
    key_ok = ok.repeat_interleave(s, dim=1)[:, None, :]  # (n, 1, K*S)
    n_keys = key_ok.sum(-1).float()  # (N, 1)
    masked = logits.masked_fill(~key_ok, float("-inf"))
    logp = torch.log_softmax(masked, dim=-1)
    p = logp.exp()
    ent = -(p * logp.masked_fill(~key_ok, 0.0)).sum(-1)  # (N, P)
    norm = torch.log(n_keys).clamp_min(1e-12)
    ent = torch.where(n_keys > 1, ent / norm, torch.zeros_like(ent))
    zeroed = logits.masked_fill(~key_ok, 0.0)
    mean = zeroed.sum(-1, keepdim=True) / n_keys[..., None]
    var = ((zeroed - mean) ** 2 * key_ok).sum(-1) / n_keys
    mass = p.reshape(n, -1, kk, s).sum(-1).mean(1)  # (N, K)
    return ent.mean(1), var.sqrt().mean(1), mass


@torch.no_grad()
def readout_share(alpha: Tensor, out: Tensor, f_cost: Tensor) -> Tensor:
    """(B, T) ``||alpha * out_t|| / ||F_cost_t||`` for (B, T, C, h, w) ``out`` and ``f_cost``."""
    num = (alpha.detach().float() * out.detach().float()).flatten(2).norm(dim=-1)
    den = f_cost.detach().float().flatten(2).norm(dim=-1).clamp_min(1e-12)
    return num / den


# --------------------------------------------------------------------------------------------
# Summaries
# --------------------------------------------------------------------------------------------


def pick_offsets(picked: Tensor) -> Tensor:
    """Signed offsets ``m - t`` of every valid pick of a (B, T, K) ``picked`` (flat, long)."""
    t = torch.arange(picked.shape[1], device=picked.device)[None, :, None]
    return (picked - t)[picked >= 0]


def summarize_stats(stats: Sequence[ReadoutStats]) -> dict[str, float]:
    """Scalars of one scale's read-outs, averaged over them (the last read-out's ``alpha``).

    Keys: ``alpha``, ``entropy``, ``logit_std``, ``share``, ``self_mass`` (attention mass on the
    query's own frame), ``pick_distance`` (mean ``|m - t|`` of the picked frames), ``self_pick``
    (fraction of query frames that read their own frame).
    """
    if not stats:
        return {}
    out = {
        "alpha": float(stats[-1].alpha),
        "entropy": float(torch.stack([s.entropy.float().mean() for s in stats]).mean()),
        "logit_std": float(torch.stack([s.logit_std.float().mean() for s in stats]).mean()),
        "share": float(torch.stack([s.share.float().mean() for s in stats]).mean()),
    }
    self_mass, distance, self_pick = [], [], []
    for s in stats:
        t = torch.arange(s.picked.shape[1], device=s.picked.device)[None, :, None]
        is_self = s.picked == t
        self_mass.append((s.mass * is_self).sum(-1).float().mean())
        self_pick.append(is_self.any(-1).float().mean())
        offsets = pick_offsets(s.picked)
        if offsets.numel():
            distance.append(offsets.abs().float().mean())
    out["self_mass"] = float(torch.stack(self_mass).mean())
    out["self_pick"] = float(torch.stack(self_pick).mean())
    if distance:
        out["pick_distance"] = float(torch.stack(distance).mean())
    return out


def summarize_states(states: Sequence[Any], names: Sequence[str]) -> dict[str, dict[str, float]]:
    """``{scale name: summarize_stats(state.stats)}`` for the states that carry statistics."""
    out = {}
    for name, state in zip(names, states):
        stats = getattr(state, "stats", None)
        if stats:
            out[name] = summarize_stats(stats)
    return out


def flat_scalars(summary: dict[str, dict[str, float]], prefix: str = "memory") -> dict[str, float]:
    """``{"memory/1_16/alpha": ..., ...}`` from :func:`summarize_states` (TensorBoard tags)."""
    return {
        f"{prefix}/{name.replace('/', '_')}/{key}": value
        for name, values in summary.items()
        for key, value in values.items()
    }


def stats_record(stats: Sequence[ReadoutStats], batch: int = 0) -> dict[str, Any]:
    """One scale's read-outs of batch element ``batch`` as lists (JSON; inspect_memory.py).

    Returns ``alpha``, ``entropy``, ``share``: one value per read-out (mean over frames), and
    ``picked`` / ``mass``: one (T, K) nested list per read-out; ``confidence``: one (T,) list per
    read-out (when the network has a confidence head).
    """
    out = {
        "alpha": [float(s.alpha) for s in stats],
        "entropy": [float(s.entropy[batch].float().mean()) for s in stats],
        "share": [float(s.share[batch].float().mean()) for s in stats],
        "picked": [s.picked[batch].tolist() for s in stats],
        "mass": [[[round(float(x), 6) for x in row] for row in s.mass[batch].tolist()] for s in stats],
    }
    if stats and all(s.confidence is not None for s in stats):
        out["confidence"] = [[round(float(x), 6) for x in s.confidence[batch].tolist()] for s in stats]
    return out


def mean_summaries(summaries: Sequence[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Key-wise mean of several :func:`summarize_states` results (e.g. over windows, sequences)."""
    acc: dict[str, dict[str, list[float]]] = {}
    for summary in summaries:
        for name, values in summary.items():
            for key, value in values.items():
                if value is not None and math.isfinite(value):
                    acc.setdefault(name, {}).setdefault(key, []).append(value)
    return {name: {k: sum(v) / len(v) for k, v in values.items()} for name, values in acc.items()}


__all__ = [
    "PROBE_QUERIES",
    "ReadoutStats",
    "attention_probe",
    "flat_scalars",
    "mean_summaries",
    "pick_offsets",
    "probe_positions",
    "readout_share",
    "stats_record",
    "summarize_states",
    "summarize_stats",
]
