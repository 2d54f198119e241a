"""Stone: concrete, granite speckle, sandstone, slate, marble-like or plaster."""
from __future__ import annotations

import math

import torch

from .. import noise as N
from ..noise import choice, randint, smoothstep, uniform
from .common import fine_noise, jitter_color, noise_fields

__all__ = ["stone"]


def stone(g: torch.Generator, res: int) -> dict:
    """Stone: concrete, granite speckle, sandstone, slate, marble-like, or plaster."""
    kind = choice(g, ["concrete", "granite", "sandstone", "slate", "marble", "plaster"],
                  [0.28, 0.24, 0.16, 0.08, 0.12, 0.12])
    y, x = N.pixel_coords(res)
    n = noise_fields(g, res, 3, beta=1.2, fmin=1)
    if kind == "concrete":
        base = jitter_color(g, (0.55, 0.54, 0.52), 0.03, 0.25)
        agg = N.worley(g, res, randint(g, 20, 60))
        pores = (1 - smoothstep(0.0, uniform(g, 0.08, 0.2), agg["f1"])) * (
            torch.rand(agg["n"], generator=g)[agg["id"]] < uniform(g, 0.0, 0.25))
        fine = fine_noise(g, res, 32)
        lum = 1 + 0.08 * n[0] + 0.05 * fine - 0.25 * pores
        disp = torch.tensor(base).view(3, 1, 1) * lum
        height = 0.6 + 0.08 * n[1] + 0.04 * fine - 0.3 * pores
        rough = uniform(g, 0.7, 0.95) + 0.04 * n[2]
    elif kind == "granite":
        cells = randint(g, 60, 140)
        w = N.worley(g, res, cells, jitter=1.0)
        pal = torch.tensor([jitter_color(g, c, 0.03, 0.1) for c in
                            [(0.12, 0.11, 0.11), (0.75, 0.73, 0.70), (0.50, 0.45, 0.42),
                             choice(g, [(0.62, 0.45, 0.40), (0.40, 0.40, 0.42), (0.85, 0.82, 0.78)])]])
        probs = torch.rand(4, generator=g) + 0.2
        cid = torch.multinomial(probs / probs.sum(), w["n"], replacement=True, generator=g)
        cell_rgb = pal[cid].T[:, w["id"]]
        fine = fine_noise(g, res, 48)
        disp = cell_rgb * (1 + 0.05 * fine[None] + 0.05 * n[0])
        polished = uniform(g, 0, 1) < 0.5
        edge = smoothstep(0.0, 0.15, w["f2"] - w["f1"])
        height = 0.5 + (0.02 if polished else 0.1) * (edge + 0.5 * fine) + 0.05 * n[1]
        rough = (uniform(g, 0.3, 0.5) if polished else uniform(g, 0.55, 0.85)) + 0.05 * fine
    elif kind == "sandstone":
        base = jitter_color(g, choice(g, [(0.72, 0.62, 0.48), (0.65, 0.52, 0.40), (0.78, 0.72, 0.60)]),
                             0.04, 0.15)
        k = N.scaled_count(randint(g, 2, 8))
        ky = randint(g, -1, 1)
        bands = torch.sin(2 * math.pi * (k * y + ky * x) / res + 2.5 * n[0])
        grains = fine_noise(g, res, 48)
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.08 * bands + 0.08 * grains + 0.06 * n[1])
        height = 0.55 + 0.12 * n[1] + 0.06 * grains + 0.03 * bands
        rough = uniform(g, 0.75, 1.0) + 0.03 * grains
    elif kind == "slate":
        base = jitter_color(g, choice(g, [(0.25, 0.26, 0.28), (0.32, 0.30, 0.28), (0.22, 0.24, 0.22)]),
                             0.02, 0.2)
        ang = choice(g, [0.0, math.pi / 2]) + uniform(g, -0.3, 0.3)
        streak = N.directional_noise(g, res, ang, along=1.5, across=32.0, beta=0.6)[0]
        steps = torch.floor((n[0] * 0.6 + 0.5 * streak) * uniform(g, 2, 5)) / 4
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.1 * streak + 0.08 * n[1])
        height = 0.5 + 0.12 * steps.clamp(-2, 2) + 0.05 * streak
        rough = uniform(g, 0.45, 0.75) + 0.05 * streak
    elif kind == "marble":
        base = jitter_color(g, choice(g, [(0.88, 0.87, 0.85), (0.80, 0.78, 0.74), (0.30, 0.30, 0.32),
                                           (0.85, 0.80, 0.75)]), 0.02, 0.08)
        vein_col = torch.tensor(jitter_color(g, (0.35, 0.35, 0.36), 0.05, 0.3)).view(3, 1, 1)
        t = N.fbm(g, res, beta=1.5, fmin=1)[0]
        k1, k2 = randint(g, 1, 3), randint(g, -2, 2)
        phase = 2 * math.pi * (k1 * x + k2 * y) / res + uniform(g, 2, 5) * t
        vein = (1 - smoothstep(0.0, uniform(g, 0.05, 0.25), torch.sin(phase).abs())) * smoothstep(-0.5, 1.0, n[1])
        cloud = 0.04 * n[2]
        b = torch.tensor(base).view(3, 1, 1)
        disp = b * (1 + cloud) * (1 - vein) + vein_col * vein
        height = 0.5 + 0.01 * n[0]
        rough = uniform(g, 0.2, 0.45) + 0.05 * vein
    else:  # plaster / painted wall
        base = jitter_color(g, choice(g, [(0.85, 0.33, 0.18), (0.80, 0.78, 0.72), (0.60, 0.65, 0.55),
                                           (0.75, 0.62, 0.40)]), 0.05, 0.15)
        bumps = N.bandpass_noise(g, res, uniform(g, 6, 16), 0.4)[0]
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.04 * n[0] + 0.03 * bumps)
        height = 0.5 + uniform(g, 0.03, 0.15) * bumps + 0.05 * n[1]
        rough = uniform(g, 0.35, 0.8) + 0.03 * n[2]
    disp = torch.as_tensor(disp).expand(3, res, res)
    albedo = disp.clamp(0, 1).pow(2.2)
    return {"albedo": albedo, "height": torch.as_tensor(height).clamp(0, 1)[None],
            "roughness": torch.as_tensor(rough).clamp(0.02, 1)[None], "metallic": None, "pattern": None,
            "params": {"kind": kind}}
