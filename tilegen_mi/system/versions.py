"""Installed versions of the package and of what it depends on, read from the installed metadata (nothing
heavy is imported): the one record that ``run.json``, training states and ``tilegen doctor`` carry."""
from __future__ import annotations

import importlib.metadata as md
import platform

__all__ = ["DISTRIBUTIONS", "versions"]

#: distributions whose versions a result records (``tilegen doctor`` checks the required ones)
DISTRIBUTIONS = ("tilegen_mi", "torch", "mitsuba", "drjit", "numpy", "OpenEXR", "pillow", "safetensors", "tqdm",
                 "karellen-llvm-core")


def versions() -> dict:
    """``{"python", "platform", distribution: version or None, ...}``."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in DISTRIBUTIONS:
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out
