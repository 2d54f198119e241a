"""Metal: brushed, scratched, hammered, galvanised, painted-and-worn or rusty, with a metallic map."""
from __future__ import annotations

import math

import torch

from .. import noise as N
from ..noise import choice, randint, smoothstep, uniform
from .common import fine_noise, jitter_color, noise_fields

__all__ = ["metal"]


_METAL_COLORS = {  # display-encoded F0 colours
    "steel": (0.78, 0.78, 0.78), "aluminium": (0.90, 0.90, 0.91), "iron": (0.70, 0.69, 0.68),
    "gold": (1.0, 0.86, 0.57), "copper": (0.97, 0.80, 0.72), "brass": (0.95, 0.86, 0.62),
    "zinc": (0.82, 0.83, 0.85),
}
_PAINT_COLORS = [(0.08, 0.08, 0.08), (0.20, 0.35, 0.25), (0.20, 0.28, 0.45), (0.75, 0.72, 0.62),
                 (0.60, 0.12, 0.10), (0.85, 0.85, 0.82), (0.35, 0.35, 0.35)]


def _scratches(g, res, K, dominant=None):
    ang = (torch.rand(K, generator=g) * math.pi) if dominant is None else (
        dominant + (torch.rand(K, generator=g) - 0.5) * 0.5)
    fs = N.feature_scale()
    length = (0.05 + 0.4 * torch.rand(K, generator=g)) * res * fs
    mid = torch.rand(K, 2, generator=g) * res
    d = torch.stack([torch.sin(ang), torch.cos(ang)], -1) * (length / 2)[:, None]
    w = (0.0008 + 0.002 * torch.rand(K, generator=g)) * res * fs
    w = w.clamp(min=0.4)
    strength = 0.3 + 0.7 * torch.rand(K, generator=g)
    acc = N.draw_strokes(res, mid - d, mid + d, w, strength, taper_pow=0.5, width_taper=0.0)
    return acc


def metal(g: torch.Generator, res: int) -> dict:
    """Metal: brushed, scratched, hammered, galvanised, painted-and-worn or rusty; also a metallic map."""
    kind = choice(g, ["brushed", "scratched", "hammered", "galvanized", "painted", "rusty"],
                  [0.16, 0.16, 0.12, 0.12, 0.22, 0.22])
    metal_name = choice(g, list(_METAL_COLORS), [0.3, 0.2, 0.2, 0.06, 0.08, 0.06, 0.1])
    mcol = torch.tensor(jitter_color(g, _METAL_COLORS[metal_name], 0.02, 0.08)).view(3, 1, 1) * uniform(g, 0.7, 1.0)
    n = noise_fields(g, res, 3, beta=1.3, fmin=1)
    one = torch.ones(res, res)
    metallic = one.clone()
    if kind == "brushed":
        ang = choice(g, [0.0, math.pi / 2, uniform(g, 0, math.pi)])
        br = N.directional_noise(g, res, ang, along=uniform(g, 0.5, 2.0), across=uniform(g, 50.0, 120.0),
                                 beta=0.3)[0]
        depth = uniform(g, 0.02, 0.08)
        disp = mcol * (1 + 0.03 * br + 0.03 * n[0])
        height = 0.5 + depth * br
        rough = uniform(g, 0.15, 0.45) + 0.02 * br + 0.03 * n[1]
    elif kind == "scratched":
        s = _scratches(g, res, N.scaled_count(randint(g, 20, 150), 3, power=2), None if uniform(g, 0, 1) < 0.6 else uniform(g, 0, math.pi))
        disp = mcol * (1 + 0.04 * n[0]) * (1 - 0.15 * s)
        height = 0.6 - uniform(g, 0.06, 0.25) * s + 0.03 * n[1]
        rough = uniform(g, 0.15, 0.4) + 0.25 * s + 0.05 * n[1]
    elif kind == "hammered":
        w = N.worley(g, res, randint(g, 12, 64), jitter=0.9)
        dimple = w["f1"] ** 2
        disp = mcol * (1 + 0.03 * n[0])
        height = 0.4 + uniform(g, 0.1, 0.4) * dimple.clamp(0, 1) + 0.02 * n[1]
        rough = uniform(g, 0.15, 0.4) + 0.04 * n[1]
    elif kind == "galvanized":
        w = N.worley(g, res, randint(g, 6, 16), jitter=1.0)
        cell = torch.rand(w["n"], generator=g)[w["id"]]
        disp = mcol * (0.75 + 0.35 * cell) * (1 + 0.03 * n[0])
        height = 0.5 + 0.03 * cell + 0.02 * n[1]
        rough = uniform(g, 0.15, 0.3) + 0.45 * cell * uniform(g, 0.5, 1.0)
    elif kind == "painted":
        paint = torch.tensor(jitter_color(g, choice(g, _PAINT_COLORS), 0.04, 0.15)).view(3, 1, 1)
        wear_n = N.fbm(g, res, beta=uniform(g, 1.2, 1.8), fmin=1)[0] + 0.4 * n[2]
        thr = uniform(g, 0.6, 1.8)
        bare = smoothstep(thr, thr + 0.15, wear_n)           # 1 where paint is worn off
        metallic = bare
        disp = paint * (1 + 0.04 * n[0]) * (1 - bare) + mcol * (0.85 + 0.05 * n[1]) * bare
        height = 0.6 - 0.2 * bare + 0.03 * n[1]
        rough = (uniform(g, 0.3, 0.75) + 0.04 * n[1]) * (1 - bare) + uniform(g, 0.2, 0.45) * bare
    else:  # rusty
        rust_n = N.fbm(g, res, beta=uniform(g, 1.0, 1.6), fmin=1)[0]
        thr = uniform(g, 0.0, 1.6)
        rust = smoothstep(thr - 0.3, thr + 0.3, rust_n + 0.3 * fine_noise(g, res, 32))
        rcol = torch.tensor(jitter_color(g, choice(g, [(0.40, 0.24, 0.14), (0.50, 0.33, 0.20),
                                                        (0.30, 0.20, 0.13), (0.62, 0.50, 0.38)]), 0.03,
                                          0.2)).view(3, 1, 1)
        grit = fine_noise(g, res, 40)
        metallic = 1 - rust
        disp = mcol * (0.7 + 0.05 * n[0]) * (1 - rust) + rcol * (1 + 0.2 * grit) * rust
        height = 0.45 + 0.15 * rust + 0.08 * rust * grit + 0.02 * n[1]
        rough = (uniform(g, 0.25, 0.5) + 0.05 * n[1]) * (1 - rust) + (0.85 + 0.08 * grit) * rust
    albedo = torch.as_tensor(disp).expand(3, res, res).clamp(0, 1).pow(2.2)
    return {"albedo": albedo, "height": torch.as_tensor(height).clamp(0, 1)[None],
            "roughness": torch.as_tensor(rough).clamp(0.02, 1)[None], "metallic": metallic.clamp(0, 1)[None],
            "pattern": None, "params": {"kind": kind, "metal": metal_name}}
