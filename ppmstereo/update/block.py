"""The update block of one scale (paper §3.4, as released): motion encoder, [attention,] GRU, heads.

One refinement iteration, :meth:`UpdateBlock.step`, in the release's order (``forward_update_block``):

    F_cost, m = motion(corr(flow), flow, m)        # m: recurrent motion state (PPMStereo)
    v = to_v(F_cost); u = conf([net, v])            # memory values, confidence (PPMStereo)
    F_agg = PPM(F_cost, v, u)                        # the memory read-out (paper §3.5)
    x = [inp, F_cost(, F_agg)]; x = attn(x) at 1/16
    net = GRU(net, x); Δflow = flow_head(net); mask = convex_mask(net) (only where it is upsampled)

The memory's weights live in ``ppmstereo.memory`` (the model holds one per scale beside this
block, so that the released parameter names stay); the step is handed it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional

import torch
from torch import Tensor, nn

from ppmstereo.update.attention import UpdateAttention
from ppmstereo.update.gru import SeparableConvGRU3D
from ppmstereo.update.heads import ConfidenceHead, ConvexMask, FlowHead3D
from ppmstereo.update.motion import MotionEncoder
from ppmstereo.update.video import from_video, to_video

if TYPE_CHECKING:
    from ppmstereo.memory import MemoryKeys, MemoryReadout, MemoryState


@dataclass
class Iteration:
    """What one refinement iteration computes (as RAFT-Stereo's update block returns net, mask, Δflow).

    Attributes:
        net: (B*T, hidden, h, w) the updated hidden state.
        delta: (B*T, 2, h, w) Δflow.
        mask: (B, taps f², T, h, w) convex-upsampling weights, or None when not asked for.
        motion_state: the recurrent motion state m after the step (None for DynamicStereo).
        confidence: (B*T, 1, h, w) u from the hidden state *before* the update (paper §3.6), or None.
        memory_state: the memory's state after its read-out.
    """

    net: Tensor
    delta: Tensor
    mask: Optional[Tensor]
    motion_state: Optional[Tensor]
    confidence: Optional[Tensor]
    memory_state: "MemoryState"


class UpdateBlock(nn.Module):
    """Per-scale update modules.

    Args:
        motion: the motion encoder.
        gru: the 3-D separable ConvGRU; its input is ``[inp, F_cost]`` plus ``F_agg`` when
            ``memory_input``.
        flow_head: Δflow from the hidden state.
        mask: convex-upsampling weights.
        conf_head: confidence head (PPMStereo), or None (DynamicStereo).
        attention: attention on the GRU input (the release uses it at 1/16 only), or None.
        memory_input: the GRU reads the memory output F_agg (PPMStereo) next to F_cost.
    """

    def __init__(
        self,
        *,
        motion: MotionEncoder,
        gru: SeparableConvGRU3D,
        flow_head: FlowHead3D,
        mask: ConvexMask,
        conf_head: Optional[ConfidenceHead] = None,
        attention: Optional[UpdateAttention] = None,
        memory_input: bool = True,
    ) -> None:
        super().__init__()
        self.motion = motion
        self.gru = gru
        self.flow_head = flow_head
        self.mask = mask
        self.conf_head = conf_head
        self.attention = attention
        self.memory_input = memory_input

    def prepare(self, inp: Tensor, frames: int, memory: "MemoryReadout", motion_state: Optional[Tensor]
                ) -> tuple[Optional["MemoryKeys"], Optional[list], Optional[Tensor]]:
        """Once per scale, before its iterations: the memory's queries/keys from ``inp`` (paper
        §3.5: from the context features), ``inp``'s share of the GRU gates (:meth:`static_context`)
        and, at the first scale, the motion state initialised from ``inp``.

        Args:
            inp: (B*T, context, h, w); motion_state: the one handed from the coarser scale, or None.
        """
        keys = memory.prepare(inp.unflatten(0, (-1, frames))) if self.memory_input else None
        if motion_state is None and self.motion.state_init is not None:
            motion_state = self.motion.state_init(inp)
        return keys, self.static_context(inp, frames), motion_state

    def static_context(self, inp: Tensor, frames: int) -> Optional[list]:
        """The GRU gates' share of ``inp``, computed once per scale (None when the GRU input is
        transformed by attention first, so that ``inp`` is not a separable part of it)."""
        if self.attention is not None:
            return None
        return self.gru.static_share(to_video(inp, frames))

    def step(
        self, *, net: Tensor, inp: Tensor, flow: Tensor, corr_volume: Any, motion_state: Optional[Tensor],
        memory: "MemoryReadout", keys: Optional["MemoryKeys"], memory_state: "MemoryState", frames: int,
        static: Optional[list] = None, with_mask: bool = True,
    ) -> Iteration:
        """One refinement iteration (the module docstring's order).

        Args:
            net: (B*T, hidden, h, w); inp: (B*T, context, h, w); flow: (B*T, 2, h, w), already
                detached by the caller (RAFT: no gradient through the lookup position).
            corr_volume: this scale's correlation pyramid (``lookup(disparity)``); the disparity
                is ``-flow_x``.
            motion_state: m before the step (None for DynamicStereo).
            memory, keys, memory_state: this scale's memory, its keys (``memory.prepare``) and state.
            static: :meth:`static_context` of this scale's ``inp``, or None.
            with_mask: also compute the convex-upsampling weights (only the iterations that are
                upsampled need them).
        """
        def video(x: Tensor) -> Tensor:  # (B*T, C, h, w) -> (B, T, C, h, w), a view
            return x.unflatten(0, (-1, frames))

        corr = corr_volume.lookup(-flow[:, :1])
        f_cost, motion_state = self.motion(corr, flow, motion_state, inp)
        u = f_agg = None
        if self.conf_head is not None or self.memory_input:
            v = memory.values(video(f_cost))
            if self.conf_head is not None:
                u = self.conf_head(net, v.flatten(0, 1))
            if self.memory_input:
                agg, memory_state = memory(video(f_cost), v, None if u is None else video(u), keys, memory_state)
                f_agg = agg.flatten(0, 1)
        net, hidden, delta = self(net, inp, f_cost, f_agg, frames, static)
        mask = self.mask(hidden) if with_mask else None
        return Iteration(net, delta, mask, motion_state, u, memory_state)

    def forward(
        self, net: Tensor, inp: Tensor, f_cost: Tensor, f_agg: Optional[Tensor], frames: int,
        static: Optional[list] = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The GRU and flow-head part of :meth:`step`.

        Args:
            net: (B*T, hidden, h, w) hidden state; inp: (B*T, context, h, w);
            f_cost: (B*T, C, h, w); f_agg: (B*T, C, h, w) (when ``memory_input``) or None.
            static: :meth:`static_context` of this scale's ``inp``, or None.
        Returns:
            net (B*T, hidden, h, w), the same hidden state as a video (B, hidden, T, h, w) for
            ``self.mask``, and Δflow (B*T, 2, h, w).
        """
        parts = ([] if static is not None else [inp]) + [f_cost] + ([f_agg] if self.memory_input else [])
        if any(p is None for p in parts):
            raise ValueError("this update block reads F_agg (memory_input=True) but got None")
        x = to_video(torch.cat(parts, dim=1), frames)
        if self.attention is not None:
            x = self.attention(x)
        h = self.gru(to_video(net, frames), x, static, inp.shape[1] if static is not None else 0)
        return from_video(h), h, from_video(self.flow_head(h))
