"""Weight-free extractors made of fixed-seed random filters (``"random-multiscale"``)."""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from ..periodic import pad2d
from .base import FeatureExtractor, pyramid

__all__ = ["RandomMultiscale"]


class RandomMultiscale(FeatureExtractor):
    """One layer of fixed-seed random filters of several sizes, ReLU, on a 4-level pyramid.

    At each pyramid level (average pooling by 2 between levels) the normalised image is convolved with
    ``filters`` random zero-mean filters of each size in ``sizes`` (circular padding, so a periodic image
    gives periodic features) followed by ReLU; the channel concatenation of one level is one feature map.

    Args:
        sizes: kernel sizes (odd).
        filters: number of filters per size.
        levels: number of pyramid levels.
        seed: generator seed for the filter weights.
    """

    name = "random-multiscale"

    def __init__(self, sizes: Sequence[int] = (3, 5, 7, 11), filters: int = 32, levels: int = 4, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(int(seed))
        self.sizes = tuple(int(s) for s in sizes)
        self.levels = int(levels)
        for s in self.sizes:
            w = torch.randn(filters, 3, s, s, generator=g)
            w = w - w.mean(dim=(1, 2, 3), keepdim=True) * 0.5  # partly zero-mean: keeps colour, adds texture
            w = w / w.flatten(1).norm(dim=1).view(-1, 1, 1, 1)
            b = torch.randn(filters, generator=g) * 0.1
            self.register_buffer(f"w{s}", w)
            self.register_buffer(f"b{s}", b)

    def _features(self, x):
        out = []
        for x in pyramid(x, self.levels, min_side=4):
            maps = []
            for s in self.sizes:
                p = s // 2
                # circular; an image too small for that is padded by edge replication (pad2d's fallback)
                xp = pad2d(x, p, p, "circular" if min(x.shape[-2:]) > p else "reflect")
                maps.append(F.relu(F.conv2d(xp, getattr(self, f"w{s}"), getattr(self, f"b{s}"))))
            out.append(torch.cat(maps, 1))
        return out
