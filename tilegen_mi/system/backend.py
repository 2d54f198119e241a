"""One place that initialises Mitsuba 3 / Dr.Jit for the whole package.

Call :func:`mitsuba` to get the ``mitsuba`` module with a variant set. The variant is, in order:
``TILEGEN_VARIANT`` if set, ``cuda_ad_rgb`` when a CUDA device is usable by torch (so torch tensors and
Dr.Jit arrays live on the same device and ``dr.wrap`` needs no copies), else ``llvm_ad_rgb``.
A suitable libLLVM is located first (see :mod:`tilegen_mi.system.llvm`), so Dr.Jit never aborts on an old LLVM.
Code that adds Mitsuba plugins registers them with :func:`on_variant_set` (the renderers do).
"""
from __future__ import annotations

import os
import threading

from .llvm import LLVMNotFoundError, ensure_llvm
from .threads import apply_drjit_threads
from ..errors import InputError

_LOCK = threading.Lock()
_MI = None
_VARIANT_HOOKS: list = []


def _cuda_usable() -> bool:
    """True when torch can use a CUDA device (a CPU-only torch build always says False)."""
    try:
        import torch

        return torch.cuda.is_available()
    except Exception:
        return False


def default_variant() -> str:
    """``TILEGEN_VARIANT`` if set, else ``'cuda_ad_rgb'`` with a usable CUDA torch, else ``'llvm_ad_rgb'``."""
    v = os.environ.get("TILEGEN_VARIANT")
    if v:
        return v
    return "cuda_ad_rgb" if _cuda_usable() else "llvm_ad_rgb"


def on_variant_set(hook) -> None:
    """Call ``hook(mi)`` after every variant change made by :func:`mitsuba`, and at once when a variant is
    already set (how the renderers register their Mitsuba plugins without this module importing them)."""
    with _LOCK:
        if hook not in _VARIANT_HOOKS:
            _VARIANT_HOOKS.append(hook)
        mi = _MI
    if mi is not None:
        hook(mi)


def mitsuba(variant: str | None = None):
    """Return the ``mitsuba`` module with ``variant`` (default :func:`default_variant`) active.

    Raises:
        LLVMNotFoundError: for an LLVM variant when no libLLVM >= 16 can be found (never an abort).
        InputError: when the variant is not available in the installed Mitsuba.
    """
    global _MI
    with _LOCK:
        variant = variant or (_MI.variant() if _MI is not None else default_variant())
        if variant.startswith("llvm"):
            ensure_llvm()
        else:
            # Dr.Jit initialises its LLVM backend on import whatever the variant; steer it when we can.
            try:
                ensure_llvm()
            except LLVMNotFoundError:
                pass
        import mitsuba as mi

        apply_drjit_threads()
        if mi.variant() != variant:
            if variant not in mi.variants():
                raise InputError(f"Mitsuba variant {variant!r} is not available; have {mi.variants()}. "
                                   f"Unset TILEGEN_VARIANT or choose one of those.")
            mi.set_variant(variant)
            for hook in _VARIANT_HOOKS:
                hook(mi)
        _MI = mi
        return mi


__all__ = ["mitsuba", "default_variant", "on_variant_set"]
