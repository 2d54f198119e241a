"""Renderers: the built-in torch flash renderer and the differentiable Mitsuba 3 bridge.

Both take a :class:`~tilegen_mi.maps.material.Material` and return LINEAR radiance (B, 3, H, W) torch
tensors; display images are ``tilegen_mi.maps.color.tonemap(render)``.

- :func:`render_flash` / :class:`FlashRenderer`: the paper's model in torch (fast, deterministic).
- :class:`MitsubaRenderer`: any scene XML (``scenes/``), gradients through ``dr.wrap``.
- :func:`render_tiled`: Mitsuba N x N tiled preview.
- :func:`get_renderer`: ``get_renderer('builtin' | 'mitsuba', **kw)`` -> object called as
  ``r(material, seed=None, light_scale=1.0)``.

Mitsuba itself is imported only when a Mitsuba renderer is created.
"""
from __future__ import annotations

from ..errors import InputError
from .builtin import FLASH_INTENSITY, PLANE_SIZE, FlashRenderer, plane_points, render_flash, shade
from .mitsuba import TEXTURE_ROLES, MitsubaRenderer, render_tiled

RENDERERS = ("builtin", "mitsuba")


def get_renderer(name: str = "builtin", **kw):
    """A renderer object with the common call ``r(material, seed=None, light_scale=1.0) -> (B, 3, H, W)``.

    Args:
        name: ``"builtin"`` (:class:`FlashRenderer`; kw: light_pos, light_intensity, camera_pos, plane_size,
            geometry, min_alpha) or ``"mitsuba"`` (:class:`MitsubaRenderer`; kw: scene, res, spp,
            integrator, seed, scene parameters such as bsdf= / light=).
    """
    if name == "builtin":
        return FlashRenderer(**kw)
    if name == "mitsuba":
        return MitsubaRenderer(**kw)
    raise InputError(f"unknown renderer {name!r}; expected one of {RENDERERS}")


__all__ = ["render_flash", "FlashRenderer", "shade", "plane_points", "FLASH_INTENSITY", "PLANE_SIZE",
           "MitsubaRenderer", "render_tiled", "get_renderer", "TEXTURE_ROLES", "RENDERERS"]
