"""Procedural, exactly periodic SVBRDF generators for the four material classes, one module per class.

Each class generator draws its parameters from one :class:`torch.Generator` and returns a dict of maps for
a single sample at ``res x res`` pixels:

* ``albedo`` (3, H, W) **linear** RGB in [0, 1] (colours are designed display-encoded and decoded with
  gamma 2.2, the project's display convention);
* ``height`` (1, H, W) in [0, 1];
* ``roughness`` (1, H, W) in [0, 1] (GGX alpha = roughness**2);
* ``metallic`` (1, H, W) in [0, 1] for ``metal``, otherwise ``None``;
* ``pattern`` (1, H, W) in [0, 1] for the conditional classes: tile = binary mask (1 = brick face,
  0 = grout), exactly the grout of the height map; leather = grey crease map (about 0.9 background, dark
  folds) that drives the wrinkles of the height map; ``None`` for stone and metal;
* ``color_pattern`` (3, H, W) for tile: the per-brick mean linear albedo on brick pixels, 0 on grout;
* ``params`` a JSON-serialisable dict of the drawn parameters.

All structure lives on the unit torus (integer brick counts, integer lattice and Fourier frequencies,
wrapped distances), so every map is exactly periodic at any resolution. Sizes are expressed as fractions
of the tile, so the same seed gives the same material at every resolution (up to sampling).
"""
from __future__ import annotations
from __future__ import annotations

import torch

from ...classes import get_class
from ...errors import InputError
from .. import noise as N
from .leather import leather
from .metal import metal
from .stone import stone
from .tile import tile

__all__ = ["GENERATORS", "generate"]

#: class name -> generator ``fn(g, res) -> dict`` (see the module doc for the dict)
GENERATORS = {"tile": tile, "leather": leather, "stone": stone, "metal": metal}


def generate(cls: str, g: torch.Generator, res: int, feature_scale: float = 1.0) -> dict:
    """Run the generator of ``cls`` (see module doc for the returned dict).

    ``feature_scale`` > 1 makes every feature that many times larger in pixels (fewer bricks, creases, cells
    and lower noise frequencies per tile; pixel-level grain kept), e.g. to match the feature sizes of real
    photos at the capture resolution (see :func:`tilegen_mi.data.noise.use_feature_scale`).
    """
    name = get_class(cls).name
    if res < 16:
        raise InputError(f"resolution {res} is too small; use 16 or more (typically 64-512)")
    if not 0.1 <= float(feature_scale) <= 16:
        raise InputError(f"feature_scale must be in [0.1, 16], got {feature_scale!r}")
    with N.use_feature_scale(feature_scale):
        out = GENERATORS[name](g, res)
    for k in ("albedo", "height", "roughness", "metallic", "pattern", "color_pattern"):
        if out.get(k) is not None:
            out[k] = out[k].float().contiguous()
    return out
