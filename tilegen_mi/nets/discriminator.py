"""StyleGAN2 residual discriminator with wrap-around convolutions.

Input: maps (B, C, R, R) in [0, 1] (C = 5 or 6), plus the pattern (B, 1, R, R) for conditional models,
concatenated as an extra channel. Both are mapped to [-1, 1] internally. Layout: 1x1 conv, residual
periodic down blocks from R to 4, minibatch standard deviation (group 4), circular 3x3 conv, two linear
layers -> one logit per sample. The discriminator works at its training resolution only.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn as nn

from .ops import CircConv2d, ConfigDict, EqualLinear, MinibatchStd, ResDown


@dataclass
class DiscriminatorConfig(ConfigDict):
    """Attributes: res (input size), in_channels (maps + pattern), channel_base/max as in the generator,
    mbstd_group (minibatch-stddev group size)."""

    res: int = 64
    in_channels: int = 6
    channel_base: int = 4096
    channel_max: int = 128
    mbstd_group: int = 4

    def channels(self, r: int) -> int:
        return int(min(self.channel_max, max(8, self.channel_base // r)))



class TileDiscriminator(nn.Module):
    """Residual discriminator; ``forward(maps, pattern=None) -> (B,)`` logits."""

    def __init__(self, cfg: DiscriminatorConfig | None = None, **kw):
        super().__init__()
        cfg = dataclasses.replace(cfg, **kw) if cfg is not None else DiscriminatorConfig(**kw)
        self.cfg = cfg
        r = cfg.res
        if r < 8 or r & (r - 1):
            raise ValueError(f"discriminator resolution must be a power of two >= 8, got {r}")
        self.from_maps = CircConv2d(cfg.in_channels, cfg.channels(r), 1)
        blocks = []
        while r > 4:
            blocks.append(ResDown(cfg.channels(r), cfg.channels(r // 2)))
            r //= 2
        self.blocks = nn.Sequential(*blocks)
        c4 = cfg.channels(4)
        self.mbstd = MinibatchStd(cfg.mbstd_group)
        self.conv = CircConv2d(c4 + 1, c4, 3)
        self.fc = EqualLinear(c4 * 16, c4, activation=True)
        self.out = EqualLinear(c4, 1)

    def forward(self, maps: torch.Tensor, pattern: torch.Tensor | None = None) -> torch.Tensor:
        """Score maps (B, C, R, R) in [0, 1] (+ pattern (B, 1, R, R) in [0, 1]); returns (B,) logits."""
        x = maps if pattern is None else torch.cat([maps, pattern], dim=1)
        if x.shape[1] != self.cfg.in_channels or x.shape[-1] != self.cfg.res or x.shape[-2] != self.cfg.res:
            raise ValueError(f"discriminator expects (B, {self.cfg.in_channels}, {self.cfg.res}, "
                             f"{self.cfg.res}) input (maps + pattern), got {tuple(x.shape)}")
        x = self.from_maps(x * 2.0 - 1.0)
        x = self.blocks(x)
        x = self.conv(self.mbstd(x))
        return self.out(self.fc(x.flatten(1))).squeeze(1)
