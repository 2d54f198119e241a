"""tilegen_mi: tileable, controllable SVBRDF generation and flash-photo capture with Mitsuba 3 in the loop.

Heavy modules (torch, Mitsuba) load lazily: ``tilegen_mi.Material`` imports torch on first use.
"""
from .system.threads import apply_openmp_defaults as _apply_openmp_defaults

_apply_openmp_defaults()  # before anything imports torch (see tilegen_mi.system.threads)

__version__ = "0.1.0"

__all__ = ["Material", "height_to_normal", "__version__"]


def __getattr__(name):
    if name in ("Material", "height_to_normal"):
        from . import maps

        return getattr(maps, name)
    raise AttributeError(f"module 'tilegen_mi' has no attribute {name!r}")
