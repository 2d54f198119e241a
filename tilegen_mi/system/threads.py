"""OpenMP thread behaviour of torch's CPU kernels, set before torch loads.

torch's CPU operators run on an OpenMP pool (libgomp). By default its idle threads spin for a while before
they sleep, which pays on an otherwise idle machine but is slow wherever another process wants the same
cores (a laptop doing other work, a shared cluster node, a background job): a parallel region then waits
for a thread that the spinning threads keep off its core. ``OMP_WAIT_POLICY=PASSIVE`` lets idle threads
sleep at once. ``scripts/bench_speed.py`` measures both on the machine at hand.

The setting only takes effect if it is in the environment before torch is first imported, so the package
sets it (as a default: a value the user exported wins) when it is imported itself; :func:`openmp_settings`
reports what is in effect.
"""
from __future__ import annotations

import os
import sys

__all__ = ["OPENMP_DEFAULTS", "apply_openmp_defaults", "openmp_settings"]

#: Environment defaults for torch's OpenMP pool (a user's own value is kept).
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE"}
_STATE = {"torch_loaded_first": None}


def apply_openmp_defaults() -> None:
    """Put :data:`OPENMP_DEFAULTS` into the environment where unset; records whether torch was already
    loaded (then the OpenMP pool has read its settings and this changes nothing in this process)."""
    if _STATE["torch_loaded_first"] is None:
        _STATE["torch_loaded_first"] = "torch" in sys.modules
    for k, v in OPENMP_DEFAULTS.items():
        os.environ.setdefault(k, v)


def openmp_settings() -> dict:
    """``{"OMP_WAIT_POLICY": value or None, "set_before_torch": bool or None}`` for doctor and run records."""
    return {"OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"),
            "set_before_torch": None if _STATE["torch_loaded_first"] is None else not _STATE["torch_loaded_first"]}
