"""Ray workers of ``tilegen batch --ray [ADDRESS]``: one Ray actor per worker, each declaring ``threads`` CPUs
and holding a :class:`~tilegen_mi.batch.worker.Worker` (so it loads each generator once).

``--ray`` alone starts a local Ray instance with this machine's cores (shut down at the end); ``--ray
ADDRESS`` joins an existing cluster (``ray start --head`` on one node, ``ray start --address HEAD:6379`` on
the others). Results go to the **shared file system**: each actor writes its capture folder under ``--out``
itself (through the capture pipeline, one atomic swap), so INPUT and ``--out`` must be at the same path on
every node; an actor that cannot see the batch's ``summary.json`` there is refused before any capture. Only
the small status record of each capture comes back to the driver.

An actor that dies (its node lost, its process killed) fails its call with a ``RayActorError``; the driver
reports it as ``("died", slot, reason)`` and starts a fresh actor. The interface is that of
:class:`~tilegen_mi.batch.pool.LocalPool`.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Optional

from ..errors import InputError

__all__ = ["RayPool", "RayWorker", "import_ray", "RAY_INSTALL", "LOCAL_OBJECT_STORE_BYTES"]

RAY_INSTALL = "pip install 'tilegen_mi[ray]'"
#: object store of a local instance (only small status records travel through it)
LOCAL_OBJECT_STORE_BYTES = 128 * 2 ** 20


def import_ray():
    """The ``ray`` module, or an :class:`~tilegen_mi.errors.InputError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(f"--ray needs Ray, which is not installed: {RAY_INSTALL} (or leave out --ray for the "
                         f"local process pool)") from None
    return ray


class RayWorker:
    """The actor: a :class:`~tilegen_mi.batch.worker.Worker` that checks it sees the batch folder."""

    def __init__(self, threads: int, summary: str, run_id: str):
        from .worker import Worker

        self.worker = Worker(threads)
        self.summary, self.run_id = summary, run_id

    def ready(self) -> dict:
        try:
            seen = json.loads(Path(self.summary).read_text()).get("run_id") == self.run_id
        except (OSError, ValueError):
            seen = False
        return dict(self.worker.info(), sees_out=seen)

    def run(self, task: dict) -> dict:
        return self.worker.run(task)


class RayPool:
    """``workers`` Ray actors with ``threads`` CPUs each (see the module docstring)."""

    kind = "ray"

    def __init__(self, address: Optional[str], threads: int, summary: str, run_id: str, cores: int):
        ray = self.ray = import_ray()
        self.started = not ray.is_initialized()
        if self.started:
            kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                      configure_logging=True)
            try:
                if address:
                    ray.init(address=address, **kw)
                else:
                    ray.init(num_cpus=cores, object_store_memory=LOCAL_OBJECT_STORE_BYTES, **kw)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise InputError(f"--ray {address or ''}: cannot {'join' if address else 'start'} Ray "
                                 f"({' '.join(str(e).split())[:200]}); start the cluster with `ray start --head` "
                                 f"and pass its address (HOST:6379), or leave out --ray") from None
        self.cpus = int(ray.cluster_resources().get("CPU", 0))
        self.threads, self.summary, self.run_id = int(threads), summary, run_id
        self.actor_cls = ray.remote(num_cpus=self.threads, max_restarts=0, max_task_retries=0)(RayWorker)
        self.slots: list[dict] = []
        self.failed_starts: list[int] = []

    def start(self, workers: int) -> None:
        """Start ``workers`` actors (each becomes idle once it checked that it sees the batch folder)."""
        self.slots = [{} for _ in range(int(workers))]
        self.failed_starts = [0] * len(self.slots)
        for i in range(len(self.slots)):
            self._start(i)

    def _start(self, i: int) -> None:
        actor = self.actor_cls.remote(self.threads, self.summary, self.run_id)
        self.slots[i] = {"actor": actor, "ref": actor.ready.remote(), "busy": False, "ready": False, "info": {}}

    def idle(self) -> list[int]:
        return [i for i, s in enumerate(self.slots) if s.get("ready") and not s["busy"]]

    def submit(self, i: int, task: dict) -> None:
        s = self.slots[i]
        s["busy"], s["ref"] = True, s["actor"].run.remote(task)

    def worker(self, i: int) -> dict:
        return self.slots[i].get("info", {})

    def wait(self, timeout: float) -> list[tuple]:
        refs = {s["ref"]: i for i, s in enumerate(self.slots) if s.get("ref") is not None}
        if not refs:
            return []
        done, _ = self.ray.wait(list(refs), num_returns=1, timeout=timeout)
        events = []
        for ref in done:
            i = refs[ref]
            s = self.slots[i]
            s["ref"] = None
            try:
                value = self.ray.get(ref)
            except self.ray.exceptions.RayError as e:
                events.extend(self._died(i, e))
                continue
            if not s["ready"]:
                if not value.get("sees_out"):
                    raise InputError(f"--ray: the worker on {value.get('worker')} does not see {self.summary}; put "
                                     f"INPUT and --out on a file system every node mounts at the same path "
                                     f"(docs/batch.md)")
                s.update(ready=True, info=value)
                self.failed_starts[i] = 0
                events.append(("ready", i, value))
            else:
                s["busy"] = False
                events.append(("result", i, value))
        return events

    def _died(self, i: int, e: Exception) -> list[tuple]:
        from .pool import MAX_START_FAILURES

        s = self.slots[i]
        reason = f"Ray worker lost ({type(e).__name__}: {' '.join(str(e).split())[:160]})"
        self.ray.kill(s["actor"], no_restart=True)
        if not s["ready"]:
            self.failed_starts[i] += 1
            if self.failed_starts[i] >= MAX_START_FAILURES:
                raise InputError(f"--ray: batch workers do not start on the cluster ({reason}); install "
                                 f"tilegen_mi in the same Python on every node (docs/batch.md)")
        events = [("died", i, reason)] if s["busy"] else []
        self._start(i)
        return events

    def close(self, kill: bool = False) -> None:
        for s in self.slots:
            if s.get("actor") is not None:
                try:
                    self.ray.kill(s["actor"], no_restart=True)
                except Exception:  # already gone
                    pass
        self.slots = []
        if self.started and self.ray.is_initialized():
            self.ray.shutdown()
