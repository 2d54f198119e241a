"""Multi-photo capture: one material (one latent) fitted to several rectified photos taken from different
camera / light positions (:mod:`.views`), rendered in each photo's geometry with Mitsuba in the loop
(:class:`~tilegen_mi.render.rectified.RectifiedMitsubaRenderer`, or the built-in equivalent).

The optimisation is the one-photo loop of :func:`~tilegen_mi.capture.loop.capture` (same latent
parametrisation, translations, roll-backs, Adam); :class:`PhotoViews` is passed as its ``views`` hook:

- ``renderer``: all V views of the material in one call, (V, 3, N, N), each multiplied by the global light
  scale and a per-photo exposure gain;
- ``loss``: the capture loss (style + 0.1 L1 of 16x16 downsamples) of every photo against its own render,
  summed over the photos;
- ``variables``: ``log(gain)`` of photos 2..V (photo 1 is the reference: gain 1, the global light scale
  absorbs the overall level). With ``exposure="fixed"`` the gains stay at the views' ``gain``.

One step renders and differentiates V views, so its time grows linearly with V (measured in
``docs/multiview.md``).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Optional, Sequence

import torch
import torch.nn as nn

from ..errors import InputError
from ..features import style_features
from ..maps.color import tonemap
from ..maps.resample import resize
from ..shapes import check_shape
from .losses import CaptureLoss, pixel_loss
from .views import View, flash_view

__all__ = ["PhotoViews", "MultiPhotoLoss", "capture_multi", "views_sheet", "photos_and_views", "EXPOSURES"]

EXPOSURES = ("free", "fixed")


class MultiPhotoLoss(nn.Module):
    """One :class:`~tilegen_mi.capture.losses.CaptureLoss` per photo; ``loss(imgs)`` with ``imgs`` (V, 3, H, W)
    returns ``total``, ``style`` and ``l1`` as (V,) tensors (the loop sums them). ``aligned``: the pixel-aligned
    loss of the per-pixel fit (:func:`~tilegen_mi.capture.losses.pixel_loss`) per photo instead."""

    def __init__(self, targets: torch.Tensor, extractor: nn.Module, l1_weight: float, aligned: bool = False):
        super().__init__()
        self.parts = nn.ModuleList([pixel_loss(targets[v:v + 1], extractor) if aligned else
                                    CaptureLoss(targets[v:v + 1], extractor, l1_weight=l1_weight)
                                    for v in range(targets.shape[0])])

    @property
    def target_grams(self) -> torch.Tensor:
        return torch.cat([p.target_grams for p in self.parts], 0)

    def forward(self, imgs: torch.Tensor) -> dict:
        """All photos in one batch: one pass of the style features for the V renders (the same numbers as
        each photo's own :class:`CaptureLoss`, in one extractor call instead of V)."""
        if imgs.shape[0] != len(self.parts):
            raise ValueError(f"expected {len(self.parts)} renders (one per photo), got {imgs.shape[0]}")
        p = self.parts[0]
        if p.style_weight:
            style = (style_features(imgs, p.extractor, p.scales) - self.target_grams).abs().mean(1)
        else:
            style = imgs.new_zeros(imgs.shape[0])
        small = torch.cat([q.target_small for q in self.parts], 0)
        l1 = (p._small(imgs) - small).abs().mean((1, 2, 3))
        return {"total": p.style_weight * style + p.l1_weight * l1, "style": style, "l1": l1}


class PhotoViews:
    """Several photos of one material with their geometries: the ``views`` hook of the capture loop.

    Args:
        photos: (V, 3, H, W) display-encoded rectified photos in [0, 1] (resized to ``size``).
        views: V :class:`~tilegen_mi.capture.views.View` (plane units).
        size: capture resolution N.
        renderer: ``"mitsuba"`` (rectified Mitsuba, default), ``"builtin"``, or a renderer object called as
            ``r(material, seed=None, light_scale=(V,)) -> (V, 3, N, N)``.
        exposure: ``"free"`` (optimise a gain for photos 2..V) or ``"fixed"``.
        **renderer_kw: for :class:`~tilegen_mi.render.rectified.RectifiedMitsubaRenderer` (e.g. ``bsdf=``).
    """

    def __init__(self, photos: torch.Tensor, views: Sequence[View], size: int, renderer="mitsuba",
                 exposure: str = "free", **renderer_kw):
        from ..render.rectified import rectified_renderer

        check_shape(photos, "V,3,H,W", "photos")
        if len(views) != photos.shape[0]:
            raise InputError(f"{photos.shape[0]} photos but {len(views)} geometries: give one --scene per photo or "
                             f"one light_pos per image in --params")
        if exposure not in EXPOSURES:
            raise InputError(f"--exposure must be one of {EXPOSURES}, got {exposure!r}")
        if not torch.isfinite(photos).all():
            raise InputError("a photo contains NaN or Inf")
        self.views = list(views)
        self.size = int(size)
        self.targets = resize(photos.detach().float().clamp(0, 1), self.size, "bilinear").clamp(0, 1)
        if isinstance(renderer, str):
            renderer = rectified_renderer(self.views, renderer, **renderer_kw)
        self.impl = renderer
        nv = len(self.views)
        self.log_gain = torch.zeros(max(nv - 1, 0), requires_grad=(exposure == "free" and nv > 1))
        self.exposure = exposure

    def gains(self) -> torch.Tensor:
        """(V,) per-photo exposure multipliers (photo 1: 1)."""
        return torch.cat([torch.ones(1), self.log_gain.exp()])

    def renderer(self, material, seed=None, light_scale=1.0) -> torch.Tensor:
        return self.impl(material, seed=seed, light_scale=torch.as_tensor(light_scale) * self.gains())

    def loss(self, extractor: nn.Module, l1_weight: float, aligned: bool = False) -> MultiPhotoLoss:
        return MultiPhotoLoss(self.targets, extractor, l1_weight, aligned)

    def variables(self) -> list:
        return [self.log_gain] if self.log_gain.requires_grad else []


def capture_multi(photos: torch.Tensor, views: Sequence[View], cls: str, pattern: Optional[torch.Tensor] = None,
                  generator=None, options=None, renderer="mitsuba", exposure: str = "free",
                  renderer_kw: Optional[dict] = None, **overrides):
    """Capture one tileable material from several rectified photos (see the module docstring).

    Args:
        photos: (V, 3, H, W) display-encoded photos (square), V >= 1.
        views: their geometries.
        cls, pattern, generator, options, **overrides: as :func:`~tilegen_mi.capture.loop.capture`.
        renderer: ``"mitsuba"``, ``"builtin"`` or a renderer object (see :class:`PhotoViews`).
        exposure: ``"free"`` or ``"fixed"`` per-photo gains.

    Returns:
        The loop's :class:`~tilegen_mi.capture.options.CaptureResult` with ``render`` (V, 3, N, N) and
        ``target`` (V, 3, N, N); ``material.meta`` holds ``views`` and ``exposure_gains``.
    """
    from .loop import capture
    from .options import CaptureOptions

    options = dataclasses.replace(options or CaptureOptions(), **overrides).validate()
    pv = PhotoViews(photos, views, options.size, renderer=renderer, exposure=exposure, **(renderer_kw or {}))
    res = capture(photos[:1], cls, pattern=pattern, generator=generator, options=options, views=pv)
    gains = [float(g) for g in pv.gains().detach()]
    meta = dict(res.material.meta, views=[v.to_dict() for v in pv.views], exposure_gains=gains)
    res.final["per_photo_style"] = [float(h) for h in _per_photo(res, pv)]
    return dataclasses.replace(res, material=res.material.replace(meta=meta), target=pv.targets)


def _per_photo(res, pv: PhotoViews) -> torch.Tensor:
    from ..features import get_extractor, style_distance_to

    ex = get_extractor(res.options.extractor, weights=res.options.vgg_weights)
    with torch.no_grad():
        loss = MultiPhotoLoss(pv.targets, ex, res.options.l1_weight)
        return style_distance_to(tonemap(res.render), loss.target_grams, ex)


def views_sheet(photos: torch.Tensor, renders: torch.Tensor) -> torch.Tensor:
    """A (1, 3, V*N, 3*N) display image: per photo one row ``photo | re-render | 4 x |difference|``.

    Args:
        photos: (V, 3, N, N) display photos. renders: (V, 3, N, N) LINEAR renders.
    """
    disp = tonemap(renders.detach()).clamp(0, 1)
    ph = resize(photos.detach().float(), disp.shape[-1], "bilinear").clamp(0, 1)
    rows = [torch.cat([ph[v], disp[v], ((disp[v] - ph[v]).abs() * 4).clamp(0, 1)], 2) for v in range(ph.shape[0])]
    return torch.cat(rows, 1)[None]


# ------------------------------------------------------------------------------------------------
# photos and their geometries from the command line (used by tilegen_mi.capture.pipeline)
# ------------------------------------------------------------------------------------------------
def photos_and_views(photo_args: Sequence[str], scenes: Optional[Sequence[str]], params: Optional[str]):
    """(photo paths, views) from the command line: a MaterialGAN folder, photos with ``--params``, or photos
    with one ``--scene`` each (no geometry at all: every photo is a co-located flash photo)."""
    from .views import load_capture_folder, view_from_scene, views_from_params

    if len(photo_args) == 1 and os.path.isdir(photo_args[0]):
        if params is not None or scenes:
            raise InputError(f"{photo_args[0]} is a capture folder with its own parameters.json; drop --params/--scene")
        return load_capture_folder(photo_args[0])
    paths = [Path(p) for p in photo_args]
    if params is not None and scenes:
        raise InputError("give either --scene (one per photo) or --params, not both")
    if params is not None:
        views = views_from_params(params, n_images=len(paths), names=[p.name for p in paths])
        return paths, views
    if scenes:
        if len(scenes) != len(paths):
            raise InputError(f"--scene given {len(scenes)} times for {len(paths)} photos; give one scene per photo")
        return paths, [view_from_scene(s, name=p.name) for s, p in zip(scenes, paths)]
    return paths, [flash_view(p.name) for p in paths]
