"""Leather: Voronoi grain plus creases driven by a grey-scale crease-map pattern."""
from __future__ import annotations

import math

import torch

from ...periodic import periodic_blur
from .. import noise as N
from ..noise import choice, feature_scale, randint, scaled_count, smoothstep, uniform
from .common import jitter_color

__all__ = ["crease_pattern", "leather"]


_LEATHER_COLORS = [(0.45, 0.25, 0.12), (0.65, 0.45, 0.28), (0.07, 0.07, 0.07), (0.20, 0.20, 0.21),
                   (0.84, 0.82, 0.77), (0.55, 0.07, 0.07), (0.50, 0.58, 0.62), (0.30, 0.17, 0.10),
                   (0.72, 0.62, 0.50), (0.35, 0.35, 0.33)]


def crease_pattern(g: torch.Generator, res: int) -> tuple[torch.Tensor, dict]:
    """A grey-scale crease map like the real leather patterns: ~0.9 background, dark folds (res, res)."""
    style = choice(g, ["directional", "crossed", "crackled", "sparse"], [0.4, 0.2, 0.25, 0.15])
    if style == "directional":
        K = scaled_count(randint(g, 25, 70), 3, power=2)
    elif style == "crossed":
        K = scaled_count(randint(g, 30, 70), 3, power=2)
    elif style == "crackled":
        K = scaled_count(randint(g, 40, 110), 3, power=2)
    else:
        K = scaled_count(randint(g, 6, 18), 1, power=2)
    theta0 = uniform(g, 0, math.pi)
    spread = {"directional": 0.25, "crossed": 0.2, "crackled": math.pi, "sparse": 0.6}[style]
    ang = theta0 + (torch.rand(K, generator=g) - 0.5) * 2 * spread
    if style == "crossed":
        ang = ang + (torch.rand(K, generator=g) < 0.5).float() * uniform(g, 0.6, 1.6)
    lmin, lmax = {"directional": (0.2, 0.6), "crossed": (0.2, 0.6), "crackled": (0.08, 0.3),
                  "sparse": (0.2, 0.55)}[style]
    fs = feature_scale()
    length = (lmin + (lmax - lmin) * torch.rand(K, generator=g)) * res * fs
    mid = torch.rand(K, 2, generator=g) * res
    d = torch.stack([torch.sin(ang), torch.cos(ang)], -1) * (length / 2)[:, None]
    start, end = mid - d, mid + d
    width = (0.0015 + 0.004 * torch.rand(K, generator=g) ** 2) * res * fs
    width = width.clamp(min=0.45)
    depth = 0.25 + 0.6 * torch.rand(K, generator=g)
    wf = N.fbm(g, res, beta=2.2, fmin=1, fmax=6, batch=2) * (uniform(g, 0.01, 0.04) * res * fs)
    ss, se, tr, own = N.polyline_segments(res, start, end, (wf[0], wf[1]), nseg=4)
    dark = N.draw_strokes(res, ss, se, width[own], depth[own], taper_pow=0.7, width_taper=0.6,
                          t_range=tr)
    fine = N.directional_noise(g, res, theta0, along=2.0, across=24.0, beta=0.5)[0]
    bg = uniform(g, 0.86, 0.92)
    pat = bg * (1 - dark.clamp(0, 0.92)) - 0.01 * fine.clamp(min=0)
    return pat.clamp(0.05, 0.95), {"feature_scale": fs, "crease_style": style, "creases": K, "background": bg}


def leather(g: torch.Generator, res: int) -> dict:
    """Leather: Voronoi grain plus creases driven by the crease-map pattern."""
    pat, params = crease_pattern(g, res)
    crease = ((0.9 - pat) / 0.85).clamp(0, 1)                           # 0 background, 1 deepest fold
    crease_soft = periodic_blur(crease, max(0.6, 0.004 * res * feature_scale()))
    # grain: cells of 1/30 .. 1/70 of the tile, with pore-like grooves
    cells = randint(g, 36, 80)
    wf = N.fbm(g, res, beta=2.0, fmin=2, fmax=16, batch=2) * (0.3 * res / scaled_count(cells))
    w = N.worley(g, res, cells, jitter=0.95, warp=(wf[0], wf[1]))
    edge = (w["f2"] - w["f1"])
    grain = smoothstep(0.0, uniform(g, 0.4, 0.9), edge)                 # 0 in grooves, 1 on bumps
    cell_h = torch.rand(w["n"], generator=g)[w["id"]]
    grain = grain * (0.8 + 0.2 * cell_h)
    low = N.fbm(g, res, beta=2.0, fmin=1, fmax=8)[0]
    ga = uniform(g, 0.08, 0.25)
    ca = uniform(g, 0.35, 0.7)
    height = 0.55 + ga * (grain - 0.5) - ca * crease_soft + 0.04 * low
    height = height.clamp(0, 1)

    base = torch.tensor(jitter_color(g, choice(g, _LEATHER_COLORS), 0.04, 0.15)).view(3, 1, 1) * 1.12
    mott = N.fbm(g, res, beta=1.6, fmin=1)[0]
    disp = base * (1 + uniform(g, 0.02, 0.07) * mott) * (1 - uniform(g, 0.0, 0.12) * (1 - grain)) * (
        1 - uniform(g, 0.05, 0.35) * crease_soft)
    albedo = disp.clamp(0, 1).pow(2.2)
    r0 = uniform(g, 0.2, 0.45)
    roughness = (r0 + 0.08 * (1 - grain) + 0.1 * crease_soft + 0.03 * mott).clamp(0.05, 1)
    params.update(grain_cells=cells)
    return {"albedo": albedo, "height": height[None], "roughness": roughness[None], "metallic": None,
            "pattern": pat[None], "params": params}
