"""Seeded sampling of procedural materials: one sample, or a batch for on-the-fly training."""
from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np
import torch

from ..classes import CLASSES, CONDITIONAL_CLASSES, get_class, height_scale_for
from ..errors import InputError
from ..maps.material import Material
from .augment import augment as augment_sample
from .materials import generate

__all__ = ["item_feature_scale", "sample_material", "sample_batch", "sample_generator", "sample_dict"]


def _class_index(cls: str) -> int:
    return CLASSES.index(get_class(cls).name)


def sample_generator(cls: str, seed: int, stream: int = 0) -> torch.Generator:
    """A fresh torch generator for (class, seed, stream), decorrelated by a SeedSequence hash.

    ``stream`` 0 draws the material, other streams (e.g. augmentation) are independent of it.
    """
    s = np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, _class_index(cls), int(stream)])
    return torch.Generator().manual_seed(int(s.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)))


def sample_dict(cls: str, seed: int, res: int = 128, feature_scale: float = 1.0) -> dict:
    """The raw generator output for one sample (see :mod:`tilegen_mi.data.materials`)."""
    return generate(cls, sample_generator(cls, seed), int(res), feature_scale)


def item_feature_scale(cls: str, seed: int, feature_scale: float, jitter: float = 1.0) -> float:
    """The feature scale of one item: ``feature_scale * jitter**u`` with u uniform in [-1, 1], drawn from an
    independent stream of (cls, seed) (``jitter`` 1 = every item at ``feature_scale``)."""
    if jitter == 1.0:
        return float(feature_scale)
    u = float(torch.rand(1, generator=sample_generator(cls, seed, stream=3))) * 2 - 1
    return float(feature_scale) * float(jitter) ** u


def _stack(d: dict) -> torch.Tensor:
    parts = [d["albedo"], d["height"], d["roughness"]]
    if d.get("metallic") is not None:
        parts.append(d["metallic"])
    return torch.cat(parts, 0)


def sample_material(cls: str, seed: int, res: int = 128, pattern_mode: str = "binary",
                    feature_scale: float = 1.0) -> tuple[Material, Optional[torch.Tensor]]:
    """One procedural material, deterministic in (cls, seed, res) and exactly periodic.

    Args:
        cls: ``"tile"``, ``"leather"``, ``"stone"`` or ``"metal"``.
        seed: any integer.
        res: square resolution in pixels (>= 16).
        pattern_mode: ``"binary"`` (default; tile: 1 = brick, 0 = grout; leather: grey crease map) or
            ``"color"`` (tile only: (1, 3, H, W) per-brick mean linear albedo on bricks, 0 on grout).
        feature_scale: features this many times larger in pixels (see
            :func:`tilegen_mi.data.materials.generate`); the normal intensity is that of ``res * feature_scale``.

    Returns:
        (material, pattern): a batch-1 :class:`Material` (albedo linear, height, roughness[, metallic] in
        [0, 1], ``height_scale`` = the class intensity at this resolution, ``meta`` with the drawn
        parameters) and the (1, 1, H, W) pattern in [0, 1] for conditional classes, else ``None``.
    """
    if pattern_mode not in ("binary", "color"):
        raise InputError(f"pattern_mode must be 'binary' or 'color', got {pattern_mode!r}")
    if pattern_mode == "color" and cls != "tile":
        raise InputError("pattern_mode='color' is only defined for the tile class")
    d = sample_dict(cls, seed, res, feature_scale)
    mat = Material(
        albedo=d["albedo"][None], height=d["height"][None], roughness=d["roughness"][None],
        metallic=None if d.get("metallic") is None else d["metallic"][None],
        height_scale=height_scale_for(cls, res * feature_scale), material_class=cls,
        meta={"source": "procedural", "class": cls, "seed": int(seed), "res": int(res), **d["params"]},
    )
    pat = None
    if cls in CONDITIONAL_CLASSES:
        pat = (d["color_pattern"] if pattern_mode == "color" else d["pattern"])[None]
    return mat, pat


def sample_batch(cls: str, seeds: Sequence[int] | Iterable[int] | torch.Generator | None = None,
                 batch: int | None = None, res: int = 128, pattern_mode: str = "binary",
                 augment: bool = False, feature_scale: float = 1.0, feature_scale_jitter: float = 1.0
                 ) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
    """A batch of stacked maps for training.

    Args:
        cls: material class.
        seeds: explicit seeds (one per sample), or a :class:`torch.Generator` from which ``batch`` seeds are
            drawn (so a training loop can pass one generator and get fresh samples every call).
        batch: number of samples (required with a generator; defaults to ``len(seeds)``).
        res: resolution.
        pattern_mode: as in :func:`sample_material`.
        augment: apply the class augmentations (:func:`tilegen_mi.data.augment.augment`), seeded per sample.
        feature_scale, feature_scale_jitter: per-item feature scale (:func:`item_feature_scale`).

    Returns:
        (maps, pattern): maps (B, C, H, W) in [0, 1] with C = 5 (albedo3, height, roughness) or 6 for metal
        (+ metallic); pattern (B, 1, H, W) (or (B, 3, H, W) colour pattern) for conditional classes, else None.
        Item i equals ``sample_material(cls, seeds[i], res)`` stacked (when ``augment`` is False).
    """
    if isinstance(seeds, torch.Generator):
        if batch is None:
            raise InputError("sample_batch: give batch=N when seeds is a torch.Generator")
        seeds = torch.randint(0, 2 ** 62, (int(batch),), generator=seeds).tolist()
    elif seeds is None:
        raise InputError("sample_batch: give a list of seeds or a torch.Generator")
    else:
        seeds = [int(s) for s in seeds]
        if batch is not None and batch != len(seeds):
            raise InputError(f"sample_batch: batch={batch} but {len(seeds)} seeds were given")
    maps, pats = [], []
    for s in seeds:
        d = sample_dict(cls, s, res, item_feature_scale(cls, s, feature_scale, feature_scale_jitter))
        m = _stack(d)
        p = None
        if cls in CONDITIONAL_CLASSES:
            p = d["color_pattern"] if pattern_mode == "color" else d["pattern"]
        if augment:
            m, p = augment_sample(cls, m, p, sample_generator(cls, s, stream=1))
        maps.append(m)
        pats.append(p)
    maps_t = torch.stack(maps)
    pat_t = torch.stack(pats) if cls in CONDITIONAL_CLASSES else None
    return maps_t, pat_t
