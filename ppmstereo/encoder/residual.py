"""Residual blocks and normalisation choices shared by the feature and context encoders."""

from __future__ import annotations

from torch import Tensor, nn

from ppmstereo.spec.choices import NORMS  # noqa: E402,F401  (one table of every config choice)


def make_norm(kind: str, channels: int) -> nn.Module:
    """2-D normalisation layer by name (RAFT's ``norm_fn``)."""
    if kind == "instance":
        return nn.InstanceNorm2d(channels)  # affine-free, as RAFT's fnet
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(num_groups=8 if channels % 8 == 0 else 1, num_channels=channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"unknown norm {kind!r}; expected one of {NORMS}")


class ResidualBlock(nn.Module):
    """Two 3x3 convs with norm + ReLU and a projected skip connection (DynamicStereo's encoder).

    The skip is always a 1x1 conv + norm, also when the shape does not change: the released
    DynamicStereo / PPMStereo encoders store (and use) that projection in every block.

    Args:
        in_channels, out_channels: channel counts.
        norm: one of ``NORMS``.
        stride: stride of the first conv (and of the skip projection).
    """

    def __init__(self, in_channels: int, out_channels: int, norm: str, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.norm1 = make_norm(norm, out_channels)
        self.norm2 = make_norm(norm, out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, stride=stride),
            make_norm(norm, out_channels),
        )
        self.out_channels = out_channels

    def forward(self, x: Tensor) -> Tensor:
        """(N, C_in, H, W) -> (N, C_out, H / stride, W / stride)."""
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        return self.relu(self.downsample(x) + y)


def residual_stage(in_channels: int, out_channels: int, norm: str, stride: int) -> nn.Sequential:
    """Two residual blocks, the first with ``stride``."""
    return nn.Sequential(
        ResidualBlock(in_channels, out_channels, norm, stride),
        ResidualBlock(out_channels, out_channels, norm, 1),
    )
