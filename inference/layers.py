"""Building blocks of the EvUnroll network: a configurable U-Net, a ConvLSTM cell, warping, attention.

All TorchScript-friendly. Shapes are (B, C, H, W); H and W must be multiples of 2**depth (the network
pads its inputs to that and crops back).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 - the usual name
from torch import nn

__all__ = ["ChannelAttention", "ConvLSTMCell", "UNet", "backward_warp"]


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.LeakyReLU(0.1, inplace=True),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.LeakyReLU(0.1, inplace=True))


class _Up(nn.Module):
    """Upsample, join the skip connection, convolve."""

    def __init__(self, c_low: int, c_high: int) -> None:
        super().__init__()
        self.up = nn.ConvTranspose2d(c_low, c_high, 2, stride=2)
        self.merge = _block(2 * c_high, c_high)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.merge(torch.cat([self.up(x), skip], dim=1))


class UNet(nn.Module):
    """Encoder-decoder with skips: `depth` down levels, channels width * 2**level."""

    def __init__(self, c_in: int, c_out: int, width: int = 16, depth: int = 3) -> None:
        super().__init__()
        chans = [width * 2**i for i in range(depth + 1)]
        self.head = _block(c_in, chans[0])
        self.downs = nn.ModuleList([_block(chans[i], chans[i + 1]) for i in range(depth)])
        # Deepest first, the order they run in.
        self.ups = nn.ModuleList([_Up(chans[i + 1], chans[i]) for i in range(depth - 1, -1, -1)])
        self.tail = nn.Conv2d(chans[0], c_out, 3, padding=1)
        self.depth = depth

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips: list[torch.Tensor] = []
        x = self.head(x)
        for down in self.downs:
            skips.append(x)
            x = down(F.avg_pool2d(x, 2))
        for i, up in enumerate(self.ups):
            x = up(x, skips[self.depth - 1 - i])
        return self.tail(x)


class ConvLSTMCell(nn.Module):
    """A convolutional LSTM cell: gates from [input, hidden] by one 3x3 convolution."""

    def __init__(self, c_in: int, c_hidden: int) -> None:
        super().__init__()
        self.c_hidden = c_hidden
        self.gates = nn.Conv2d(c_in + c_hidden, 4 * c_hidden, 3, padding=1)

    def forward(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i, f, o, g = torch.chunk(self.gates(torch.cat([x, h], dim=1)), 4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


class ChannelAttention(nn.Module):
    """Features re-weighted per channel and per pixel, conditioned on a guide (image and time map)."""

    def __init__(self, c_features: int, c_guide: int) -> None:
        super().__init__()
        self.channel = nn.Sequential(nn.Conv2d(c_features + c_guide, c_features, 1), nn.Sigmoid())
        self.spatial = nn.Sequential(nn.Conv2d(c_features + c_guide, 1, 3, padding=1), nn.Sigmoid())

    def forward(self, features: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        both = torch.cat([features, guide], dim=1)
        pooled = F.adaptive_avg_pool2d(both, 1)
        return features * self.channel(pooled) * self.spatial(both)


def backward_warp(image: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """Sample `image` (B, C, H, W) at pixel + flow (B, 2, H, W; x then y, in pixels), bilinear, border clamp."""
    b, _, h, w = image.shape
    ys = torch.arange(h, dtype=image.dtype, device=image.device).view(1, h, 1).expand(b, h, w)
    xs = torch.arange(w, dtype=image.dtype, device=image.device).view(1, 1, w).expand(b, h, w)
    gx = (xs + flow[:, 0]) * (2.0 / max(w - 1, 1)) - 1.0
    gy = (ys + flow[:, 1]) * (2.0 / max(h - 1, 1)) - 1.0
    grid = torch.stack([gx, gy], dim=3)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=True)
