"""CPU threads: torch's OpenMP pool (its behaviour set before torch loads) and Dr.Jit's pool.

torch's CPU operators run on an OpenMP pool (libgomp). By default its idle threads spin for a while before
they sleep, which pays on an otherwise idle machine but is slow wherever another process wants the same
cores (a laptop doing other work, a shared cluster node, a background job): a parallel region then waits
for a thread that the spinning threads keep off its core. ``OMP_WAIT_POLICY=PASSIVE`` lets idle threads
sleep at once. ``scripts/bench_speed.py`` measures both on the machine at hand.

The setting only takes effect if it is in the environment before torch is first imported, so the package
sets it (as a default: a value the user exported wins) when it is imported itself; :func:`openmp_settings`
reports what is in effect.

:func:`drjit_threads` sets how many threads Dr.Jit's LLVM pool uses inside a block (a capture's
optimisation), and gives the pool its previous count back afterwards. With one Dr.Jit thread and one torch
thread a capture is bit-reproducible (same seed, same result): on several threads Dr.Jit accumulates
gradients with atomic adds whose order, and so whose last bits, change from run to run, and an
optimisation of hundreds of steps carries those bits to visible differences. The count is scoped because
parts of Mitsuba wait on tasks of their own pool: its scene parser and its bitmap writer deadlock on a
one-thread pool. Scene loads and bitmap writes go through :func:`mitsuba_io`, which lends the pool a
second thread while Mitsuba works.
"""
from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["OPENMP_DEFAULTS", "apply_openmp_defaults", "openmp_settings", "drjit_threads", "apply_drjit_threads",
           "mitsuba_io", "LOADING_THREADS"]

#: Environment defaults for torch's OpenMP pool (a user's own value is kept).
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE"}
_STATE = {"torch_loaded_first": None, "drjit_threads": None, "drjit_default": None}
#: Threads Mitsuba's parser and bitmap writer need in Dr.Jit's pool (see :func:`mitsuba_io`).
LOADING_THREADS = 2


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


@contextlib.contextmanager
def drjit_threads(threads: int | None):
    """Context: Dr.Jit's LLVM pool runs ``threads`` threads inside (``None``: leave it), its previous count
    after. Applied at once if Dr.Jit is loaded, else when :func:`tilegen_mi.system.backend.mitsuba` loads it
    inside the block. With 1 (and one torch thread) a capture is bit-reproducible (see the module docstring).
    """
    if threads is None:
        yield
        return
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    dr = sys.modules.get("drjit")
    before, old = _STATE["drjit_threads"], (dr.thread_count() if dr is not None else None)
    _STATE["drjit_threads"] = threads
    try:
        apply_drjit_threads()
        yield
    finally:
        _STATE["drjit_threads"] = before
        dr = sys.modules.get("drjit")
        back = old if old is not None else (before or _STATE["drjit_default"])
        if dr is not None and back is not None and dr.thread_count() != back:
            dr.set_thread_count(back)


def apply_drjit_threads() -> None:
    """Give Dr.Jit's pool the count of the enclosing :func:`drjit_threads` block, if Dr.Jit is loaded and
    there is one (the pool's own count is remembered first, for the end of the block)."""
    dr = sys.modules.get("drjit")
    if dr is None:
        return
    if _STATE["drjit_default"] is None:
        _STATE["drjit_default"] = dr.thread_count()
    n = _STATE["drjit_threads"]
    if n is not None and dr.thread_count() != n:
        dr.set_thread_count(n)


@contextlib.contextmanager
def mitsuba_io():
    """Context for Mitsuba work that waits on its own pool's tasks (parsing a scene, writing a bitmap): Dr.Jit's
    pool has at least :data:`LOADING_THREADS` threads inside (on one it deadlocks), its previous count after."""
    dr = sys.modules.get("drjit")
    old = dr.thread_count() if dr is not None else None
    if old is not None and old < LOADING_THREADS:
        dr.set_thread_count(LOADING_THREADS)
    try:
        yield
    finally:
        if old is not None and dr.thread_count() != old:
            dr.set_thread_count(old)
