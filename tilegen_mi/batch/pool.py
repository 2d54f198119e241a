"""The local worker pool of ``tilegen batch``: ``workers`` processes (spawned, so nothing of the driver's torch
or Dr.Jit state is inherited), each running one :class:`~tilegen_mi.batch.worker.Worker` with ``threads``
threads.

The driver gives each worker one task at a time over its own pipe, so it always knows which capture a worker
holds: a worker that dies (killed, out of memory) is reported with that capture (``("died", slot, reason)``)
and replaced by a fresh process. Workers ignore SIGINT (Ctrl-C reaches the whole process group; the driver
stops them) and unwind on SIGTERM, so an atomic write in progress removes its temporary folder.

:class:`LocalPool` and :class:`~tilegen_mi.batch.ray_pool.RayPool` share one interface: ``idle()``,
``submit(slot, task)``, ``wait(timeout) -> events`` (``("ready", slot, info)``, ``("result", slot, result)``,
``("died", slot, reason)``) and ``close(kill=False)``.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import sys
from dataclasses import dataclass, field
from multiprocessing.connection import wait as mp_wait
from typing import Any, Optional

from ..errors import TilegenError

__all__ = ["LocalPool", "worker_main", "signal_reason", "MAX_START_FAILURES"]

#: a slot whose fresh worker dies this many times before it is ready stops the batch
MAX_START_FAILURES = 3


def signal_reason(exitcode: Optional[int]) -> str:
    """Why a worker process ended, in words (``killed by signal 9 (SIGKILL)``)."""
    if exitcode is None:
        return "ended"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "?"
        hint = "; out of memory?" if -exitcode == signal.SIGKILL else ""
        return f"killed by signal {-exitcode} ({name}{hint})"
    return f"exited with status {exitcode}"


def _stop(signum, frame):
    raise SystemExit(128 + signum)


def _end_with_parent() -> None:
    """Linux: SIGTERM this process when the driver dies (a driver killed outright leaves no worker behind)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def worker_main(conn, threads: int) -> None:
    """The loop of a worker process: ``("run", task)`` -> ``("result", result)`` until ``("stop",)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop)
    _end_with_parent()
    from .worker import limit_threads

    limit_threads(threads, environ_only=True)  # before torch is imported
    from .worker import Worker

    w = Worker(threads)
    conn.send(("ready", w.info()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the driver is gone
            return
        if msg[0] != "run":
            return
        result = w.run(msg[1])
        try:
            conn.send(("result", result))
        except (BrokenPipeError, OSError):
            return


@dataclass
class _Slot:
    proc: Any
    conn: Any
    ready: bool = False
    busy: bool = False
    info: dict = field(default_factory=dict)
    failed_starts: int = 0


class LocalPool:
    """``workers`` local worker processes with ``threads`` threads each (see the module docstring)."""

    kind = "local"

    def __init__(self, workers: int, threads: int):
        self.ctx = mp.get_context("spawn")
        self.threads = int(threads)
        self.slots: list[Optional[_Slot]] = [None] * int(workers)
        for i in range(len(self.slots)):
            self._start(i)

    def _start(self, i: int, failed_starts: int = 0) -> None:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=worker_main, args=(child, self.threads), name=f"tilegen-batch-{i}",
                                daemon=True)
        proc.start()
        child.close()
        self.slots[i] = _Slot(proc, parent, failed_starts=failed_starts)

    def idle(self) -> list[int]:
        return [i for i, s in enumerate(self.slots) if s is not None and s.ready and not s.busy]

    def submit(self, i: int, task: dict) -> None:
        s = self.slots[i]
        s.busy = True
        try:
            s.conn.send(("run", task))
        except (BrokenPipeError, OSError):
            pass  # the worker just died: wait() reports it with this task

    def worker(self, i: int) -> dict:
        return self.slots[i].info

    def wait(self, timeout: float) -> list[tuple]:
        waitables = {}
        for i, s in enumerate(self.slots):
            waitables[s.conn] = i
            waitables[s.proc.sentinel] = i
        ready = mp_wait(list(waitables), timeout)
        events, seen = [], set()
        for obj in ready:
            i = waitables[obj]
            if i in seen:
                continue
            seen.add(i)
            events.extend(self._drain(i))
        return events

    def _drain(self, i: int) -> list[tuple]:
        s, events = self.slots[i], []
        try:
            while s.conn.poll():
                kind, payload = s.conn.recv()
                if kind == "ready":
                    s.ready, s.info, s.failed_starts = True, payload, 0
                elif kind == "result":
                    s.busy = False
                events.append((kind, i, payload))
        except (EOFError, OSError):
            pass
        if not s.proc.is_alive():
            s.proc.join()
            reason = signal_reason(s.proc.exitcode)
            starts = 0 if s.ready else s.failed_starts + 1
            if starts >= MAX_START_FAILURES:
                raise TilegenError(f"batch workers do not start ({reason}, {starts} times); run `tilegen doctor` "
                                   f"and check the output above")
            if s.busy:
                events.append(("died", i, reason))
            s.conn.close()
            self._start(i, starts)
        return events

    def close(self, kill: bool = False) -> None:
        """Stop every worker: ``kill`` (Ctrl-C) terminates running captures, else idle workers are told to
        stop."""
        for s in self.slots:
            if s is None:
                continue
            if kill:
                s.proc.terminate()
            else:
                try:
                    s.conn.send(("stop",))
                except (BrokenPipeError, OSError):
                    pass
        for s in self.slots:
            if s is None:
                continue
            s.proc.join(10)
            if s.proc.is_alive():
                s.proc.kill()
                s.proc.join(5)
            s.conn.close()
        self.slots = []
        sys.stderr.flush()
