"""Motion encoder: correlation features + current disparity -> cost feature ``F_cost`` (§3.5).

RAFT-Stereo's ``BasicMotionEncoder`` for a 1-channel disparity: a 1x1 conv on the correlation,
7x7 + 3x3 convs on the disparity, a fusing 3x3 conv, and the disparity itself appended so the
update always sees its current estimate.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ppmstereo.update.pointwise import PointwiseConv, SingleChannelConv


class MotionEncoder(nn.Module):
    """(corr (N, C_corr, h, w), disp (N, 1, h, w)) -> F_cost (N, out_channels, h, w).

    Args:
        corr_channels: correlation channels (levels * (2 r + 1)).
        corr_hidden: width of the correlation branch.
        disp_hidden: width of the disparity branch.
        out_channels: channels of ``F_cost`` (the last one is the disparity itself).
    """

    def __init__(self, corr_channels: int, corr_hidden: int, disp_hidden: int, out_channels: int) -> None:
        super().__init__()
        if out_channels < 2:
            raise ValueError(f"out_channels must be >= 2, got {out_channels}")
        self.convc1 = PointwiseConv(corr_channels, corr_hidden)
        self.convd1 = SingleChannelConv(disp_hidden, 7)
        self.convd2 = nn.Conv2d(disp_hidden, disp_hidden, 3, padding=1)
        self.fuse = nn.Conv2d(corr_hidden + disp_hidden, out_channels - 1, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.corr_channels = corr_channels
        self.out_channels = out_channels

    def forward(self, corr: Tensor, disp: Tensor) -> Tensor:
        if corr.dim() != 4 or corr.shape[1] != self.corr_channels or disp.shape != (
            corr.shape[0], 1, *corr.shape[2:]
        ):
            raise ValueError(
                f"MotionEncoder expects corr (N, {self.corr_channels}, h, w) and disp (N, 1, h, w), "
                f"got {tuple(corr.shape)} and {tuple(disp.shape)}"
            )
        c = self.relu(self.convc1(corr))
        d = self.relu(self.convd2(self.relu(self.convd1(disp))))
        out = self.relu(self.fuse(torch.cat([c, d], dim=1)))
        return torch.cat([out, disp], dim=1)
