"""Shape checks at public API boundaries (after kornia's ``KORNIA_CHECK_SHAPE``).

``check_shape(x, "B,3,H,W", "photo")`` checks that ``x`` is a tensor whose dimensions match the spec: a number
must be equal, a name matches anything (and the same name twice must be the same size), ``*`` any size, and
``a|b`` one of several sizes. ``dims`` binds names to sizes across several calls (e.g. the same ``H, W`` for
every map of a material). A mismatch raises :class:`~tilegen_mi.errors.InputError` (also a ``ValueError``)
naming the tensor, the expected and the actual shape.
"""
from __future__ import annotations

from typing import Optional

from .errors import InputError

__all__ = ["check_shape"]


def check_shape(x, spec: str, name: str = "tensor", dims: Optional[dict] = None) -> dict:
    """Check ``x`` against ``spec`` (see the module docstring); returns the bound names ``{name: size}``.

    Raises:
        InputError: ``x`` is not a tensor, or its shape does not match.
    """
    import torch

    parts = [p.strip() for p in spec.split(",")]
    want = "(" + ", ".join(parts) + ")"
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor of shape {want}, got {type(x).__name__}")
    shape = tuple(x.shape)
    bound = dims if dims is not None else {}
    ok = len(shape) == len(parts)
    for p, n in zip(parts, shape) if ok else ():
        if p == "*":
            continue
        if "|" in p:
            ok = str(n) in p.split("|")
        elif p.isdigit():
            ok = n == int(p)
        elif p in bound:
            ok = bound[p] == n
        else:
            bound[p] = n
        if not ok:
            break
    if not ok:
        raise InputError(f"{name} must have shape {want}"
                         + (f" with {', '.join(f'{k}={v}' for k, v in bound.items())}" if bound else "")
                         + f", got {shape}")
    return bound
