"""Disparity head (delta disparity) and confidence head ``u = conf_net([net, v])`` (§3.5, §3.6)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ppmstereo.update.pointwise import PointwiseConv


class DisparityHead(nn.Module):
    """Two 3x3 convs: GRU hidden (N, C, h, w) -> disparity update (N, 1, h, w)."""

    def __init__(self, hidden_dim: int, head_hidden: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(hidden_dim, head_hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(head_hidden, 1, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, net: Tensor) -> Tensor:
        return self.conv2(self.relu(self.conv1(net)))


class ConfidenceHead(nn.Module):
    """QAM confidence map (§3.6): sigmoid(conv1x1(relu(conv3x3([net, v])))) in (0, 1).

    Args:
        hidden_dim: channels of ``net``.
        value_dim: channels of ``v``.
        conf_hidden: width of the first conv.
    """

    def __init__(self, hidden_dim: int, value_dim: int, conf_hidden: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(hidden_dim + value_dim, conf_hidden, 3, padding=1)
        self.conv2 = PointwiseConv(conf_hidden, 1)
        self.relu = nn.ReLU(inplace=True)
        self.in_channels = hidden_dim + value_dim

    def forward(self, net: Tensor, v: Tensor) -> Tensor:
        """net (N, hidden, h, w), v (N, value, h, w) -> u (N, 1, h, w)."""
        x = torch.cat([net, v], dim=1)
        if x.shape[1] != self.in_channels:
            raise ValueError(
                f"ConfidenceHead expects {self.in_channels} channels in [net, v], got "
                f"{tuple(net.shape)} and {tuple(v.shape)}"
            )
        return torch.sigmoid(self.conv2(self.relu(self.conv1(x))))
