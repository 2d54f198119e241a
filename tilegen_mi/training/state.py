"""Training states on disk: the non-finite check and the compact state committed with the source.

A run folder's full checkpoint (``checkpoint.safetensors``, see :mod:`tilegen_mi.training.trainer`) is
20-40 MB; :func:`export_state` writes the same state in compact form for ``tilegen_mi/weights/resume/``, from
which ``tilegen train CLASS --out RUN --resume`` continues on a machine that has no run folder.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ..errors import InputError, TrainingDiverged
from ..nets.checkpoint import load_tensors, save_tensors

__all__ = ["STATE_FORMAT", "portable_options", "non_finite", "committed_state_path", "export_state", "load_state_file"]


def non_finite(tensors: dict) -> list:
    """Names of the floating-point tensors in ``tensors`` that hold a NaN or an infinity."""
    return [k for k, v in tensors.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]


#: The compact training state committed with the source (see :func:`export_state`).
STATE_FORMAT = "tilegen_mi.train.compact.v1"


def portable_options(d: dict) -> dict:
    """An options dict with ``from_state`` (the compact state a run began from) cut to its file name: the
    file is committed, the folder one machine read it from says nothing on another."""
    if d.get("from_state"):
        d = dict(d, from_state=Path(d["from_state"]).name)
    return d


def committed_state_path(material_class: str) -> Path:
    """Where the compact training state of a class lives in the source tree
    (``tilegen_mi/weights/resume/CLASS.safetensors``; not part of the installed package)."""
    return Path(__file__).resolve().parents[1] / "weights" / "resume" / f"{material_class}.safetensors"


def export_state(run_dir: Path, path: Path | None = None) -> Path:
    """Write a run's latest checkpoint in compact form: weights and buffers of G, G_ema and D as float16,
    both Adam states as bfloat16 (float16 would flush small second moments to zero), the RNG and the
    metadata unchanged (its options :func:`portable_options`). About a quarter of the full checkpoint;
    resuming from it continues the run (not bit-exactly: the weights are rounded once)."""
    run_dir = Path(run_dir)
    t, meta = load_tensors(run_dir / "checkpoint.safetensors")
    bad = non_finite(t)
    if bad:
        raise TrainingDiverged(f"{run_dir / 'checkpoint.safetensors'} holds non-finite values; nothing exported")
    out = {}
    for k, v in t.items():
        if v.is_floating_point() and v.numel() > 1:
            out[k] = v.to(torch.bfloat16 if k.startswith("opt") else torch.float16)
        else:
            out[k] = v
    path = Path(path) if path else committed_state_path(meta["material_class"])
    path.parent.mkdir(parents=True, exist_ok=True)
    # portable again: a checkpoint written before its options were portable keeps a machine's folder
    save_tensors(path, out, dict(meta, format=STATE_FORMAT, full_format=meta.get("format"),
                                 options=portable_options(meta["options"])))
    return path


def load_state_file(path: Path) -> tuple[dict, dict]:
    """Tensors (float32 again) and metadata of a compact state written by :func:`export_state`."""
    t, meta = load_tensors(path)
    if meta.get("format") != STATE_FORMAT:
        raise InputError(f"{path}: not a compact training state (format {meta.get('format')!r}); pass a file "
                         f"written by `tilegen train CLASS --out RUN --export-state`")
    return {k: (v.float() if v.is_floating_point() else v) for k, v in t.items()}, meta
