"""The pattern encoder of conditional generators (tile, leather): CollageGAN-like, it replaces StyleGAN2's
learned constant with features computed from the structure pattern (see :mod:`tilegen_mi.nets.generator`)."""
from __future__ import annotations

import torch
import torch.nn as nn

from .ops import CircConv2d, ResDown, upsample2x

__all__ = ["PatternEncoder"]


class PatternEncoder(nn.Module):
    """CollageGAN-like encoder: pattern (B, 1, H, W) in [0, 1] -> start features (B, C0, S, S).

    1x1 conv, ``n_down`` residual stride-2 blocks (periodic), then a small U-Net up path from the bottom
    back to the start size, concatenating the encoder feature of each size. ``cfg``: the generator's
    :class:`~tilegen_mi.nets.generator.GeneratorConfig`.
    """

    def __init__(self, cfg, in_ch: int = 1):
        super().__init__()
        self.cfg = cfg
        r = cfg.res
        self.from_pat = CircConv2d(in_ch, cfg.channels(r), 1)
        self.down = nn.ModuleList()
        for _ in range(cfg.n_down):
            self.down.append(ResDown(cfg.channels(r), cfg.channels(r // 2)))
            r //= 2
        self.up = nn.ModuleList()
        self.fuse = nn.ModuleList()
        while r < cfg.start_res:
            self.up.append(CircConv2d(cfg.channels(r), cfg.channels(2 * r), 3))
            self.fuse.append(CircConv2d(2 * cfg.channels(2 * r), cfg.channels(2 * r), 3))
            r *= 2
        self.out = CircConv2d(cfg.channels(cfg.start_res), cfg.channels(cfg.start_res), 3)

    def forward(self, pattern: torch.Tensor) -> torch.Tensor:
        feats = []
        x = self.from_pat(pattern * 2.0 - 1.0)
        for blk in self.down:
            feats.append(x)
            x = blk(x)
        # feats[-k] has size bottom * 2**k
        for k, (up, fuse) in enumerate(zip(self.up, self.fuse), start=1):
            x = up(upsample2x(x))
            x = fuse(torch.cat([x, feats[-k]], dim=1))
        return self.out(x)
