"""Training augmentations of the paper's reference data pipeline, deterministic given a generator.

Per class (reference-code table): hue jitter of the albedo, power ("gamma") jitter on height and
roughness, one joint circular roll of all maps and the pattern, and 90° rotations where the class allows
(all but tile). Metallic is never jittered. All operations keep exact periodicity.
"""
from __future__ import annotations

import torch

from ..classes import get_class

__all__ = ["augment", "rgb_to_hsv", "hsv_to_rgb", "hue_shift"]


def rgb_to_hsv(rgb: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) RGB in [0, 1] -> HSV with hue in [0, 1)."""
    r, g, b = rgb.unbind(-3)
    mx, _ = rgb.max(-3)
    mn, _ = rgb.min(-3)
    d = mx - mn
    safe = torch.where(d > 0, d, torch.ones_like(d))
    h = torch.where(mx == r, (g - b) / safe, torch.where(mx == g, 2 + (b - r) / safe, 4 + (r - g) / safe))
    h = torch.where(d > 0, torch.remainder(h / 6, 1.0), torch.zeros_like(h))
    s = torch.where(mx > 0, d / torch.where(mx > 0, mx, torch.ones_like(mx)), torch.zeros_like(mx))
    return torch.stack([h, s, mx], -3)


def hsv_to_rgb(hsv: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`rgb_to_hsv`."""
    h, s, v = hsv.unbind(-3)
    k = lambda n: torch.remainder(n + h * 6, 6)  # noqa: E731
    f = lambda n: v - v * s * (torch.minimum(k(n), 4 - k(n)).clamp(0, 1))  # noqa: E731
    return torch.stack([f(5), f(3), f(1)], -3)


def hue_shift(albedo: torch.Tensor, shift: float | torch.Tensor) -> torch.Tensor:
    """Rotate the hue of linear albedo (..., 3, H, W) by ``shift`` (fraction of the hue circle).

    The shift is applied to the display-encoded (gamma 2.2) colour, then decoded back to linear.
    """
    disp = albedo.clamp(0, 1) ** (1 / 2.2)
    hsv = rgb_to_hsv(disp)
    shift = torch.as_tensor(shift, dtype=albedo.dtype)
    while shift.ndim < hsv.ndim - 3:
        shift = shift.unsqueeze(-1)
    h = torch.remainder(hsv[..., 0, :, :] + shift.reshape(shift.shape + (1, 1)), 1.0)
    out = hsv_to_rgb(torch.stack([h, hsv[..., 1, :, :], hsv[..., 2, :, :]], -3))
    return out.clamp(0, 1) ** 2.2


def augment(cls: str, maps: torch.Tensor, pattern: torch.Tensor | None, g: torch.Generator,
            roll: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Augment one sample.

    Args:
        cls: material class (selects the ranges :attr:`tilegen_mi.classes.MaterialClass.augment`).
        maps: (C, H, W) channels [albedo(3, linear), height, roughness(, metallic)] in [0, 1].
        pattern: (P, H, W) or None; rolled and rotated together with the maps.
        g: generator (the result is a deterministic function of its state).
        roll: apply the joint random circular translation.

    Returns:
        (maps, pattern) with the same shapes (H == W required when rotating).
    """
    cfg = get_class(cls).augment
    maps = maps.clone()
    u = torch.rand(4, generator=g)
    maps[0:3] = hue_shift(maps[0:3], (u[0].item() * 2 - 1) * cfg["hue"])
    lo, hi = cfg["power"]
    gh = lo + (hi - lo) * u[1].item()
    gr = lo + (hi - lo) * u[2].item()
    maps[3] = maps[3].clamp(0, 1) ** gh
    maps[4] = maps[4].clamp(0, 1) ** gr
    H, W = maps.shape[-2:]
    if roll:
        dy = int(torch.randint(0, H, (1,), generator=g))
        dx = int(torch.randint(0, W, (1,), generator=g))
        maps = torch.roll(maps, (dy, dx), dims=(-2, -1))
        if pattern is not None:
            pattern = torch.roll(pattern, (dy, dx), dims=(-2, -1))
    if cfg["rotate"] and H == W:
        k = int(torch.randint(0, 4, (1,), generator=g))
        if k:
            maps = _rot90_maps(maps, k)
            if pattern is not None:
                pattern = torch.rot90(pattern, k, dims=(-2, -1))
    return maps.contiguous(), (pattern.contiguous() if pattern is not None else None)


def _rot90_maps(maps: torch.Tensor, k: int) -> torch.Tensor:
    # Height is a scalar field, so rotating the map rotates the relief (and its normals) consistently.
    return torch.rot90(maps, k, dims=(-2, -1))
