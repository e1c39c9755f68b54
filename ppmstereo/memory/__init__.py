"""PPM memory (paper §3.6) and the memory baselines of Tables 2-5.

``build_memory(cfg.model.memory, context_dim=..., value_dim=...)`` is the only place that reads
the memory config; it returns a :class:`MemoryReadout` (see ``base.py`` for the call sequence).

Policies (``memory.policy``): each a :class:`FrameSelector` registered with
an entry of the catalog (``ppmstereo/spec/builtins.py`` lists the built-ins by dotted path, with their
options dataclasses, read from ``model.memory.options.<policy>``; ``@register_policy`` adds one from
a plug-in file), behind one shared read-out:

=========  ===============================================================  ============
policy     frames read by query frame t                                     file
=========  ===============================================================  ============
none       no read-out: F_agg = F_cost                                      readout.py
full       all T frames                                                     policies.py
random     K frames drawn at random (seeded)                                policies.py
ppm        the K frames with the highest QAM score (ours)                   policies.py
latest     the K most recent frames up to t (FIFO bank)                     bank.py
memflow    frame t and the previous frame (FIFO of one past frame)          bank.py
xmem       bank of K frames, least-used evicted, first/newest protected     bank.py
rmem       bank of K frames, first kept, oldest (train) / UCB (test) evict  bank.py
=========  ===============================================================  ============

A policy of your own: docs/architecture.md.
"""

from __future__ import annotations

from typing import Any

from .bank import FrameBank, LatestSelector, MemFlowSelector, RMemOptions, RMemSelector, XMemSelector
from .base import FrameSelector, MemoryKeys, MemoryReadout, MemoryState, Selection
from .play import LearnedTemporalPE, SinusoidTemporalPE
from .policies import FullSelector, PPMOptions, PPMSelector, RandomOptions, RandomSelector
from .registry import policy_entries, policy_entry, policy_names, policy_options, register_policy, selector_class
from .qam import official_softmax_scale
from .readout import (
    QK_INITS, READOUT_DTYPES, V_INITS, AttentionMemory, NoMemory, attend, init_qk, init_v, readout_knocked_out,
)


def build_selector(cfg: Any) -> FrameSelector:
    """The frame selector of ``cfg.policy`` (any policy but ``none``); ``cfg`` is a checked
    ``model.memory`` node (:func:`ppmstereo.config.load_config` checked it)."""
    return _selector(cfg)


def _selector(cfg: Any) -> FrameSelector:
    if cfg.k < 1:
        raise ValueError(f"memory.k must be >= 1, got {cfg.k}")
    selector = selector_class(cfg.policy)
    if selector is None:
        raise ValueError(f"memory.policy {cfg.policy!r} has no selector")
    return selector.from_config(cfg, policy_options(cfg))


def build_memory(cfg: Any, *, context_dim: int, value_dim: int, with_values: bool = True) -> MemoryReadout:
    """Build the memory of one scale from the ``model.memory`` config node.

    Args:
        cfg: a :class:`ppmstereo.config.MemoryConfig` or its DictConfig node.
        context_dim: channels of ``inp`` (queries/keys are projected from it).
        value_dim: channels of F_cost (values and output).
        with_values: ``policy: none`` only: keep the value projection (for a confidence head).
    """
    if cfg.policy == "none":
        return NoMemory(context_dim, value_dim, with_values=with_values, v_init=cfg.v_init)
    selector = _selector(cfg)
    pe = None  # play's temporal position encoding P (paper §3.6), off with play or pe: none
    if cfg.play and cfg.pe == "learned":
        pe = LearnedTemporalPE(cfg.pe_frames, cfg.qk_dim, cfg.pe_init_std)
    elif cfg.play and cfg.pe == "sinusoid":
        pe = SinusoidTemporalPE(cfg.qk_dim)
    weight_mode = cfg.weights if cfg.play and cfg.weights != "none" else None
    scale = None if cfg.softmax_scale == "sqrt" else official_softmax_scale(cfg.qk_dim)
    return AttentionMemory(
        context_dim=context_dim,
        value_dim=value_dim,
        qk_dim=cfg.qk_dim,
        selector=selector,
        pe=pe,
        weight_mode=weight_mode,
        softmax_scale=scale,
        qk_init=cfg.qk_init,
        qk_init_gain=cfg.qk_init_gain,
        v_init=cfg.v_init,
        alpha_init=cfg.alpha_init,
        readout_dtype=cfg.readout_dtype,
    )


__all__ = [
    "AttentionMemory",
    "FrameBank",
    "FrameSelector",
    "FullSelector",
    "LatestSelector",
    "LearnedTemporalPE",
    "MemFlowSelector",
    "MemoryKeys",
    "MemoryReadout",
    "MemoryState",
    "NoMemory",
    "PPMOptions",
    "PPMSelector",
    "RMemOptions",
    "RMemSelector",
    "RandomOptions",
    "RandomSelector",
    "Selection",
    "SinusoidTemporalPE",
    "XMemSelector",
    "attend",
    "build_memory",
    "init_qk",
    "init_v",
    "build_selector",
    "policy_entries",
    "policy_entry",
    "policy_names",
    "policy_options",
    "readout_knocked_out",
    "register_policy",
    "selector_class",
]
