"""JSON output: one encoder for every file the package writes (tensors, numpy values and paths as JSON) and
atomic JSON files."""
from __future__ import annotations

import json
import os
from pathlib import Path

from .atomic import atomic_path

__all__ = ["write_json", "json_default", "plain", "dumps"]


def write_json(path: str | os.PathLike, obj) -> None:
    """Write JSON atomically (indent 1, sorted keys off, non-ASCII kept)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, ensure_ascii=False, default=json_default) + "\n")


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays, torch tensors (a one-element
    tensor as its number), paths; anything else is a ``TypeError`` (a bug, not silently stringified)."""
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "numel") and hasattr(o, "tolist"):  # torch.Tensor (without importing torch here)
        t = o.detach().cpu()
        return t.item() if t.numel() == 1 else t.tolist()
    if hasattr(o, "item") and getattr(o, "shape", None) == ():  # numpy scalar
        return o.item()
    if hasattr(o, "tolist"):  # numpy array
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def plain(x):
    """A JSON-friendly copy of a provenance structure: :func:`json_default` conversions applied throughout,
    dict keys as strings, and ``repr`` for anything else (provenance must never stop a save)."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    try:
        return plain(json_default(x))
    except TypeError:
        return repr(x)


def dumps(obj, indent: int | None = 1) -> str:
    """``json.dumps`` with :func:`json_default` (non-ASCII kept)."""
    return json.dumps(obj, indent=indent, ensure_ascii=False, default=json_default)
