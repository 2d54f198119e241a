"""The capture loss of the paper (section 4): Gram-matrix style distance + 0.1 x L1 of 16x16 downsamples.

Both terms compare *display-encoded* images: ``tonemap(render)`` (clamp + gamma 2.2) against the photo's
stored values. The style term ignores pixel alignment; the low-resolution L1 pins the global colour and the
flash falloff / highlight layout.

The downsample is antialiased bilinear (:func:`tilegen_mi.maps.resample.resize`, ``"bilinear"``), a per-cell
mean. The reference resizes bilinearly without antialiasing, which at 512 -> 16 samples only a few pixels per
cell; the antialiased filter averages each cell, so the term measures the local mean, not noise.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn

from ..features import DEFAULT_SCALES, get_extractor, style_features
from ..maps.resample import resize

#: Weight of the low-resolution L1 term (paper: 0.1).
L1_WEIGHT = 0.1
#: Side of the downsampled images compared by the L1 term (paper: 16).
L1_SIZE = 16


class CaptureLoss(nn.Module):
    """``style_distance(x, target) + l1_weight * |down16(x) - down16(target)|_1`` with a fixed target.

    The target's Gram vector and its downsample are computed once.

    Args:
        target: (1, 3, H, W) display-encoded photo in [0, 1].
        extractor: feature extractor (default :func:`tilegen_mi.features.get_extractor`).
        l1_weight: weight of the L1 term (0.1).
        l1_size: side of the downsampled images (16).
        scales: rescales for the Gram matrices.

    Call:
        ``loss(img)`` with ``img`` (B, 3, H', W') display-encoded in [0, 1] returns a dict of (B,) tensors
        ``total``, ``style`` and ``l1`` (mean absolute difference per pixel and channel).
    """

    def __init__(self, target: torch.Tensor, extractor: nn.Module | None = None, l1_weight: float = L1_WEIGHT,
                 l1_size: int = L1_SIZE, scales: Sequence[float] = DEFAULT_SCALES):
        super().__init__()
        if target.ndim != 4 or target.shape[0] != 1 or target.shape[1] != 3:
            raise ValueError(f"target must be a (1, 3, H, W) image, got {tuple(target.shape)}")
        if not torch.isfinite(target).all():
            raise ValueError("target image contains NaN or Inf")
        self.extractor = get_extractor() if extractor is None else extractor
        self.l1_weight = float(l1_weight)
        self.l1_size = int(l1_size)
        self.scales = tuple(scales)
        t = target.detach().float().clamp(0, 1)
        with torch.no_grad():
            self.register_buffer("target_grams", style_features(t, self.extractor, self.scales))
            self.register_buffer("target_small", resize(t, self.l1_size, "bilinear"))

    def forward(self, img: torch.Tensor) -> dict[str, torch.Tensor]:
        g = style_features(img, self.extractor, self.scales)
        style = (g - self.target_grams).abs().mean(1)
        l1 = (resize(img, self.l1_size, "bilinear") - self.target_small).abs().mean((1, 2, 3))
        return {"total": style + self.l1_weight * l1, "style": style, "l1": l1}


__all__ = ["CaptureLoss", "L1_WEIGHT", "L1_SIZE"]
