"""PPMStereo / DynamicStereo: the coarse-to-fine iterative cascade, as released (paper Fig. 2).

    images -> feature encoder (1/4) -> pyramid: 1/16 (avg-pool x4 + SST), 1/8, 1/4
              [PPMStereo_VDA, model.encoder.kind=vda_fpn: the encoder decodes 1/16, 1/8, 1/4 itself
               from a CNN and frozen Video Depth Anything taps; the SST at 1/16 only]
           -> context (net, inp) per scale: the left feature split [averaged with an extra encoder]
    for scale in 1/16 (N/2 iters), 1/8 (N/2), 1/4 (N):
        correlation pyramid; memory queries/keys from inp
        each iteration: F_cost, m = motion(corr(flow), flow, m); v = to_v(F_cost); u = conf([net, v])
                        F_agg = PPM(F_cost, v, u); net = GRU(net, [inp, F_cost, F_agg])
                        flow += flow_head(net); full-size prediction by convex x4 (+ bilinear)
        hand-off: flow = -0.5 * down(convex_x4(flow)), net = (net_ctx + up(net)) / 2, m = up(m)

Internally the flow is the release's 2-channel (x, y) flow, and the correlation is looked up at
x + flow_x, i.e. disparity d = -flow_x. The hand-off's sign flip is the released networks' own
arithmetic (their weights were trained with it; DynamicStereo and PPMStereo alike), so their 1/8
stage starts from the mirror image of the 1/16 estimate and must learn to undo it: the presets of
the released sizes keep it (``model.handoff=released``). ``model.handoff=consistent`` hands on
+0.5 * down(...) instead, the coarse-to-fine of the paper's Fig. 2; the tiny preset trains with it
(a 100-step run reached a validation EPE of 2.71 px against 4.09 with the flip). Every prediction
is returned in the positive convention, ``d = -flow_x`` of the upsampled flow.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Optional

import torch
import torch.nn.functional as F
from torch.utils.checkpoint import checkpoint
from torch import Tensor, nn

from ppmstereo.correlation import Correlation1D
from ppmstereo.encoder import SSTBlock, encode_pair, split_context
from ppmstereo.memory import MemoryReadout, MemoryState, build_memory
from ppmstereo.memory.stats import PROBE_QUERIES
from ppmstereo.contract import DIVISOR
from ppmstereo.spec import catalog
from ppmstereo.update import (
    ConfidenceHead,
    ConvexMask,
    FlowHead3D,
    MotionEncoder,
    SeparableConvGRU3D,
    UpdateAttention,
    UpdateBlock,
    resize_flow,
)

SCALES = (16, 8, 4)  # working strides of the cascade, coarse to fine
SCALE_NAMES = ("1/16", "1/8", "1/4")
HANDOFF_SIGNS = {"released": -1.0, "consistent": 1.0}  # model.handoff -> factor on the handed flow


@dataclass
class PPMStereoOutput:
    """Model outputs.

    Attributes:
        disparity: (B, T, 1, H, W) final prediction, pixels, positive convention.
        confidence: (B, T, 1, H, W) the confidence map u of the final prediction, or None
            (a network without a confidence head).
        predictions: training mode: one (B, T, 1, H, W) per iteration of every scale, in order.
        confidences: training mode: the matching (B, T, 1, H, W) confidence maps u in (0, 1).
        stages: with ``return_stages``: scale name -> the last full-size prediction of that stage.
        trace: scale name -> list of (B, T, K) picked frame indices per iteration (when tracing).
        memory_states: the final :class:`MemoryState` of each scale (1/16, 1/8, 1/4).
    """

    disparity: Tensor
    confidence: Optional[Tensor] = None
    predictions: list[Tensor] = field(default_factory=list)
    confidences: list[Tensor] = field(default_factory=list)
    stages: dict[str, Tensor] = field(default_factory=dict)
    trace: Optional[dict[str, list[Tensor]]] = None
    memory_states: list[MemoryState] = field(default_factory=list)


@dataclass
class _ScaleCarry:
    """What one scale hands to the next: the x4-upsampled flow of its last iteration (N, 2, 4h, 4w)
    (the release's ``flow_out``), the hidden net (N, C, h, w) and the motion state."""

    flow: Tensor
    net: Tensor
    motion_state: Optional[Tensor]


def _upsample_like(x: Tensor, size: tuple[int, int]) -> Tensor:
    """Bilinear resize with aligned corners (the release's ``interp``), values unchanged."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


class PPMStereo(nn.Module):
    """The full network; all parts are injected (build them with :func:`build_ppmstereo`).

    Args:
        feature_encoder: shared left/right encoder at 1/4 (hidden + context channels), or one that
            decodes all three levels itself (``multi_level``: PPMStereo_VDA's VFM encoder).
        feature_pyramid: SST at 1/16 and the 1/8 fusion (:class:`DecodedPyramid`: the SST only).
        context_encoder: extra context encoder on the left view (raw maps [1/16, 1/8, 1/4]) averaged
            with the feature split, or None (DynamicStereo's plain split).
        correlation: 1-D correlation pyramid builder.
        update_blocks: one :class:`UpdateBlock` per scale (1/16, 1/8, 1/4).
        memories: one :class:`MemoryReadout` per scale.
        hidden_dim: channels of ``net`` (the rest of the split is ``inp``).
        train_iters, test_iters: default N in training / eval mode.
        handoff: ``released`` (the flow changes sign at each scale change) or ``consistent``.
    """

    def __init__(
        self,
        *,
        feature_encoder: nn.Module,
        feature_pyramid: nn.Module,
        context_encoder: Optional[nn.Module],
        correlation: Correlation1D,
        update_blocks: list[UpdateBlock],
        memories: list[MemoryReadout],
        hidden_dim: int,
        train_iters: int = 10,
        test_iters: int = 20,
        handoff: str = "released",
    ) -> None:
        super().__init__()
        if handoff not in HANDOFF_SIGNS:
            raise ValueError(f"model.handoff must be one of {tuple(HANDOFF_SIGNS)}, got {handoff!r}")
        if len(update_blocks) != len(SCALES) or len(memories) != len(SCALES):
            raise ValueError(f"need {len(SCALES)} update blocks and memories, got {len(update_blocks)}, {len(memories)}")
        self.feature_encoder = feature_encoder
        self.feature_pyramid = feature_pyramid
        self.context_encoder = context_encoder
        self.correlation = correlation
        self.update_blocks = nn.ModuleList(update_blocks)
        self.memories = nn.ModuleList(memories)
        self.hidden_dim = hidden_dim
        self.train_iters, self.test_iters = train_iters, test_iters
        self.handoff_sign = HANDOFF_SIGNS[handoff]
        # train.activation_checkpointing: recompute each refinement iteration in backward
        # (set by the trainer; a training-time memory saving that leaves the numbers unchanged)
        self.activation_checkpointing = False

    def init_memory_states(self, batch: int, frames: int, device: torch.device, *, trace: bool = False,
                           stats: bool = False, stats_queries: int = PROBE_QUERIES) -> list[MemoryState]:
        """Fresh memory states, one per scale (1/16, 1/8, 1/4): the one place they are made, for
        the forward pass and every caller that wants the picks (``trace``) or the read-out
        diagnostics (``stats``, :mod:`ppmstereo.memory.stats`; ``stats_queries`` probed positions
        per frame). Pass them as ``memory_states``; the output's ``memory_states`` carry what
        they recorded."""
        return [m.init_state(batch, frames, device, trace=trace, stats=stats, stats_queries=stats_queries)
                for m in self.memories]

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    def _check_inputs(self, left: Tensor, right: Tensor) -> None:
        if left.shape != right.shape:
            raise ValueError(f"left and right must have the same shape, got {tuple(left.shape)} and {tuple(right.shape)}")
        if left.dim() != 5 or left.shape[2] != 3:
            raise ValueError(f"expected videos of shape (B, T, 3, H, W), got {tuple(left.shape)}")
        h, w = left.shape[-2:]
        if h % DIVISOR or w % DIVISOR:
            raise ValueError(
                f"H and W must be divisible by {DIVISOR}, got H={h}, W={w}; pad the input "
                "(the inference wrapper in ppmstereo.evaluation does this)"
            )
        need = max(SCALES) * self.correlation.min_width  # the 1/16 pyramid is the narrowest
        if w < need:
            raise ValueError(
                f"W={w} is too narrow for the correlation pyramid: with model.corr.pool="
                f"{self.correlation.pool} and {self.correlation.levels} levels (the released pooling drops an "
                f"odd width's last column) the 1/16 features need W >= {need}; pad the input wider or set "
                f"model.corr.pool=ceil"
            )

    def forward(
        self,
        left: Tensor,
        right: Tensor,
        iters: Optional[int] = None,
        memory_states: Optional[list[MemoryState]] = None,
        return_trace: bool = False,
        return_stages: bool = False,
    ) -> PPMStereoOutput:
        """left, right: (B, T, 3, H, W) in [0, 255]. ``iters`` = N (default by mode).

        ``memory_states``: per-scale states to continue from (e.g. the previous window's).
        ``return_stages``: also upsample the last iteration of the 1/16 and 1/8 stages.
        """
        self._check_inputs(left, right)
        n_iters = iters if iters is not None else (self.train_iters if self.training else self.test_iters)
        if n_iters < 1:
            raise ValueError(f"iters must be >= 1, got {n_iters}")
        if memory_states is not None and len(memory_states) != len(SCALES):
            raise ValueError(f"memory_states needs one state per scale ({len(SCALES)}), got {len(memory_states)}")
        b, t, _, height, width = left.shape
        trace = return_trace
        l_img = (left.flatten(0, 1) / 255.0) * 2.0 - 1.0  # (B*T, 3, H, W) in [-1, 1], as released
        r_img = (right.flatten(0, 1) / 255.0) * 2.0 - 1.0

        if getattr(self.feature_encoder, "multi_level", False):  # vda_fpn: the encoder decodes all levels
            pyramid = self.feature_pyramid(self.feature_encoder(l_img, r_img, t), t)
        else:
            pyramid = self.feature_pyramid(*encode_pair(self.feature_encoder, l_img, r_img), t)
        extra = self.context_encoder(l_img) if self.context_encoder is not None else [None] * len(SCALES)
        steps = (n_iters // 2, n_iters // 2, n_iters)  # N/2 at 1/16, N/2 at 1/8, N at 1/4
        out = PPMStereoOutput(disparity=left.new_zeros(0), trace={} if trace else None)
        states = memory_states if memory_states is not None else self.init_memory_states(b, t, left.device, trace=trace)
        carry: Optional[_ScaleCarry] = None
        for i, name in enumerate(SCALE_NAMES):
            f_left, f_right = pyramid[i]
            net, inp = split_context(f_left, extra[i], self.hidden_dim)
            size = tuple(net.shape[2:])
            if carry is None:
                flow, motion_state = net.new_zeros(net.shape[0], 2, *size), None
            else:  # hand-off: flow = ∓scale * up(flow) (model.handoff), net averaged, state upsampled
                flow = self.handoff_sign * resize_flow(carry.flow, size)
                net = (net + _upsample_like(carry.net, size)) / 2.0
                motion_state = None if carry.motion_state is None else _upsample_like(carry.motion_state, size)
            state = states[i]
            if trace and state.trace is None:
                state = replace(state, trace=[])
            seen = len(state.trace) if state.trace is not None else 0
            emits = i == len(SCALES) - 1 or return_stages
            scale = self._run_scale(
                i, self.correlation.build(f_left, f_right), _ScaleCarry(flow, net, motion_state), inp, state,
                steps[i], t, (height, width), emits,
            )
            carry, state = scale.carry, scale.state
            if self.training:  # every iteration is supervised
                out.predictions += scale.predictions
                out.confidences += scale.confidences
            if scale.disparity is not None:
                out.stages[name] = scale.disparity
                out.disparity, out.confidence = scale.disparity, scale.confidence
            out.memory_states.append(state)
            if out.trace is not None and state.trace is not None:
                out.trace[name] = state.trace[seen:]
        return out

    def _run_scale(self, i: int, corr_volume: Any, carry: _ScaleCarry, inp: Tensor, state: MemoryState,
                   steps: int, frames: int, full_size: tuple[int, int], emits: bool) -> "_ScaleResult":
        """The refinement iterations of one scale (Algorithm 1).

        Training mode upsamples every iteration (each is supervised); eval mode only the last
        iteration of each scale (the hand-off reads it; the convex step of the others is skipped).
        """
        block, memory = self.update_blocks[i], self.memories[i]
        flow, net = carry.flow, carry.net
        keys, static, motion_state = block.prepare(inp, frames, memory, carry.motion_state)
        h, w = flow.shape[-2:]
        fine = resize_flow(flow, (4 * h, 4 * w))  # what a scale with no iterations (N = 1) hands on
        result = _ScaleResult()
        scale = _ScaleInputs(block, corr_volume, inp, keys, static, memory, frames, full_size)
        recompute = self.activation_checkpointing and self.training and torch.is_grad_enabled()
        for n in range(steps):
            last = n == steps - 1
            upsampled = self.training or last
            flow = flow.detach()  # RAFT: no gradient through the lookup position
            now = _IterationState(flow, net, motion_state, state)
            args = (scale, now, upsampled, self.training or emits)
            if recompute:  # the iteration's activations are recomputed in backward, not kept
                it, flow, up, disp = checkpoint(self._iteration, *args, use_reentrant=False)
            else:
                it, flow, up, disp = self._iteration(*args)
            net, motion_state, state = it.net, it.motion_state, it.memory_state
            if not upsampled:
                continue
            fine = up  # the last iteration's x4 flow is also what the release hands to the next scale
            if disp is not None:
                result.add(disp, it.confidence, full_size, frames, last)
        result.carry, result.state = _ScaleCarry(fine, net, motion_state), state
        return result

    @staticmethod
    def _iteration(scale: "_ScaleInputs", now: "_IterationState", upsampled: bool,
                   full: bool) -> tuple[Any, Tensor, Any, Any]:
        """One refinement iteration: the update step, the new flow, its x4 upsampling (when
        ``upsampled``) and the full-size disparity (when ``full``).

        A function of its inputs alone, with no side effect: the memory state it returns is a new
        object (its trace and diagnostics new lists), so when activation checkpointing runs it
        again in backward the recomputed records are discarded and each is kept once.
        """
        block = scale.block
        it = block.step(net=now.net, inp=scale.inp, flow=now.flow, corr_volume=scale.corr_volume,
                        motion_state=now.motion_state, memory=scale.memory, keys=scale.keys,
                        memory_state=now.memory_state, frames=scale.frames, static=scale.static,
                        with_mask=upsampled)
        flow = now.flow + it.delta
        if not upsampled:
            return it, flow, None, None
        fine = block.mask.upsample(flow, it.mask, scale.frames)
        return it, flow, fine, (-resize_flow(fine, scale.full_size)[:, :1] if full else None)


@dataclass(frozen=True)
class _ScaleInputs:
    """What every refinement iteration of one scale reads and none changes: the scale's update
    block and memory, its correlation volume, the context ``inp`` (N, C, h, w), the memory's keys
    and the step's static parts (``UpdateBlock.prepare``), T and the full (H, W)."""

    block: UpdateBlock
    corr_volume: Any
    inp: Tensor
    keys: Any
    static: Any
    memory: MemoryReadout
    frames: int
    full_size: tuple[int, int]


@dataclass
class _IterationState:
    """What one iteration hands to the next: the flow (N, 2, h, w), the hidden ``net`` (N, C, h, w),
    the motion state and the memory state."""

    flow: Tensor
    net: Tensor
    motion_state: Optional[Tensor]
    memory_state: MemoryState


@dataclass
class _ScaleResult:
    """What one scale's iterations produce: full-size predictions (every iteration in training,
    the last one in eval), the last prediction and confidence, the hand-off and the memory state."""

    predictions: list[Tensor] = field(default_factory=list)  # (B, T, 1, H, W) each
    confidences: list[Tensor] = field(default_factory=list)
    disparity: Optional[Tensor] = None
    confidence: Optional[Tensor] = None
    carry: Optional[_ScaleCarry] = None
    state: Optional[MemoryState] = None

    def add(self, disp: Tensor, u: Optional[Tensor], size: tuple[int, int], frames: int, last: bool) -> None:
        """Record one full-size disparity (B*T, 1, H, W) and its confidence u at working size."""
        conf = None if u is None else F.interpolate(u, size=size, mode="bilinear", align_corners=False)
        disp_v = disp.unflatten(0, (-1, frames))
        conf_v = None if conf is None else conf.unflatten(0, (-1, frames))
        self.predictions.append(disp_v)
        if conf_v is not None:
            self.confidences.append(conf_v)
        if last:
            self.disparity, self.confidence = disp_v, conf_v


def _build_context(cfg: Any, channels: int) -> Optional[nn.Module]:
    """The extra context encoder of ``model.context.kind`` (a catalog entry), or None (``split``)."""
    factory = catalog.load("context", cfg.kind)
    return None if factory is None else factory(cfg, channels)


def _build_update_block(upd: Any, *, corr_channels: int, hidden_dim: int, context_dim: int,
                        coarsest: bool) -> UpdateBlock:
    motion = MotionEncoder(
        corr_channels, corr_dims=list(upd.corr_dims), flow_dims=list(upd.flow_dims), out_channels=upd.motion_dim,
        state_dim=upd.motion_state_dim, context_dim=context_dim, corr_mixer=upd.corr_mixer,
        initialises_state=coarsest,
    )
    gru_input = context_dim + motion.out_channels * (2 if upd.memory_input else 1)  # [inp, F_cost(, F_agg)]
    return UpdateBlock(
        motion=motion,
        gru=SeparableConvGRU3D(hidden_dim, gru_input, list(upd.gru_horizontal), upd.gru_kernel_v, upd.gru_kernel_t),
        flow_head=FlowHead3D(hidden_dim, upd.head_hidden, upd.head_kernel_t),
        mask=ConvexMask(hidden_dim, upd.mask_hidden, factor=4, kind=upd.upsample),
        conf_head=ConfidenceHead(hidden_dim, motion.out_channels, upd.conf_hidden) if upd.confidence else None,
        attention=(UpdateAttention(gru_input, upd.attention_heads, upd.attention_time)
                   if upd.attention_1_16 and coarsest else None),
        memory_input=upd.memory_input,
    )


def _build_memory_apart(mcfg: Any, scale: int, **kwargs: Any) -> MemoryReadout:
    """One scale's memory, initialised from its own generator (seeded from ``torch.initial_seed()``
    and the scale), so that the global stream every other module draws from is the same whatever
    the policy: for one seed, ``none`` and every memory share all their non-memory initial weights
    (a fair pairing in seeded ablations)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed((torch.initial_seed() * 1_000_003 + 7_919 * (scale + 1)) % (2**63 - 1))
        return build_memory(mcfg, **kwargs)


def build_ppmstereo(cfg: Any) -> PPMStereo:
    """``model.network=ppmstereo`` (a catalog entry): :class:`PPMStereo` from the ``model`` section
    of a checked config; ``ppmstereo.networks.build_model`` calls it."""
    enc, upd = cfg.encoder, cfg["update"]  # attribute access would hit DictConfig.update
    if enc.feature_dim != cfg.hidden_dim + cfg.context_dim:
        raise ValueError(
            f"model.encoder.feature_dim ({enc.feature_dim}) must equal hidden_dim + context_dim "
            f"({cfg.hidden_dim} + {cfg.context_dim}): the features are split into net and inp"
        )
    if cfg.memory.policy != "none" and not upd.memory_input:
        raise ValueError(f"model.memory.policy={cfg.memory.policy!r} needs model.update.memory_input=true")
    fnet, pyramid_cls = catalog.load("encoder", enc.kind)(enc)  # the encoder and the pyramid it feeds
    sst = SSTBlock(fnet.out_channels, enc.sst_depth, enc.sst_heads, enc.time_embed_frames, enc.sst_temporal)
    corr = Correlation1D(cfg.corr.levels, cfg.corr.radius, cfg.corr.impl, cfg.corr.pool)
    memories, blocks = [], []
    for i in range(len(SCALES)):  # separate weights per scale (the release's different_update_blocks)
        memories.append(_build_memory_apart(cfg.memory, i, context_dim=cfg.context_dim, value_dim=upd.motion_dim,
                                            with_values=upd.confidence))
        blocks.append(_build_update_block(
            upd, corr_channels=corr.out_channels, hidden_dim=cfg.hidden_dim, context_dim=cfg.context_dim,
            coarsest=i == 0,
        ))
    return PPMStereo(
        feature_encoder=fnet,
        feature_pyramid=pyramid_cls(sst),
        context_encoder=_build_context(cfg.context, enc.feature_dim),
        correlation=corr,
        update_blocks=blocks,
        memories=memories,
        hidden_dim=cfg.hidden_dim,
        train_iters=cfg.train_iters,
        test_iters=cfg.test_iters,
        handoff=cfg.handoff,
    )


__all__ = ["HANDOFF_SIGNS", "SCALES", "SCALE_NAMES", "PPMStereo", "PPMStereoOutput", "build_ppmstereo"]
