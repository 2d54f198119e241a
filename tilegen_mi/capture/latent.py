"""The editable part of a GAN capture: ``latent.safetensors`` in the capture folder.

Tensors (safetensors, never pickles; :func:`tilegen_mi.nets.checkpoint.save_tensors`):

* ``ws`` (1, num_ws, w_dim): the optimised W+;
* ``noise.<i>`` (1, C, h, w): every optimised noise map, in the generator's ``noise_shapes`` order;
* ``phase`` (1, 2) int64: the pattern phase of phase-aligned (conditional) models;
* ``pattern`` (1, 1, M, M): the condition pattern used (conditional classes).

JSON metadata (in the header under ``"tilegen"`` and in the ``latent.json`` sidecar): ``format``
(:data:`FORMAT`), ``class``, ``conditional``, ``material_size``, ``height_scale``, ``light_scale``,
``generator`` (the generator's provenance ``G.source``: ``path``, ``name``, ``kimg``, ``sha256``),
``pattern`` (the pattern file, when known), ``noise_shapes``, ``capture`` (size, steps, seed, init),
``refinement`` (the per-pixel refinement the capture's maps went through after this latent, or null: the
latent regenerates the GAN stage's maps, not the refined ones).
``tilegen edit`` (:mod:`tilegen_mi.edit`) regenerates the material from it.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import torch

from ..errors import InputError, InputFileNotFound

__all__ = ["LATENT_FILE", "FORMAT", "save_latent", "save_capture_latent", "load_latent", "find_latent"]

LATENT_FILE = "latent.safetensors"
FORMAT = "tilegen_mi.latent.v1"


def save_latent(path: str | os.PathLike, latent: dict, cls: str, generator: Optional[dict],
                pattern: Optional[torch.Tensor], height_scale: float, light_scale: float,
                extra: Optional[dict] = None) -> Path:
    """Write a W+N latent with everything needed to regenerate its material (see the module doc)."""
    from ..nets.checkpoint import save_tensors

    ws, noise, phase = latent["ws"], list(latent["noise"]), latent.get("phase")
    tensors = {"ws": ws.detach().float()}
    tensors.update({f"noise.{i}": n.detach().float() for i, n in enumerate(noise)})
    if phase is not None:
        tensors["phase"] = torch.as_tensor(phase, dtype=torch.int64).reshape(-1, 2)
    if pattern is not None:
        tensors["pattern"] = pattern.detach().float()
    size = list(noise[-1].shape[-2:]) if noise else None
    meta = {"format": FORMAT, "class": cls, "conditional": pattern is not None, "material_size": size,
            "height_scale": float(height_scale), "light_scale": float(light_scale),
            "generator": dict(generator) if generator else None,
            "noise_shapes": [list(n.shape[1:]) for n in noise], **(extra or {})}
    save_tensors(path, tensors, meta)
    return Path(path)


def save_capture_latent(path: str | os.PathLike, result, inputs: Optional[dict] = None) -> Optional[Path]:
    """:func:`save_latent` of a :class:`~tilegen_mi.capture.options.CaptureResult` (None for the pixel method)."""
    if result.latent is None:
        return None
    o = result.options
    return save_latent(path, result.latent, result.material.material_class, result.generator, result.pattern,
                       result.height_scale, result.light_scale,
                       {"pattern_file": (inputs or {}).get("pattern"), "photo": (inputs or {}).get("photo"),
                        "capture": {"size": o.size, "steps": o.steps, "seed": o.seed, "init": o.init,
                                    "renderer": o.renderer},
                        "refinement": result.final.get("refinement")})


def find_latent(folder: str | os.PathLike) -> Path:
    """``folder/latent.safetensors`` (or ``folder`` itself when it is the file)."""
    p = Path(folder)
    f = p if p.is_file() else p / LATENT_FILE
    if not f.is_file():
        if p.is_dir() and (p / "run.json").is_file():
            raise InputFileNotFound(f"{p}: capture folder without {LATENT_FILE} (a --method pixel capture, or one "
                                    f"made before latents were saved); re-run the capture with --method gan")
        raise InputFileNotFound(f"{f}: not found; pass a folder written by `tilegen capture` or `tilegen edit`")
    return f


def load_latent(folder: str | os.PathLike) -> dict:
    """Read a latent written by :func:`save_latent`.

    Returns:
        ``{"ws", "noise" [list], "phase" or None, "pattern" or None, "meta", "path"}``.

    Raises:
        InputFileNotFound: no latent there. InputError: not a tilegen latent file, or an incomplete one.
    """
    from ..nets.checkpoint import load_tensors

    f = find_latent(folder)
    try:
        tensors, meta = load_tensors(f)
    except ValueError as e:
        raise InputError(str(e)) from None
    if meta.get("format") != FORMAT or "ws" not in tensors:
        raise InputError(f"{f}: not a tilegen latent ({FORMAT}); pass a folder written by `tilegen capture`")
    n = len(meta.get("noise_shapes", []))
    missing = [f"noise.{i}" for i in range(n) if f"noise.{i}" not in tensors]
    if missing or (meta.get("conditional") and "pattern" not in tensors):
        raise InputError(f"{f}: incomplete latent (missing {missing or ['pattern']}); re-run the capture")
    bad = [k for k in ("ws", "pattern", *(f"noise.{i}" for i in range(n))) if k in tensors
           and not bool(torch.isfinite(tensors[k].float()).all())]
    if bad:
        raise InputError(f"{f}: latent tensors {bad} hold NaN or Inf; restore the file or re-run the capture")
    for key, default in (("height_scale", None), ("light_scale", 1.0)):
        v = meta.get(key, default)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 < v < 1e6):
            raise InputError(f"{f}: latent '{key}' must be a positive finite number, got {v!r}; restore the file "
                             f"or re-run the capture")
    from ..classes import CLASSES

    if meta.get("class") not in CLASSES:
        raise InputError(f"{f}: latent 'class' must be one of {CLASSES}, got {meta.get('class')!r}; restore the "
                         f"file or re-run the capture")
    return {"ws": tensors["ws"], "noise": [tensors[f"noise.{i}"] for i in range(n)],
            "phase": tensors.get("phase"), "pattern": tensors.get("pattern"), "meta": meta, "path": f}
