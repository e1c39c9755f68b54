"""The update block of one scale: motion encoder, GRU, disparity / confidence heads, upsampler."""

from __future__ import annotations

from torch import nn

from ppmstereo.update.gru import SeparableConvGRU3D
from ppmstereo.update.heads import ConfidenceHead, DisparityHead
from ppmstereo.update.motion import MotionEncoder
from ppmstereo.update.upsample import ConvexUpsampler


class UpdateBlock(nn.Module):
    """Container of the per-scale update modules; the iteration itself lives in ``model.py``
    because the memory read-out sits between the motion encoder and the GRU (Algorithm 1).
    """

    def __init__(
        self,
        *,
        motion: MotionEncoder,
        gru: SeparableConvGRU3D,
        disp_head: DisparityHead,
        conf_head: ConfidenceHead,
        upsampler: ConvexUpsampler,
    ) -> None:
        super().__init__()
        self.motion = motion
        self.gru = gru
        self.disp_head = disp_head
        self.conf_head = conf_head
        self.upsampler = upsampler
        self.hidden_dim = gru.hidden_dim
        self.cost_dim = motion.out_channels
