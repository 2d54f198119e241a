"""The capture loss of the paper (section 4): Gram-matrix style distance + 0.1 x L1 of 16x16 downsamples,
and the pixel-aligned loss of the per-pixel baseline (:func:`pixel_loss`: L1 at full resolution, no style).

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

from ..shapes import check_shape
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
        l1_size: side of the downsampled images (16; ``None``: full resolution, no downsampling).
        scales: rescales for the Gram matrices.
        style_weight: weight of the style term (1; 0 skips computing it: the style entry is then 0).

    Call:
        ``loss(img)`` with ``img`` (B, 3, H', W') display-encoded in [0, 1] returns a dict of (B,) tensors
        ``total``, ``style`` and ``l1`` (mean absolute difference per pixel and channel).
    """

    def __init__(self, target: torch.Tensor, extractor: nn.Module | None = None, l1_weight: float = L1_WEIGHT,
                 l1_size: int | None = L1_SIZE, scales: Sequence[float] = DEFAULT_SCALES,
                 style_weight: float = 1.0):
        super().__init__()
        check_shape(target, "1,3,H,W", "target")
        if not torch.isfinite(target).all():
            raise ValueError("target image contains NaN or Inf")
        self.extractor = get_extractor() if extractor is None else extractor
        self.l1_weight = float(l1_weight)
        self.l1_size = None if l1_size is None else int(l1_size)
        self.scales = tuple(scales)
        self.style_weight = float(style_weight)
        t = target.detach().float().clamp(0, 1)
        with torch.no_grad():  # the target's statistics are computed once
            self.register_buffer("target_grams", style_features(t, self.extractor, self.scales))
            self.register_buffer("target_small", self._small(t))

    def _small(self, img: torch.Tensor) -> torch.Tensor:
        return img if self.l1_size is None or self.l1_size == img.shape[-1] else resize(img, self.l1_size, "bilinear")

    def forward(self, img: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.style_weight:
            g = style_features(img, self.extractor, self.scales)
            style = (g - self.target_grams).abs().mean(1)
        else:
            style = img.new_zeros(img.shape[0])
        l1 = (self._small(img) - self.target_small).abs().mean((1, 2, 3))
        return {"total": self.style_weight * style + self.l1_weight * l1, "style": style, "l1": l1}


def pixel_loss(target: torch.Tensor, extractor: nn.Module | None = None) -> CaptureLoss:
    """The fair per-pixel baseline's loss: mean |tonemap(render) - photo| per pixel at full resolution,
    pixel-aligned, no style term (as in Mitsuba's texture-optimisation tutorials). The style distance to
    the photo is still available for reporting (``target_grams``)."""
    return CaptureLoss(target, extractor, l1_weight=1.0, l1_size=None, style_weight=0.0)


__all__ = ["CaptureLoss", "pixel_loss", "L1_WEIGHT", "L1_SIZE"]
