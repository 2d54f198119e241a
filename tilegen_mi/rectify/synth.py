"""Synthetic phone photos of the marker sheet: a material under the sheet's cut-out, seen by a perspective
camera with the flash at the camera, rendered by Mitsuba 3 (path of the light: camera -> plane -> point
light, the ``direct`` integrator, a box pixel filter).

The plane is one textured rectangle in centimetres (sheet frame: origin at the cut-out centre, x right,
y up, z toward the camera) with the project's ``lambert_ggx`` BSDF inside a ``normalmap``: the sheet's paper
and ink outside the cut-out, the material's maps inside it, each material texel drawn as a ``texels`` x
``texels`` block (nearest filtering), so the material's radiance at the centre of texel (i, j) is what the
rectified renderer (:mod:`tilegen_mi.render.rectified`) gives for pixel (i, j) of the sample square from the
same camera and flash. Used to test :mod:`tilegen_mi.rectify` against known camera poses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..maps.material import Material
from .sheet import DEFAULT_LAYOUT, SheetLayout, rasterise

__all__ = ["PhonePose", "render_marker_photo"]


@dataclass(frozen=True)
class PhonePose:
    """A camera (cm, sheet frame) looking at ``target`` with image-up direction ``up``."""

    camera: tuple
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)


def _composite(material: Material, layout: SheetLayout, marker_cm: float, texels: int, half_extent_cm: float,
               paper: float, ink: float, paper_roughness: float):
    """(albedo (T, T, 3), roughness (T, T, 1), metallic (T, T, 1), normal (T, T, 3) encoded, half side cm)."""
    n = material.size[-1]
    side = layout.sample_side_cm(marker_cm)
    ppc = n * texels / side                       # texture pixels per cm
    pad = int(math.ceil((half_extent_cm - side / 2) * ppc))
    t = n * texels + 2 * pad
    ink_img = rasterise(layout, (t, t), ppc * layout.scale_to(marker_cm), (t / 2, t / 2), ink, paper)
    albedo = np.repeat(ink_img[..., None], 3, -1)
    rough = np.full((t, t, 1), paper_roughness, np.float32)
    metal = np.zeros((t, t, 1), np.float32)
    normal = np.tile(np.array([0.5, 0.5, 1.0], np.float32), (t, t, 1))

    def up(x: torch.Tensor) -> np.ndarray:  # (1, C, n, n) -> (n*texels, n*texels, C)
        a = x.detach()[0].permute(1, 2, 0).float().numpy()
        return np.repeat(np.repeat(a, texels, 0), texels, 1)

    win = slice(pad, pad + n * texels)
    albedo[win, win] = up(material.albedo)
    rough[win, win] = up(material.roughness)
    metal[win, win] = up(material.metallic_or_zero())
    normal[win, win] = up(material.normal() * 0.5 + 0.5)
    return albedo, rough, metal, normal, t / (2 * ppc)


def render_marker_photo(material: Material, pose: PhonePose, marker_cm: float = 1.6,
                        layout: SheetLayout = DEFAULT_LAYOUT, size: tuple = (800, 600), fov_deg: float = 70.0,
                        intensity: float = 1500.0, spp: int = 8, texels: int = 4, half_extent_cm: float = 12.0,
                        paper: float = 0.8, ink: float = 0.03, paper_roughness: float = 0.9, seed: int = 0):
    """Render one flash photo of the sheet over ``material`` (the material fills the cut-out).

    Args:
        material: (1, ...) material; its square maps fill the cut-out.
        pose: the camera (cm, sheet frame); the flash (a point light of radiant intensity ``intensity``
            W/sr in cm units, as the capture layout's ``light_pow``) sits at the camera.
        marker_cm: the printed marker side (the sheet's scale).
        size: (width, height) of the photo; ``fov_deg``: its diagonal field of view.
        spp, texels, half_extent_cm, paper, ink, paper_roughness: render settings (see the module docstring).

    Returns:
        (H, W, 3) float32 linear radiance (not clamped).
    """
    from ..render import mitsuba as _registers  # noqa: F401  (lambert_ggx for every variant set)
    from ..system.backend import mitsuba
    from ..system.threads import mitsuba_io

    mi = mitsuba()
    albedo, rough, metal, normal, half = _composite(material, layout, marker_cm, texels, half_extent_cm, paper,
                                                    ink, paper_roughness)
    to_uv = mi.ScalarTransform4f().translate([0.0, 1.0, 0.0]).scale([1.0, -1.0, 1.0])

    def tex(a):
        return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(a, np.float32)), "raw": True,
                "filter_type": "nearest", "wrap_mode": "clamp", "to_uv": to_uv}

    w, h = (int(v) for v in size)
    with mitsuba_io():
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": float(fov_deg), "fov_axis": "diagonal", "near_clip": 0.1,
                       "far_clip": 1000.0,
                       "to_world": mi.ScalarTransform4f().look_at(origin=list(pose.camera), target=list(pose.target),
                                                                  up=list(pose.up)),
                       "sampler": {"type": "stratified", "sample_count": int(spp), "seed": int(seed)},
                       "film": {"type": "hdrfilm", "width": w, "height": h, "pixel_format": "rgb",
                                "rfilter": {"type": "box"}}},
            "light": {"type": "point", "position": list(pose.camera),
                      "intensity": {"type": "rgb", "value": [float(intensity)] * 3}},
            "sheet": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([half, half, 1.0]),
                      "bsdf": {"type": "normalmap", "use_shadowing_function": False, "normalmap": tex(normal),
                               "bsdf": {"type": "lambert_ggx", "albedo": tex(albedo), "roughness": tex(rough),
                                        "metallic": tex(metal)}}},
        })
    return np.array(mi.render(scene, spp=int(spp)), dtype=np.float32)
