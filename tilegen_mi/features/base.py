"""The base of every style-feature extractor, Gram matrices and the Gram-matrix style distance.

All extractors take display-encoded (gamma 2.2 / sRGB-like) RGB in [0, 1], shape (B, 3, H, W), apply the
ImageNet mean/std normalisation and return a list of feature maps (B, C_i, H_i, W_i); their style statistics
(:meth:`FeatureExtractor.style_vector`) are the Gram entries of those maps unless the extractor says otherwise.
They are frozen (``requires_grad=False``, eval mode) but differentiable with respect to their input.
"""
from __future__ import annotations

from typing import Iterable, Iterator, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..shapes import check_shape

from ..maps.resample import resize

__all__ = ["DEFAULT_SCALES", "FeatureExtractor", "gram_and_mean", "gram_matrices", "pyramid", "pyramid_depth", "style_features", "style_distance",
           "style_distance_to"]

#: Image rescales at which Gram matrices are computed (the reference uses x1, x1/2, x1/4).
DEFAULT_SCALES = (1.0, 0.5, 0.25)

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class FeatureExtractor(nn.Module):
    """Base class: ImageNet normalisation, freezing, input checks.

    Subclasses implement :meth:`_features` on the normalised input.
    """

    name = "base"

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def freeze(self) -> "FeatureExtractor":
        for p in self.parameters():
            p.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True):  # always frozen: batch statistics never change
        return super().train(False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Features of a display-encoded image.

        Args:
            x: (B, 3, H, W) display-encoded RGB in [0, 1] (H, W >= 16).

        Returns:
            A list of feature maps (B, C_i, H_i, W_i).
        """
        check_shape(x, "B,3,H,W", "feature extractor input")
        x = (x.to(self.mean.dtype) - self.mean) / self.std
        return self._features(x)

    def _features(self, x: torch.Tensor) -> list[torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def style_vector(self, x: torch.Tensor) -> torch.Tensor:
        """Style statistics of one image rescale: all Gram entries of every feature map, concatenated.

        Subclasses may weight the entries or append further statistics; :func:`style_features`
        concatenates this vector over the rescales.

        Args:
            x: (B, 3, H, W) display-encoded RGB in [0, 1].

        Returns:
            (B, N) statistics (N depends only on the image size through the number of feature maps).
        """
        return torch.cat([g.flatten(1) for g in gram_matrices(self(x))], 1)

    def style_statistics(self, img: torch.Tensor, scales: Sequence[float]) -> torch.Tensor:
        """The style vector of :func:`style_features`: :meth:`style_vector` of every rescale of ``img``,
        concatenated (an extractor may compute the same statistics with shared work)."""
        return torch.cat([self.style_vector(_rescale(img, s)) for s in scales], 1)


class _GramMean(torch.autograd.Function):
    """``(m m^T / N, mean of m over N)`` of (B, C, N) with one product in the backward pass.

    Autograd of ``bmm(m, m^T)`` multiplies twice (once per operand) and adds, and the mean's backward
    materialises a full-size expanded gradient; here the backward is ``(dG + dG^T) m / N + dmu / N`` in one
    ``baddbmm``. The backward is built from differentiable ops, so it can itself be differentiated.
    """

    @staticmethod
    def forward(ctx, m):
        ctx.save_for_backward(m)
        n = m.shape[-1]
        return torch.bmm(m, m.transpose(1, 2)) / n, m.mean(2)

    @staticmethod
    def backward(ctx, g_gram, g_mean):
        (m,) = ctx.saved_tensors
        n = m.shape[-1]
        b, c, _ = m.shape
        s = m.new_zeros(b, c, c) if g_gram is None else (g_gram + g_gram.transpose(1, 2)) / n
        base = m.new_zeros(b, c, 1) if g_mean is None else (g_mean / n).unsqueeze(2)
        return torch.baddbmm(base.expand(b, c, n), s, m)


def gram_and_mean(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gram matrix ``F F^T / (H W)`` and channel means of one feature map, with a cheap backward.

    Args:
        f: (B, C, H, W) feature map.

    Returns:
        (B, C, C) Gram matrix and (B, C) channel means. The Gram's diagonal is the mean square of each channel,
        so a channel's variance is ``diag - mean**2``.
    """
    check_shape(f, "B,C,H,W", "feature map")
    b, c, h, w = f.shape
    return _GramMean.apply(f.reshape(b, c, h * w))


def gram_matrices(feats: Iterable[torch.Tensor]) -> list[torch.Tensor]:
    """Gram matrices ``F F^T / (H W)`` of feature maps (:func:`gram_and_mean`).

    Args:
        feats: feature maps (B, C, H, W).

    Returns:
        List of (B, C, C) tensors.
    """
    return [gram_and_mean(f)[0] for f in feats]


def pyramid_depth(side: int, levels: int, min_side: int) -> int:
    """How many levels :func:`pyramid` yields for an image whose smaller side is ``side``: at most ``levels``,
    stopping before pooling an image whose smaller side is below ``min_side``."""
    n = 1
    while n < levels and side >= min_side:
        side //= 2
        n += 1
    return n


def pyramid(x: torch.Tensor, levels: int, min_side: int) -> Iterator[torch.Tensor]:
    """``x`` and up to ``levels - 1`` successive 2x2 average-pooled copies of it (:func:`pyramid_depth`
    of them in all)."""
    for lev in range(pyramid_depth(min(x.shape[-2:]), levels, min_side)):
        if lev:
            x = F.avg_pool2d(x, 2)
        yield x


def _rescale(img: torch.Tensor, s: float) -> torch.Tensor:
    """``img`` rescaled by ``s`` (bilinear; antialiased when shrinking)."""
    if s == 1.0:
        return img
    h, w = img.shape[-2:]
    return resize(img, (max(1, round(h * s)), max(1, round(w * s))), "bilinear")


def style_features(img: torch.Tensor, extractor: nn.Module, scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """The style vector of ``img``: the extractor's style statistics at every rescale, concatenated.

    For a :class:`FeatureExtractor` the statistics of one rescale are :meth:`FeatureExtractor.style_vector`
    (all Gram entries of its feature maps; :class:`FilterBank` weights them and adds channel means and
    standard deviations); any other module's outputs give their Gram entries.

    Args:
        img: (B, 3, H, W) display-encoded [0, 1].
        extractor: a feature extractor (see :func:`tilegen_mi.features.get_extractor`).
        scales: image rescale factors (bilinear, antialiased when shrinking).

    Returns:
        (B, N) style vector; :func:`style_distance` is the mean absolute difference of two of these.
    """
    if isinstance(extractor, FeatureExtractor):
        return extractor.style_statistics(img, scales)
    return torch.cat([g.flatten(1) for s in scales for g in gram_matrices(extractor(_rescale(img, s)))], 1)


def style_distance_to(img: torch.Tensor, target_grams: torch.Tensor, extractor: nn.Module,
                      scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """Style distance of ``img`` to precomputed target Gram vectors (saves re-encoding a fixed target).

    Args:
        img: (B, 3, H, W) display-encoded [0, 1].
        target_grams: (B or 1, N) from :func:`style_features` with the same extractor and scales.

    Returns:
        (B,) mean absolute Gram difference.
    """
    g = style_features(img, extractor, scales)
    if g.shape[1] != target_grams.shape[1]:
        raise ValueError(f"target Gram vector has {target_grams.shape[1]} entries, image gives {g.shape[1]}: "
                         f"extractor or scales differ")
    return (g - target_grams).abs().mean(1)


def style_distance(img_a: torch.Tensor, img_b: torch.Tensor, extractor: nn.Module,
                   scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """Gram-matrix style distance (mean |ΔGram| over all layers and rescales), differentiable.

    The images need not be aligned or of equal size (Gram matrices are spatial averages).

    Args:
        img_a: (B, 3, H, W) display-encoded RGB in [0, 1].
        img_b: (B or 1, 3, H', W') display-encoded RGB in [0, 1].
        extractor: feature extractor, e.g. ``tilegen_mi.features.get_extractor()``.
        scales: image rescale factors.

    Returns:
        (B,) tensor of distances (0 for identical images).
    """
    ga = style_features(img_a, extractor, scales)
    gb = style_features(img_b, extractor, scales)
    return (ga - gb).abs().mean(1)
