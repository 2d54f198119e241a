"""Condition patterns: checking their value conventions (read pattern images with
:func:`tilegen_mi.maps.images.load_pattern`).

Conventions (those of the paper's released test patterns, which the conditional models learn):

* **tile**: near-binary, 1 = brick/tile face, 0 = grout/mortar; bricks cover most of the area
  (real patterns: mean 0.71-0.93).
* **leather**: continuous crease map, background about 0.9, dark folds (real range about 0.075-0.92).
"""
from __future__ import annotations

import torch

from ..errors import InputError

__all__ = ["validate_pattern", "pattern_stats", "normalize_pattern", "prepare_pattern", "LEATHER_BACKGROUND"]

#: The background level of leather crease maps (the training patterns' median); a map drawn on pure white
#: is rescaled to it (:func:`normalize_pattern`).
LEATHER_BACKGROUND = 0.9


def pattern_stats(pattern: torch.Tensor) -> dict:
    """Summary statistics of a (..., H, W) pattern: mean, median, min, max, near-binary fraction."""
    p = pattern.detach().float().reshape(-1)
    nb = ((p < 0.15) | (p > 0.85)).float().mean()
    return {"mean": float(p.mean()), "median": float(p.median()), "min": float(p.min()), "max": float(p.max()),
            "binary_fraction": float(nb)}


def normalize_pattern(cls: str, pattern: torch.Tensor, name: str = "pattern") -> tuple[torch.Tensor, list[str]]:
    """Bring a pattern drawn in a common but off-convention way to the class convention, with a notice.

    Leather: a crease map on a pure-white background (median above 0.98, as users usually draw them) is
    scaled so that its background median becomes :data:`LEATHER_BACKGROUND` (folds keep their relative depth).
    Anything else is returned unchanged. Returns (pattern, notices).
    """
    if cls != "leather" or not torch.isfinite(pattern).all():
        return pattern, []
    med = float(pattern.detach().float().median())
    if med <= 0.98:
        return pattern, []
    f = LEATHER_BACKGROUND / med
    return (pattern * f).clamp(0, 1), [
        f"notice: {name}: leather crease map with a white background (median {med:.2f}): scaled by {f:.2f} so the "
        f"background is {LEATHER_BACKGROUND:g}, as in the training patterns"]


def prepare_pattern(cls: str, pattern: torch.Tensor, name: str = "pattern", notice=print) -> torch.Tensor:
    """:func:`normalize_pattern` (notices to ``notice``), then :func:`validate_pattern`; the pattern to use."""
    pattern, notes = normalize_pattern(cls, pattern, name)
    for n in notes:
        notice(n)
    validate_pattern(cls, pattern, name)
    return pattern


def validate_pattern(cls: str, pattern: torch.Tensor, name: str = "pattern") -> dict:
    """Check that a pattern follows the class conventions; return its :func:`pattern_stats`.

    Args:
        cls: ``"tile"`` or ``"leather"``.
        pattern: (1, H, W) or (B, 1, H, W) float.
        name: used in error messages (e.g. the file name).

    Raises:
        InputError: with the reason and the fix (e.g. an inverted tile pattern).
    """
    if not torch.isfinite(pattern).all():
        raise InputError(f"{name}: pattern contains NaN or Inf")
    st = pattern_stats(pattern)
    if st["min"] < -1e-4 or st["max"] > 1 + 1e-4:
        raise InputError(f"{name}: pattern values must lie in [0, 1], got [{st['min']:.3g}, {st['max']:.3g}]")
    if cls == "tile":
        if st["binary_fraction"] < 0.85:
            raise InputError(f"{name}: a tile pattern must be (near-)binary, 1 = brick, 0 = grout; only "
                             f"{100 * st['binary_fraction']:.0f}% of pixels are near 0 or 1")
        if st["mean"] < 0.5:
            raise InputError(f"{name}: mean {st['mean']:.2f}: the pattern looks inverted (bricks must be 1, "
                             f"grout 0); use 1 - pattern")
        if st["mean"] > 0.995:
            raise InputError(f"{name}: the pattern has no grout (all ones); draw the grout lines as 0")
    elif cls == "leather":
        if not 0.6 <= st["median"] <= 0.98:
            hint = ("it looks inverted: use 1 - pattern" if st["median"] < 0.4 else
                    "a pure-white background is rescaled by prepare_pattern()" if st["median"] > 0.98 else
                    "draw the background light (about 0.9) and the folds dark")
            raise InputError(f"{name}: a leather crease map has a light background (about 0.9) and dark folds; "
                             f"median is {st['median']:.2f}; {hint}")
    else:
        raise InputError(f"class {cls!r} takes no pattern (only tile and leather are conditional)")
    return st
