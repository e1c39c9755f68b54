"""PPM memory (paper §3.6) and the memory baselines of Tables 2-5.

``build_memory(cfg.model.memory, context_dim=..., value_dim=...)`` is the only place that reads
the memory config; it returns a :class:`MemoryReadout` (see ``base.py`` for the call sequence).

Policies (``memory.policy``), each a :class:`FrameSelector` behind one shared read-out:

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
"""

from __future__ import annotations

from typing import Any

from .bank import FrameBank, LatestSelector, MemFlowSelector, RMemSelector, XMemSelector
from .base import FrameSelector, MemoryKeys, MemoryReadout, MemoryState, Selection
from .play import WEIGHT_MODES, LearnedTemporalPE, SinusoidTemporalPE
from .policies import FullSelector, PPMSelector, RandomSelector
from .qam import REDUNDANCIES, SIMILARITIES, official_softmax_scale
from .readout import QK_INITS, READOUT_DTYPES, V_INITS, AttentionMemory, NoMemory, attend, init_qk, init_v

POLICIES = ("none", "full", "memflow", "latest", "random", "xmem", "rmem", "ppm")
PE_KINDS = ("learned", "sinusoid")
SOFTMAX_SCALES = ("sqrt", "official")


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"memory.{name} must be one of {choices}, got {value!r}")
    return value


def build_selector(cfg: Any) -> FrameSelector:
    """The frame selector of ``cfg.policy`` (any policy but ``none``)."""
    policy = _choice("policy", cfg.policy, POLICIES)
    if cfg.k < 1:
        raise ValueError(f"memory.k must be >= 1, got {cfg.k}")
    if policy == "ppm":
        return PPMSelector(
            cfg.k,
            pick=cfg.pick,
            use_confidence=cfg.use_confidence,
            use_similarity=cfg.use_similarity,
            use_redundancy=cfg.use_redundancy,
            similarity=_choice("similarity", cfg.similarity, SIMILARITIES),
            redundancy=_choice("redundancy", cfg.redundancy, REDUNDANCIES),
            pool=cfg.pool_size,
        )
    if policy == "full":
        return FullSelector()
    if policy == "random":
        return RandomSelector(cfg.k, seed=cfg.seed)
    if policy == "latest":
        return LatestSelector(cfg.k)
    if policy == "memflow":
        return MemFlowSelector()
    if policy == "xmem":
        return XMemSelector(cfg.k)
    if policy == "rmem":
        return RMemSelector(cfg.k, ema=cfg.usage_ema, ucb_c=cfg.ucb_c, ucb_offset=cfg.ucb_offset)
    raise ValueError(f"memory.policy {policy!r} has no selector")  # pragma: no cover


def build_memory(cfg: Any, *, context_dim: int, value_dim: int, with_values: bool = True) -> MemoryReadout:
    """Build the memory of one scale from the ``model.memory`` config node.

    Args:
        cfg: a :class:`ppmstereo.config.MemoryConfig` or its DictConfig node.
        context_dim: channels of ``inp`` (queries/keys are projected from it).
        value_dim: channels of F_cost (values and output).
        with_values: ``policy: none`` only: keep the value projection (for a confidence head).
    """
    policy = _choice("policy", cfg.policy, POLICIES)
    if policy == "none":
        return NoMemory(context_dim, value_dim, with_values=with_values, v_init=_choice("v_init", cfg.v_init, V_INITS))
    selector = build_selector(cfg)
    pe = None
    if cfg.play and cfg.use_pe:
        kind = _choice("pe", cfg.pe, PE_KINDS)
        pe = (LearnedTemporalPE(cfg.pe_frames, cfg.qk_dim, cfg.pe_init_std) if kind == "learned"
              else SinusoidTemporalPE(cfg.qk_dim))
    weight_mode = None
    if cfg.play and cfg.use_weights:
        weight_mode = _choice("weights", cfg.weights, WEIGHT_MODES)
    scale_kind = _choice("softmax_scale", cfg.softmax_scale, SOFTMAX_SCALES)
    scale = None if scale_kind == "sqrt" else official_softmax_scale(cfg.qk_dim)
    return AttentionMemory(
        context_dim=context_dim,
        value_dim=value_dim,
        qk_dim=cfg.qk_dim,
        selector=selector,
        pe=pe,
        weight_mode=weight_mode,
        softmax_scale=scale,
        qk_init=_choice("qk_init", cfg.qk_init, QK_INITS),
        qk_init_gain=cfg.qk_init_gain,
        v_init=_choice("v_init", cfg.v_init, V_INITS),
        readout_dtype=_choice("readout_dtype", cfg.readout_dtype, READOUT_DTYPES),
    )


__all__ = [
    "POLICIES",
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
    "PPMSelector",
    "RMemSelector",
    "RandomSelector",
    "Selection",
    "SinusoidTemporalPE",
    "XMemSelector",
    "attend",
    "build_memory",
    "init_qk",
    "init_v",
    "build_selector",
]
