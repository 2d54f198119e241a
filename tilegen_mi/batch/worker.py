"""One capture of a batch, in a worker (a local process or a Ray actor): :class:`Worker`.

A worker keeps every generator it loaded (``load_model`` once per generator file and class) and hands it to
the capture pipeline as an already-loaded generator; its torch threads are set once (:func:`limit_threads`). A capture
that fails on its input is recorded with the error's one line; the worker goes on with the next one.

A task is a plain dict (it crosses process and node boundaries): ``name``, ``class``, ``photos``,
``pattern``, ``options`` (the resolved :class:`~tilegen_mi.capture.options.CaptureOptions` fields),
``generator``, ``scenes``, ``params``, ``leave_out``, ``exposure``, ``export``, ``tiled``, ``out`` (the
capture folder), ``record`` (what ``run.json`` records under ``batch``) and ``command``.
"""
from __future__ import annotations

import os
import socket
import time
import traceback

__all__ = ["Worker", "limit_threads"]

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def limit_threads(threads: int, environ_only: bool = False) -> None:
    """Use ``threads`` CPU threads in this process for OpenMP/BLAS (environment, before torch is imported) and
    torch. Dr.Jit keeps its own pool: with ``drjit.set_thread_count(1)`` Mitsuba 3.9.1 deadlocks loading a
    scene with EXR textures (the parser's task waits for OpenEXR's, queued behind it in the one thread)."""
    for var in _THREAD_VARS:
        os.environ[var] = str(threads)
    if environ_only:
        return
    import torch

    torch.set_num_threads(threads)


def _leakage(res, size: int) -> dict:
    """Flash-highlight leakage of the captured albedo (:func:`~tilegen_mi.capture.target.leakage_measures`);
    None where it cannot be had."""
    from ..capture.target import leakage_measures

    try:
        return leakage_measures(res.material.albedo, size)
    except Exception:  # a metric never fails a capture
        return {"leakage": None, "leakage_amplitude": None}


class Worker:
    """Runs batch tasks (see the module docstring) with ``threads`` CPU threads each."""

    def __init__(self, threads: int):
        self.threads = int(threads)
        limit_threads(self.threads)
        self.generators: dict = {}
        self.loads: list[dict] = []

    def info(self) -> dict:
        return {"worker": f"{socket.gethostname()}:{os.getpid()}", "threads": self.threads}

    def generator(self, cls: str, generator):
        """The generator of ``cls`` (``generator``: ``--generator`` or None), loaded on first use."""
        from ..nets import load_model, model_file

        key = (cls, str(model_file(cls, generator)))
        if key not in self.generators:
            t0 = time.perf_counter()
            self.generators[key] = load_model(cls, generator)[0]
            self.loads.append({"generator": key[1], "class": cls, "seconds": round(time.perf_counter() - t0, 4),
                               **self.info()})
        return self.generators[key]

    def run(self, task: dict) -> dict:
        """Capture ``task``; returns ``name``, ``status`` (done / failed), ``error`` (one line), ``seconds``,
        ``notices``, ``generator_loads`` (the loads this task needed) and the worker."""
        from ..cli import one_line
        from ..errors import TilegenError

        t0, n_loads, notices = time.perf_counter(), len(self.loads), []
        out = {"name": task["name"], **self.info()}
        try:
            self._capture(task, notices)
            out["status"] = "done"
        except TilegenError as e:
            out.update(status="failed", error=one_line(e))
        except Exception as e:  # a bug: recorded with its traceback, the batch goes on
            out.update(status="failed", error=one_line(f"{type(e).__name__}: {e} (a bug; the traceback is in "
                                                       f"summary.json)"), traceback=traceback.format_exc())
        out.update(seconds=round(time.perf_counter() - t0, 3), notices=notices,
                   generator_loads=self.loads[n_loads:])
        return out

    def _capture(self, task: dict, notices: list) -> None:
        from ..capture.options import CaptureOptions
        from ..capture.pipeline import CaptureJob, run_capture

        options = CaptureOptions(**task["options"])
        G = self.generator(task["class"], task["generator"]) if options.method == "gan" else None

        def report(res):
            record = dict(task["record"], **_leakage(res, options.size))
            return {"command": list(task["command"]), "extra": {"batch": record}}

        job = CaptureJob(cls=task["class"], out=task["out"], photos=list(task["photos"]), options=options,
                         pattern=task["pattern"], generator=G if G is not None else task["generator"],
                         scenes=list(task["scenes"]), params=task["params"], leave_out=task["leave_out"],
                         exposure=task["exposure"] or "free", export=task["export"], tiled=task["tiled"],
                         report=report, notice=notices.append)
        run_capture(job)
