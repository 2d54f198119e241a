"""Running a planned batch: dispatch to a pool, retries, progress lines, Ctrl-C (:func:`run_batch`).

Each idle worker gets the next pending capture; ``summary.json`` is rewritten at every dispatch and every
result, so it always shows which capture runs where. A capture whose worker dies is put back at the front of
the queue, at most ``retries`` times (then it is recorded as failed); the temporary folder the dead worker
may have left beside ``DIR/NAME`` is removed, and ``DIR/NAME`` itself is never partial (the capture writes
it in one atomic swap). A progress line (n/N done, failures, ETA, the capture that finished) goes to stderr
after every result, whether stderr is a terminal or a file. Ctrl-C stops the workers, marks the captures
they held ``interrupted`` (their folders keep their previous state), writes the summary and re-raises.
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..output import OutputFolder
from .summary import capture_metrics, write_contact, write_index, write_summary

__all__ = ["Batch", "run_batch", "count", "duration"]


@dataclass
class Batch:
    """A planned batch: its folder, the summary (``items`` in order), the tasks of the captures to run."""

    folder: Path
    summary: dict
    tasks: dict
    retries: int = 2
    notice: Callable[[str], object] = print
    started: float = field(default_factory=time.time)

    @property
    def items(self) -> dict:
        return {it["name"]: it for it in self.summary["items"]}


def count(summary: dict) -> dict:
    """Captures per status."""
    c = collections.Counter(it["status"] for it in summary["items"])
    return {k: c.get(k, 0) for k in ("done", "skipped", "failed", "running", "pending", "interrupted")}


def duration(seconds: float) -> str:
    s = int(round(max(0.0, seconds)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _save(batch: Batch) -> None:
    batch.summary["counts"] = count(batch.summary)
    batch.summary["elapsed_s"] = round(time.time() - batch.started, 2)
    write_summary(batch.folder, batch.summary)


def _clean(batch: Batch, name: str) -> None:
    """Remove the temporary folders a dead writer left beside ``DIR/NAME``."""
    OutputFolder(batch.folder / name, "capture").clean()


def _progress(batch: Batch, t0: float, ran: int, line: str) -> None:
    c = count(batch.summary)
    total = len(batch.summary["items"])
    finished = c["done"] + c["skipped"] + c["failed"]
    left = c["pending"] + c["running"]
    eta = f", ETA {duration((time.time() - t0) / ran * left)}" if ran and left else ""
    skipped = f", {c['skipped']} skipped" if c["skipped"] else ""
    batch.notice(f"batch: {finished}/{total} done ({c['failed']} failed{skipped}){eta}: {line}")


def _finish(batch: Batch, item: dict, result: dict) -> None:
    item.update(status=result["status"], seconds=result.get("seconds"), worker=result.get("worker"),
                error=result.get("error"))
    if result.get("traceback"):
        item["traceback"] = result["traceback"]
    if result["status"] == "done":
        item.update(capture_metrics(batch.folder / item["name"]), report=f"{item['name']}/report.html")
        item.pop("traceback", None)
    batch.summary["generator_loads"].extend(result.get("generator_loads") or [])
    for n in result.get("notices") or []:
        batch.notice(f"batch: {item['name']}: {n}")


def _died(batch: Batch, item: dict, reason: str, queue) -> str:
    _clean(batch, item["name"])
    if item["attempts"] <= batch.retries:
        item["status"] = "pending"
        queue.appendleft(item["name"])
        return f"{item['name']}: its worker died ({reason}); retrying (attempt {item['attempts'] + 1} of " \
               f"{batch.retries + 1})"
    item.update(status="failed", error=f"the worker died {item['attempts']} times during this capture (last: "
                                       f"{reason}); it may need more memory than a worker has: use fewer --workers "
                                       f"or a smaller --size")
    return f"{item['name']} failed: {item['error']}"


def run_batch(batch: Batch, make_pool: Callable[[], object]) -> dict:
    """Run the pending captures of ``batch`` on the pool ``make_pool()`` returns (see the module docstring);
    returns the summary. Ctrl-C: see the module docstring (``KeyboardInterrupt`` is re-raised)."""
    items = batch.items
    queue = collections.deque(n for n, it in items.items() if it["status"] == "pending")
    running: dict[int, str] = {}
    t0, ran, pool = time.time(), 0, None
    try:
        if queue:
            pool = make_pool()
            batch.summary.update(workers=len(pool.slots), backend=pool.kind)
            _save(batch)
        while queue or running:
            dispatched = False
            for slot in pool.idle():
                if not queue:
                    break
                name = queue.popleft()
                it = items[name]
                it.update(status="running", attempts=it.get("attempts", 0) + 1, worker=pool.worker(slot).get("worker"))
                running[slot] = name
                pool.submit(slot, batch.tasks[name])
                dispatched = True
            if dispatched:
                _save(batch)
            for kind, slot, payload in pool.wait(1.0):
                if kind == "ready":
                    continue
                it = items[running.pop(slot)]
                if kind == "result":
                    ran += 1
                    _finish(batch, it, payload)
                    line = (f"{it['name']} done in {it['seconds']:.1f} s" if it["status"] == "done" else
                            f"{it['name']} failed: {it['error']}")
                else:
                    line = _died(batch, it, payload, queue)
                    ran += it["status"] == "failed"
                _save(batch)
                _progress(batch, t0, ran, line)
    except KeyboardInterrupt:
        if pool is not None:
            pool.close(kill=True)
            pool = None
        for name in running.values():
            items[name]["status"] = "interrupted"
            _clean(batch, name)
        _end(batch, "interrupted")
        c = count(batch.summary)
        batch.notice(f"batch: interrupted; {c['done'] + c['skipped']} finished captures are kept in {batch.folder}; "
                     f"run the same command again to go on")
        raise
    finally:
        if pool is not None:
            pool.close()
    _end(batch, "finished")
    return batch.summary


def _end(batch: Batch, state: str) -> None:
    batch.summary.update(state=state, finished=time.strftime("%Y-%m-%dT%H:%M:%S"))
    _save(batch)
    try:
        write_contact(batch.folder, batch.summary)
    finally:
        write_index(batch.folder, batch.summary)
