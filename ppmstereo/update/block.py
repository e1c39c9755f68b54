"""The update block of one scale (paper §3.4, as released): motion encoder, [attention,] GRU, heads.

One refinement iteration, in the release's order (``forward_update_block``):

    F_cost, m = motion(corr(flow), flow, m)        # m: recurrent motion state (PPMStereo)
    v = to_v(F_cost); u = conf([net, v])            # memory values, confidence (PPMStereo)
    F_agg = PPM(F_cost, v, u)                        # the memory read-out (model / memory/)
    x = [inp, F_cost(, F_agg)]; x = attn(x) at 1/16
    net = GRU(net, x); Δflow = flow_head(net); mask = convex_mask(net) (only where it is upsampled)

The memory lives in ``ppmstereo.memory``; this block only holds the per-scale convolutions.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from ppmstereo.update.attention import UpdateAttention
from ppmstereo.update.gru import SeparableConvGRU3D
from ppmstereo.update.heads import ConfidenceHead, ConvexMask, FlowHead3D
from ppmstereo.update.motion import MotionEncoder


def to_video(x: Tensor, frames: int) -> Tensor:
    """(B*T, C, h, w) -> (B, C, T, h, w)."""
    return x.unflatten(0, (-1, frames)).transpose(1, 2)


def from_video(x: Tensor) -> Tensor:
    """(B, C, T, h, w) -> (B*T, C, h, w)."""
    return x.transpose(1, 2).flatten(0, 1)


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

    def static_context(self, inp: Tensor, frames: int) -> Optional[list]:
        """The GRU gates' share of ``inp``, computed once per scale (None when the GRU input is
        transformed by attention first, so that ``inp`` is not a separable part of it)."""
        if self.attention is not None:
            return None
        return self.gru.static_share(to_video(inp, frames))

    def forward(
        self, net: Tensor, inp: Tensor, f_cost: Tensor, f_agg: Optional[Tensor], frames: int,
        static: Optional[list] = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """GRU step and flow head; the convex mask is left to the caller (``self.mask(h)``), which
        needs it only for the iterations it upsamples.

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
