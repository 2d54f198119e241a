"""Rectified-view rendering: the material plane as seen from any camera position, resampled onto the plane.

A *rectified* photo has one pixel per plane point: pixel (i, j) shows the fixed point
``x_ij = ((j + 0.5)/W - 0.5) * size, -((i + 0.5)/H - 0.5) * size, 0`` (the flash renderer's
:func:`~tilegen_mi.render.builtin.plane_points`), seen from its own direction toward the camera position
``c`` and lit by a point light at ``l`` of radiant intensity ``I``::

    L(x) = f(x; wi = (c - x)/|c - x|, wo = (l - x)/|l - x|) * (n . wo) * I / |l - x|^2

A phone photo taken from ``c`` and warped (homography) onto the plane's square is such an image; for the
co-located camera/light at (0, 0, 4) it is exactly the flash scene's perspective image.

Two implementations, same call ``r(material, seed=None, light_scale=1.0) -> (B * V, 3, H, W)`` (the ``V``
views of each batch item, view-major within an item):

- :class:`RectifiedRenderer` (built-in, torch): :func:`~tilegen_mi.render.builtin.render_flash` with the
  view's camera and light (that renderer already shades each plane point from the camera position).
- :class:`RectifiedMitsubaRenderer`: Mitsuba 3 in the loop. The flash scene (any ``bsdf=``) is loaded once;
  for every view and pixel a ray from ``c`` to ``x_ij`` is intersected with the plane
  (``scene.ray_intersect``: Mitsuba's UVs, frames and the ``normalmap`` perturbation), and the plane's BSDF
  plugin is evaluated there with ``wo`` toward the light (``bsdf.eval`` returns ``f * cos``) times
  ``I / d^2``. The evaluation runs inside ``dr.wrap`` so gradients reach every torch map, ``height_scale``
  and ``light_scale``; it is deterministic (no sampling: one shading point per pixel, as the built-in).

A *view* is any object with ``camera_pos`` (3,), ``light`` (3,: the light position) and ``intensity``
(scalar or RGB, W/sr), e.g. :class:`tilegen_mi.capture.views.View`; a view may also carry ``gain`` (a fixed
exposure multiplier, default 1).
"""
from __future__ import annotations

import torch
import torch.nn as nn

from ..errors import InputError
from ..maps.material import Material
from .builtin import PLANE_SIZE, render_flash
from .mitsuba import MitsubaRenderer

__all__ = ["RectifiedRenderer", "RectifiedMitsubaRenderer", "rectified_renderer", "view_geometry"]


def view_geometry(view) -> tuple[list[float], list[float], list[float]]:
    """(camera position, light position, RGB intensity) of a view, as plain float lists."""
    try:
        cam = [float(v) for v in view.camera_pos]
        light = getattr(view, "light", None)
        light = cam if light is None else [float(v) for v in light]
        inten = view.intensity
        inten = [float(inten)] * 3 if isinstance(inten, (int, float)) else [float(v) for v in inten]
    except (AttributeError, TypeError) as e:
        raise InputError(f"not a view (needs camera_pos, light and intensity): {view!r}") from e
    if len(cam) != 3 or len(light) != 3 or len(inten) != 3:
        raise InputError(f"view {view!r}: camera/light positions must be 3-vectors and the intensity a scalar or RGB")
    if cam[2] <= 0 or light[2] <= 0:
        raise InputError(f"view {view!r}: camera and light must be above the material plane (z > 0)")
    return cam, light, inten


def _set_views(renderer, views, plane_size: float) -> None:
    """Store ``views`` (one or a sequence), their geometry and fixed gains on a rectified renderer."""
    renderer.views = list(views) if isinstance(views, (list, tuple)) else [views]
    if not renderer.views:
        raise InputError(f"{type(renderer).__name__} needs at least one view")
    renderer.geom = [view_geometry(v) for v in renderer.views]
    renderer.view_gain = [float(getattr(v, "gain", 1.0)) for v in renderer.views]
    renderer.plane_size = float(plane_size)


def _gains(light_scale, n: int) -> torch.Tensor:
    """light_scale (scalar, (1,), or (n,)) -> (n,) tensor (keeps the graph)."""
    ls = torch.as_tensor(light_scale, dtype=torch.float32).reshape(-1)
    if ls.shape[0] == 1:
        return ls.expand(n)
    if ls.shape[0] != n:
        raise ValueError(f"light_scale must be a scalar or have one value per view ({n}), got {tuple(ls.shape)}")
    return ls


class RectifiedRenderer(nn.Module):
    """Built-in (torch) rectified renderer for a list of views.

    Args:
        views: one view or a sequence of views (see the module docstring).
        plane_size: side of the material square (4).
        geometry, min_alpha: as :func:`~tilegen_mi.render.builtin.render_flash`.

    Call:
        ``r(material, seed=None, light_scale=1.0)``: ``light_scale`` is a scalar or one value per view;
        returns (B * V, 3, H, W) linear radiance.
    """

    def __init__(self, views, plane_size: float = PLANE_SIZE, geometry: str = "smith_ggx", min_alpha: float = 1e-3):
        super().__init__()
        _set_views(self, views, plane_size)
        self.geometry = geometry
        self.min_alpha = float(min_alpha)

    def forward(self, material: Material, seed: int | None = None, light_scale=1.0) -> torch.Tensor:
        del seed
        g = _gains(light_scale, len(self.views))
        out = []
        for b in range(material.batch):
            mb = material if material.batch == 1 else material.map_tensors(lambda t: t[b:b + 1])
            for v, (cam, light, inten) in enumerate(self.geom):
                out.append(render_flash(mb, g[v] * self.view_gain[v], light_pos=light, camera_pos=cam,
                                        light_intensity=inten, plane_size=self.plane_size,
                                        geometry=self.geometry, min_alpha=self.min_alpha))
        return torch.cat(out, 0)


class RectifiedMitsubaRenderer(MitsubaRenderer):
    """Mitsuba 3 rectified renderer for a list of views (see the module docstring).

    Args:
        views: one view or a sequence of views.
        res: ``None`` (the material's resolution; default) or a fixed side.
        scene: the plane scene (default the flash scene; its camera and lights are not used).
        plane_size: side of the material square in the scene (4 for the shipped scenes).
        **kw: passed to :class:`~tilegen_mi.render.mitsuba.MitsubaRenderer` (``bsdf=``, ``wrap=``,
            ``filter=``, ``variant=``...).

    Call:
        ``r(material, seed=None, light_scale=1.0) -> (B * V, 3, H, W)``; ``light_scale`` is a scalar or one
        (differentiable) value per view.
    """

    def __init__(self, views, res: int | None = None, scene=None, plane_size: float = PLANE_SIZE, **kw):
        _set_views(self, views, plane_size)
        kw.setdefault("spp", 1)
        super().__init__(scene, res=res, **kw)

    def _set_film(self, size_wh) -> None:  # the film is not used: rays are generated per plane point
        self._film_size = tuple(int(v) for v in size_wh)

    def _make_wrapped(self):
        mi, dr = self.mi, self.dr
        keys = list(self.texture_keys)
        params, scene = self.params, self.scene
        size = self.plane_size
        nv = len(self.geom)
        cams = [mi.Float([g[0][k] for g in self.geom]) for k in range(3)]
        lights = [mi.Float([g[1][k] for g in self.geom]) for k in range(3)]
        inten = [mi.Float([g[2][k] for g in self.geom]) for k in range(3)]

        @dr.wrap(source="torch", target="drjit")
        def render_op(textures, gains, h, w):
            for k, t in zip(keys, textures):
                params[k] = t
            params.update()
            n = h * w
            idx = dr.arange(mi.UInt32, nv * n)
            v = idx // n
            pix = idx - v * n
            i = pix // w
            j = pix - i * w
            x = ((mi.Float(j) + 0.5) / w - 0.5) * size
            y = -((mi.Float(i) + 0.5) / h - 0.5) * size
            p = mi.Point3f(x, y, 0.0)
            c = mi.Point3f(*(dr.gather(mi.Float, a, v) for a in cams))
            lp = mi.Point3f(*(dr.gather(mi.Float, a, v) for a in lights))
            ray = mi.Ray3f(c, dr.normalize(p - c))
            si = scene.ray_intersect(ray)
            to_l = lp - si.p
            d2 = dr.squared_norm(to_l)
            wo = si.to_local(to_l / dr.sqrt(d2))
            ctx = mi.BSDFContext()
            f = si.bsdf().eval(ctx, si, wo, si.is_valid())
            g = dr.gather(mi.Float, gains.array, v)
            rgb = mi.Color3f(*(dr.gather(mi.Float, a, v) for a in inten))
            val = dr.select(si.is_valid(), f * rgb * (g / d2), 0.0)
            return mi.TensorXf(dr.ravel(val), shape=(nv, h, w, 3))

        return render_op

    def __call__(self, material: Material, seed: int | None = None, light_scale=1.0) -> torch.Tensor:
        if not isinstance(material, Material):
            raise TypeError(f"RectifiedMitsubaRenderer expects a Material, got {type(material).__name__}")
        del seed  # deterministic
        H, W = material.size
        if self.res is not None and (H, W) != (self.res, self.res):
            raise InputError(f"material is {W}x{H} but this renderer was made for res={self.res}; use res=None")
        g = _gains(light_scale, len(self.views)) * torch.tensor(self.view_gain)
        g = g.to(device="cpu", dtype=torch.float32).contiguous()
        normal = material.normal() if any(r == "normal" for r, _ in self.texture_keys.values()) else None
        out = []
        for b in range(material.batch):
            img = self._wrapped(self.textures_for(material, b, normal), g, int(H), int(W))
            out.append(img.permute(0, 3, 1, 2))
        return torch.cat(out, 0).to(material.device)

    def __repr__(self) -> str:
        return f"RectifiedMitsubaRenderer(views={len(self.views)}, scene={str(self.scene_path)!r}, params={self.scene_params})"


def rectified_renderer(views, kind: str = "mitsuba", **kw):
    """``RectifiedMitsubaRenderer(views, **kw)`` (``kind="mitsuba"``) or ``RectifiedRenderer(views, **kw)``
    (``"builtin"``)."""
    if kind == "mitsuba":
        return RectifiedMitsubaRenderer(views, **kw)
    if kind == "builtin":
        return RectifiedRenderer(views, **kw)
    raise InputError(f"unknown renderer {kind!r}; expected 'mitsuba' or 'builtin'")
