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

from ..errors import InputError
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


class RegionLoss(nn.Module):
    """Mean display colour of the pattern's faces and of the rest (bricks and grout, leather faces and
    creases), render against photo: ``mean |in(img) - in(photo)| + mean |out(img) - out(photo)|``.

    The style term is blind to *where* a colour sits, so it can paint the grout with the bricks' colour and
    the other way round (contrast inverted); this term pins each region's mean colour. The photo's regions
    come from the pattern aligned to it once (:func:`~tilegen_mi.capture.validate.align_pattern`: a drawn
    pattern approximates the photo's layout, it is not pixel-registered); the render's from the pattern moved
    with the maps.

    Args:
        target: (1, 3, N, N) display-encoded photo in [0, 1].
        pattern: (1, 1, M, M) the capture's pattern in [0, 1] (> 0.5 = face), in the material's frame.
        weight: weight of the term in the capture loss.

    Call:
        ``loss(img, mask)`` with ``img`` (B, 3, n, n) display-encoded and ``mask`` (1, 1, n, n) the faces'
        share per pixel in the render's frame returns the (B,) term.
    """

    def __init__(self, target: torch.Tensor, pattern: torch.Tensor, weight: float):
        super().__init__()
        from .validate import align_pattern

        check_shape(target, "1,3,N,N", "target")
        check_shape(pattern, "1,1,M,M", "pattern")
        n = target.shape[-1]  # the photo shows the top-left n x n window of an M x M material
        q, self.shift, self.correlation = align_pattern(target, pattern[..., :n, :n])
        t = target.detach().float().clamp(0, 1)[0]
        if bool(q.all()) or not bool(q.any()):
            raise InputError("--region-weight: the pattern has no faces or no grout (values > 0.5 / <= 0.5) at the "
                             "photo's size; use a pattern with both, or --region-weight 0")
        self.register_buffer("photo_in", t[:, q].mean(1))
        self.register_buffer("photo_out", t[:, ~q].mean(1))
        self.register_buffer("pattern", (pattern.detach().float() > 0.5).float())
        self.weight = float(weight)

    def forward(self, img: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        check_shape(img, "B,3,n,n", "img")
        w_in = mask.to(img.dtype)
        w_out = 1 - w_in
        m_in = (img * w_in).sum((2, 3)) / w_in.sum().clamp_min(1e-6)
        m_out = (img * w_out).sum((2, 3)) / w_out.sum().clamp_min(1e-6)
        return (m_in - self.photo_in).abs().mean(1) + (m_out - self.photo_out).abs().mean(1)


def pixel_loss(target: torch.Tensor, extractor: nn.Module | None = None) -> CaptureLoss:
    """The fair per-pixel baseline's loss: mean |tonemap(render) - photo| per pixel at full resolution,
    pixel-aligned, no style term (as in Mitsuba's texture-optimisation tutorials). The style distance to
    the photo is still available for reporting (``target_grams``)."""
    return CaptureLoss(target, extractor, l1_weight=1.0, l1_size=None, style_weight=0.0)


__all__ = ["CaptureLoss", "RegionLoss", "pixel_loss", "L1_WEIGHT", "L1_SIZE"]
