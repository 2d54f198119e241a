"""The built-in differentiable flash renderer (pure torch): the paper's planar, co-located flash model.

Geometry (defaults follow the paper): a square plane of side ``plane_size = 4`` at z = 0, centred at the
origin, seen from ``camera_pos = (0, 0, 4)`` with a point light at ``light_pos = (0, 0, 4)`` of radiant
intensity ``light_intensity = 16*pi`` (W/sr, per RGB channel). The material's pixel (i, j) is the plane point
``x = ((j + 0.5)/W - 0.5) * size``, ``y = -((i + 0.5)/H - 0.5) * size`` (image rows map to -y, columns to +x),
and each pixel is shaded once at that point (no pixel-footprint integration).

Shading model (identical to the ``lambert_ggx`` BSDF registered for Mitsuba in :mod:`.mitsuba_bsdf`)::

    f   = (1 - metallic) * albedo / pi + D * G * F / (4 (n.l)(n.v))
    L   = f * (n.l) * I / d^2 * light_scale
    alpha = max(roughness^2, min_alpha)
    D   = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2)                      (GGX / Trowbridge-Reitz)
    G   = G1(n.l) G1(n.v),  G1(c) = 2c / (c + sqrt(alpha^2 + (1 - alpha^2) c^2))   (separable Smith GGX)
          or, with ``geometry="schlick"``, G1(c) = c / (c (1 - k) + k), k = alpha / 2 (the reference code)
    F   = F0 + (1 - F0)(1 - v.h)^5,  F0 = lerp(0.04, albedo, metallic)        (Schlick)

``n`` is the tangent-space normal from :meth:`Material.normal` (OpenGL convention: +x right, +y up in the
image), which equals the world-space normal of the plane. Output is LINEAR radiance; use
:func:`tilegen_mi.maps.color.tonemap` for display.
"""
from __future__ import annotations

import math
from typing import Sequence, Union

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import InputError
from ..maps.material import Material

Vec3 = Union[Sequence[float], torch.Tensor]

FLASH_INTENSITY = 16.0 * math.pi
"""Radiant intensity of the paper's flash: a white Lambertian centre pixel renders as its albedo."""
PLANE_SIZE = 4.0
CAMERA_POS = (0.0, 0.0, 4.0)
MIN_ALPHA = 1e-3
GEOMETRY_TERMS = ("smith_ggx", "schlick")


def plane_points(h: int, w: int, size: float = PLANE_SIZE, device=None, dtype=torch.float32) -> torch.Tensor:
    """World positions of the pixel centres of an (h, w) image on the z = 0 plane.

    Returns:
        (1, 3, h, w) tensor; x grows with the column, y decreases with the row, z = 0.
    """
    xs = ((torch.arange(w, device=device, dtype=dtype) + 0.5) / w - 0.5) * size
    ys = -((torch.arange(h, device=device, dtype=dtype) + 0.5) / h - 0.5) * size
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy, torch.zeros_like(xx)], dim=0).unsqueeze(0)


def _vec(v: Vec3, batch: int, device, dtype) -> torch.Tensor:
    """(3,) or (B, 3) -> (B or 1, 3, 1, 1)."""
    t = torch.as_tensor(v, device=device, dtype=dtype)
    if t.ndim == 1:
        if t.shape[0] != 3:
            raise ValueError(f"expected a 3-vector, got shape {tuple(t.shape)}")
        return t.view(1, 3, 1, 1)
    if t.ndim == 2 and t.shape[1] == 3 and t.shape[0] in (1, batch):
        return t.view(-1, 3, 1, 1)
    raise ValueError(f"expected a 3-vector or a (B, 3) tensor with B={batch}, got shape {tuple(t.shape)}")


def _per_batch(v, batch: int, device, dtype, name: str, channels=(1,)) -> torch.Tensor:
    """Scalar, (B,), (3,) or (B, 3) -> broadcastable (B or 1, C, 1, 1)."""
    t = torch.as_tensor(v, device=device, dtype=dtype)
    if t.ndim == 0:
        return t.view(1, 1, 1, 1)
    if t.ndim == 1 and t.shape[0] == batch:
        return t.view(batch, 1, 1, 1)
    if 3 in channels and t.ndim == 1 and t.shape[0] == 3:
        return t.view(1, 3, 1, 1)
    if 3 in channels and t.ndim == 2 and t.shape == (batch, 3):
        return t.view(batch, 3, 1, 1)
    if t.ndim == 4 and t.shape[0] in (1, batch) and t.shape[2:] == (1, 1):
        return t
    raise ValueError(f"{name}: expected a scalar or a per-batch (B={batch},) tensor, got shape {tuple(t.shape)}")


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(dim=1, keepdim=True)


def shade(normal: torch.Tensor, albedo: torch.Tensor, roughness: torch.Tensor, metallic: torch.Tensor,
          wi: torch.Tensor, wl: torch.Tensor, geometry: str = "smith_ggx", min_alpha: float = MIN_ALPHA
          ) -> torch.Tensor:
    """Cosine-weighted BSDF value ``f * (n.l)`` for unit vectors (all (B, C, H, W), channels first).

    Args:
        normal: (B, 3, H, W) unit shading normals.
        albedo: (B, 3, H, W) linear base colour in [0, 1].
        roughness: (B, 1, H, W) in [0, 1] (alpha = roughness**2).
        metallic: (B, 1, H, W) in [0, 1].
        wi: (B|1, 3, H, W) unit direction towards the camera.
        wl: (B|1, 3, H, W) unit direction towards the light.
        geometry: ``"smith_ggx"`` (separable Smith for GGX, as in Mitsuba) or ``"schlick"`` (k = alpha/2).
        min_alpha: lower clamp on alpha (keeps D finite for roughness 0).

    Returns:
        (B, 3, H, W) ``f * max(n.l, 0)``; zero where the camera or light is below the shading normal.
    """
    if geometry not in GEOMETRY_TERMS:
        raise InputError(f"geometry must be one of {GEOMETRY_TERMS}, got {geometry!r}")
    n_l = _dot(normal, wl)
    n_v = _dot(normal, wi)
    active = (n_l > 0) & (n_v > 0)
    n_l = n_l.clamp_min(1e-6)
    n_v = n_v.clamp_min(1e-6)
    h = F.normalize(wi + wl, dim=1, eps=1e-12)
    n_h = _dot(normal, h).clamp(0.0, 1.0)
    v_h = _dot(wi, h).clamp(0.0, 1.0)

    alpha = (roughness * roughness).clamp_min(min_alpha)
    a2 = alpha * alpha
    D = a2 / (math.pi * (n_h * n_h * (a2 - 1.0) + 1.0) ** 2)
    if geometry == "smith_ggx":
        def g1(c):
            return 2.0 * c / (c + torch.sqrt(a2 + (1.0 - a2) * c * c))
    else:
        k = alpha * 0.5

        def g1(c):
            return c / (c * (1.0 - k) + k)
    G = g1(n_l) * g1(n_v)
    f0 = 0.04 + (albedo - 0.04) * metallic
    Fr = f0 + (1.0 - f0) * (1.0 - v_h) ** 5
    spec = D * G * Fr / (4.0 * n_l * n_v)
    diff = (1.0 - metallic) * albedo / math.pi
    return torch.where(active, (diff + spec) * n_l, torch.zeros((), dtype=albedo.dtype, device=albedo.device))


def render_flash(material: Material, light_scale: float | torch.Tensor = 1.0, *,
                 light_pos: Vec3 = CAMERA_POS, light_intensity: float | Vec3 | torch.Tensor = FLASH_INTENSITY,
                 camera_pos: Vec3 = CAMERA_POS, plane_size: float = PLANE_SIZE, normal: torch.Tensor | None = None,
                 geometry: str = "smith_ggx", min_alpha: float = MIN_ALPHA) -> torch.Tensor:
    """Render a material under a point light with the paper's flash model (differentiable, batched).

    Args:
        material: a :class:`Material`; its ``height_scale`` (float or (B,) tensor, may require grad) sets
            the normal intensity.
        light_scale: multiplier on the light, scalar or (B,) tensor (differentiable).
        light_pos: (3,) or (B, 3) light position; co-located with the camera by default.
        light_intensity: radiant intensity in W/sr, scalar or RGB (3,) / (B, 3).
        camera_pos: (3,) or (B, 3) pinhole position (orthographic effects are not modelled: the view
            direction is computed per pixel from this point).
        plane_size: side length of the square plane the image covers.
        normal: optional (B, 3, H, W) unit normals overriding ``material.normal()``.
        geometry: shadowing-masking term, see :func:`shade`.
        min_alpha: lower clamp on GGX alpha.

    Returns:
        (B, 3, H, W) linear radiance (not clamped; tonemap separately).
    """
    if not isinstance(material, Material):
        raise TypeError(f"render_flash expects a Material, got {type(material).__name__}")
    B = material.batch
    H, W = material.size
    dev, dt = material.albedo.device, material.albedo.dtype
    n = material.normal() if normal is None else normal
    if n.shape != (B, 3, H, W):
        raise ValueError(f"normal must have shape {(B, 3, H, W)}, got {tuple(n.shape)}")
    p = plane_points(H, W, plane_size, device=dev, dtype=dt)
    cam = _vec(camera_pos, B, dev, dt)
    lp = _vec(light_pos, B, dev, dt)
    to_cam = cam - p
    to_light = lp - p
    d2 = _dot(to_light, to_light)
    wi = to_cam / _dot(to_cam, to_cam).sqrt()
    wl = to_light / d2.sqrt()
    fcos = shade(n, material.albedo, material.roughness, material.metallic_or_zero(), wi, wl,
                 geometry=geometry, min_alpha=min_alpha)
    intensity = _per_batch(light_intensity, B, dev, dt, "light_intensity", channels=(1, 3))
    scale = _per_batch(light_scale, B, dev, dt, "light_scale")
    return fcos * (intensity * scale / d2)


class FlashRenderer(nn.Module):
    """:func:`render_flash` as an ``nn.Module`` with the geometry stored as buffers (moves with ``.to()``).

    Call signature is shared with :class:`tilegen_mi.render.MitsubaRenderer`:
    ``renderer(material, seed=None, light_scale=1.0) -> (B, 3, H, W)`` linear radiance (``seed`` is
    accepted and ignored: this renderer is deterministic).
    """

    def __init__(self, light_pos: Vec3 = CAMERA_POS, light_intensity: float | Vec3 = FLASH_INTENSITY,
                 camera_pos: Vec3 = CAMERA_POS, plane_size: float = PLANE_SIZE, geometry: str = "smith_ggx",
                 min_alpha: float = MIN_ALPHA):
        super().__init__()
        if geometry not in GEOMETRY_TERMS:
            raise InputError(f"geometry must be one of {GEOMETRY_TERMS}, got {geometry!r}")
        self.register_buffer("light_pos", torch.as_tensor(light_pos, dtype=torch.float32).clone())
        self.register_buffer("camera_pos", torch.as_tensor(camera_pos, dtype=torch.float32).clone())
        self.register_buffer("light_intensity", torch.as_tensor(light_intensity, dtype=torch.float32).clone())
        self.plane_size = float(plane_size)
        self.geometry = geometry
        self.min_alpha = float(min_alpha)

    def forward(self, material: Material, seed: int | None = None,
                light_scale: float | torch.Tensor = 1.0) -> torch.Tensor:
        del seed  # deterministic
        return render_flash(material, light_scale, light_pos=self.light_pos, camera_pos=self.camera_pos,
                            light_intensity=self.light_intensity, plane_size=self.plane_size,
                            geometry=self.geometry, min_alpha=self.min_alpha)

    def extra_repr(self) -> str:
        return (f"light_pos={self.light_pos.tolist()}, camera_pos={self.camera_pos.tolist()}, "
                f"intensity={self.light_intensity.tolist()}, plane_size={self.plane_size}, "
                f"geometry={self.geometry!r}")
