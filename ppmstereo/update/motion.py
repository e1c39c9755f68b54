"""Motion encoder: cost features F_cost from the correlation lookup and the current flow.

Both released encoders (paper §3.4), picked by arguments:
* DynamicStereo (``BasicMotionEncoder``): 1x1 conv + ReLU and 3x3 conv on the correlation, 7x7 and
  3x3 convs on the flow, a 3x3 fusion conv; the flow is appended to the output.
* PPMStereo (``BasicMotionEncoder_v2``): the correlation first goes through a depthwise/pointwise
  residual mixer (:class:`CorrMixer`, GELU), and a recurrent *motion state* (64 channels) enters
  the fusion conv and is split off its output. The state is initialised from ``inp`` by a small
  conv net at the first iteration of the coarsest scale and carried across iterations and scales.

The flow has two channels (x, y), as released: y is never zeroed and enters like x.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class CorrMixer(nn.Module):
    """Residual mixer on the correlation features (the release's ``PCBlock4_Deep_nopool_res``).

    x = gelu(x + ffn_in(x)); x = gelu(x + dw_k(x)) for each kernel k; x = gelu(x + pointwise(x));
    out = ffn_out(x). The depthwise convs keep the channel count; ``ffn_*`` expand by 1.5.

    Args:
        in_channels, out_channels: channel counts.
        kernels: depthwise kernel sizes, applied in order.
        expansion: hidden width of the two feed-forward parts, as a multiple of ``in_channels``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernels: Sequence[int] = (1, 7),
                 expansion: float = 1.5) -> None:
        super().__init__()
        mid = int(expansion * in_channels)
        self.ffn_in = nn.Sequential(nn.Conv2d(in_channels, mid, 1), nn.GELU(), nn.Conv2d(mid, in_channels, 1))
        self.depthwise = nn.ModuleList(
            [nn.Conv2d(in_channels, in_channels, k, padding=k // 2, groups=in_channels) for k in kernels]
        )
        self.pointwise = nn.Conv2d(in_channels, in_channels, 1)
        self.ffn_out = nn.Sequential(nn.Conv2d(in_channels, mid, 1), nn.GELU(), nn.Conv2d(mid, out_channels, 1))
        self.out_channels = out_channels

    def forward(self, x: Tensor) -> Tensor:
        """(N, in_channels, h, w) -> (N, out_channels, h, w)."""
        x = F.gelu(x + self.ffn_in(x))
        for conv in self.depthwise:
            x = F.gelu(x + conv(x))
        x = F.gelu(x + self.pointwise(x))
        return self.ffn_out(x)


class MotionEncoder(nn.Module):
    """(corr, flow[, motion state]) -> F_cost ``(N, out_channels, h, w)`` with the flow appended.

    Args:
        corr_channels: channels of the correlation lookup (levels * (2r + 1)).
        corr_dims: widths of the two correlation layers (256, 192 as released).
        flow_dims: widths of the two flow layers (128, 64).
        out_channels: F_cost channels including the 2 flow channels (128).
        state_dim: channels of the recurrent motion state; 0 = none (DynamicStereo).
        context_dim: channels of ``inp``, from which the state is initialised.
        corr_mixer: correlation through :class:`CorrMixer` + GELU (PPMStereo) instead of a 1x1
            conv + ReLU (DynamicStereo).
        initialises_state: has the conv net that makes the first state from ``inp``. Only the
            coarsest scale's encoder needs it: the finer scales receive the carried state (the
            release stores an ``init_conv`` in every scale but uses only the 1/16 one).
    """

    def __init__(
        self,
        corr_channels: int,
        *,
        corr_dims: Sequence[int] = (256, 192),
        flow_dims: Sequence[int] = (128, 64),
        out_channels: int = 128,
        state_dim: int = 0,
        context_dim: int = 128,
        corr_mixer: bool = False,
        initialises_state: bool = True,
    ) -> None:
        super().__init__()
        c1, c2 = corr_dims
        f1, f2 = flow_dims
        self.corr_in: nn.Module = CorrMixer(corr_channels, c1) if corr_mixer else nn.Conv2d(corr_channels, c1, 1)
        self.corr_act = F.gelu if corr_mixer else F.relu
        self.corr_conv = nn.Conv2d(c1, c2, 3, padding=1)
        self.flow_conv1 = nn.Conv2d(2, f1, 7, padding=3)
        self.flow_conv2 = nn.Conv2d(f1, f2, 3, padding=1)
        self.fuse = nn.Conv2d(c2 + f2 + state_dim, out_channels - 2 + state_dim, 3, padding=1)
        self.state_init: Optional[nn.Module] = None
        if state_dim and initialises_state:
            self.state_init = nn.Sequential(
                nn.Conv2d(context_dim, state_dim, 3, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(state_dim, state_dim, 3, padding=1),
            )
        self.corr_channels = corr_channels
        self.out_channels = out_channels
        self.state_dim = state_dim

    def forward(
        self, corr: Tensor, flow: Tensor, state: Optional[Tensor], inp: Tensor
    ) -> tuple[Tensor, Optional[Tensor]]:
        """corr (N, corr_channels, h, w), flow (N, 2, h, w), state (N, state_dim, h, w) or None
        (initialised from ``inp`` (N, context_dim, h, w)). Returns F_cost and the new state."""
        if corr.shape[1] != self.corr_channels or flow.shape[1] != 2:
            raise ValueError(
                f"motion encoder expects corr (N, {self.corr_channels}, h, w) and flow (N, 2, h, w), "
                f"got {tuple(corr.shape)} and {tuple(flow.shape)}"
            )
        cor = F.relu(self.corr_conv(self.corr_act(self.corr_in(corr))))
        flo = F.relu(self.flow_conv2(F.relu(self.flow_conv1(flow))))
        parts = [cor, flo]
        if self.state_dim:
            if state is None:
                if self.state_init is None:
                    raise ValueError("this motion encoder does not initialise its state: pass the carried state")
                state = self.state_init(inp)
            parts.append(state)
        out = F.relu(self.fuse(torch.cat(parts, dim=1)))
        if self.state_dim:
            out, state = out.split([self.out_channels - 2, self.state_dim], dim=1)
        return torch.cat([out, flow], dim=1), state
