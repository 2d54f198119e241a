"""``tilegen batch INPUT --out DIR [--class C] [--workers N] [--ray [ADDRESS]] [capture options]``: capture a
whole photo collection, one capture folder ``DIR/NAME`` per photo (or multi-photo folder), resumably.

Examples::

    tilegen batch photos/ --class stone --out runs/stones --size 128 --steps 200
    tilegen batch photos/ --out runs/all --workers 2                 # photos/tile/, photos/stone/, ...
    tilegen batch manifest.csv --out runs/lab --ray                  # a local Ray instance
    tilegen batch manifest.jsonl --out /shared/lab --ray 10.0.0.1:6379   # an existing Ray cluster

The capture options are those of ``tilegen capture`` (the same arguments); ``--threads`` is per capture.
Exit status: 0 when every capture is done, 1 when some failed (see ``DIR/summary.json``), 2 for bad input,
130 after Ctrl-C. See ``docs/batch.md``.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import uuid
from pathlib import Path

from ..capture.cli import add_option_arguments, options_from_args
from ..checks import check_threads
from ..classes import CLASSES
from ..errors import InputError
from ..output import OutputFolder
from .plan import find_items, fingerprint, input_digests, item_options, recorded_fingerprint
from .run import Batch, count, duration, run_batch
from .summary import INDEX_FILE, capture_metrics, write_summary

__all__ = ["add_arguments", "run", "plan_batch", "usable_cores"]

_ADDRESS = re.compile(r"^(auto|(ray://)?[A-Za-z0-9_.\-]+:\d+)$")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="folder of photos (class from --class, or sub-folders tile/, stone/, ...; a pattern "
                                 "beside a photo as NAME.pattern.png or in patterns/NAME.png; a sub-folder with "
                                 "parameters.json is one multi-photo capture) or a manifest (.csv or .jsonl: photo, "
                                 "class, pattern, name, per-photo options)")
    p.add_argument("--out", required=True, help="batch folder: one capture folder per photo, summary.json, "
                                                "index.html (a re-run skips the captures that are done)")
    p.add_argument("--class", dest="cls", choices=CLASSES, default=None,
                   help="material class of the photos directly in INPUT")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel captures (default: cores / --threads, at most one per capture; workers x "
                        "threads <= cores)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the captures as Ray actors: alone, on a local Ray instance; with ADDRESS (HOST:PORT "
                        "or auto), on that cluster (INPUT and --out on storage every node mounts; put --ray "
                        "after INPUT). Needs " + "pip install 'tilegen_mi[ray]'")
    p.add_argument("--retries", type=int, default=2,
                   help="times a capture is retried when its worker dies (default 2)")
    add_option_arguments(p)


def usable_cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _shape(args, cores: int, todo: int) -> tuple[int, int]:
    """(workers, threads) of a local batch: workers x threads <= cores."""
    w, t = args.workers, args.threads
    t = t or (max(1, cores // w) if w else 1)
    w = w or max(1, cores // t)
    if w * t > cores:
        raise InputError(f"--workers {w} x --threads {t} = {w * t} threads, but {cores} cores are usable; use "
                         f"--workers {max(1, cores // t)}" + (f" or --threads {cores // w}" if cores // w else ""))
    return min(w, max(1, todo)), t


def plan_batch(args) -> tuple[Batch, int]:
    """Check everything and plan the batch (nothing is captured): the :class:`~tilegen_mi.batch.run.Batch`
    with ``summary.json`` written, and the number of local cores.

    Raises:
        TilegenError: one line naming the value and the fix.
    """
    from ..nets import file_sha256, model_file
    from ..system.cpu import resolve_precision

    check_threads(args.threads)
    check_threads(args.workers, "--workers")
    if isinstance(args.retries, bool) or args.retries < 0:
        raise InputError(f"--retries must be a whole number >= 0, got {args.retries}; use e.g. --retries 2")
    if args.ray and not _ADDRESS.match(args.ray):
        hint = " (it looks like INPUT: put INPUT before --ray)" if os.path.exists(args.ray) else ""
        raise InputError(f"--ray {args.ray}: not a Ray address{hint}; pass HOST:PORT of the head node (`ray start "
                         f"--head` prints it), auto, or --ray alone for a local instance")
    if args.ray is not None:
        from .ray_pool import import_ray

        import_ray()
    base = options_from_args(args)
    from ..export import check_export_formats
    from ..render.scenes import check_scene

    check_export_formats(args.export)  # what every capture would refuse is refused once, before any work
    for scene in (["preview"] if not args.no_tiled else []) + (["flash"] if base.renderer == "mitsuba" else []):
        check_scene(scene)
    if args.generator and os.path.exists(args.generator):  # workers may run elsewhere (another folder, node)
        args.generator = os.path.abspath(args.generator)
    folder = OutputFolder(args.out, "batch").check()
    items = find_items(args.input, args.cls, out=folder.path)
    cores = usable_cores()
    threads = (args.threads or 1) if args.ray is not None else _shape(args, cores, len(items))[1]
    choice = resolve_precision(base.precision, threads=threads)
    base = dataclasses.replace(base, threads=threads, precision=choice.precision, progress=False).validate()
    shas: dict = {}
    records, tasks = [], {}
    for it in items:
        opts = item_options(base, it)
        if opts.precision == "auto":
            opts = dataclasses.replace(opts, precision=resolve_precision("auto", threads=threads).precision)
        gsha = None
        if opts.method == "gan":
            if it.cls not in shas:
                path = model_file(it.cls, args.generator)
                shas[it.cls] = {"path": str(path), "sha256": file_sha256(path)}
            gsha = shas[it.cls]["sha256"]
        job = {"tiled": not args.no_tiled, "export": args.export, "exposure": it.exposure or args.exposure,
               "leave_out": it.leave_out}
        fp = fingerprint(it, opts, gsha, job)
        out = folder.path / it.name
        rec = {"name": it.name, "class": it.cls, "photo": it.photos[0] if len(it.photos) == 1 else it.photos,
               "pattern": it.pattern, "status": "pending", "attempts": 0, "fingerprint": fp, "error": None}
        if recorded_fingerprint(out) == fp:
            m = capture_metrics(out)
            rec.update(m, status="skipped", seconds=m.get("capture_seconds"), report=f"{it.name}/report.html")
        else:
            tasks[it.name] = {
                "name": it.name, "class": it.cls, "photos": it.photos, "pattern": it.pattern,
                "options": opts.to_dict(), "generator": args.generator, "scenes": it.scenes, "params": it.params,
                "leave_out": it.leave_out, "exposure": job["exposure"], "export": args.export,
                "tiled": job["tiled"], "out": str(out), "command": list(sys.argv),
                "record": {"fingerprint": fp, "name": it.name, "folder": str(folder.path),
                           "inputs": input_digests(it), "generator_sha256": gsha}}
        records.append(rec)
    summary = {"format": "tilegen_mi.batch.v1", "run_id": uuid.uuid4().hex, "input": str(Path(args.input).absolute()),
               "out": str(folder.path), "command": list(sys.argv),
               "backend": "ray" if args.ray is not None else "local", "ray_address": args.ray or None,
               "workers": None, "threads": threads, "cores": cores, "retries": args.retries,
               "precision": choice.to_json(), "options": base.to_dict(), "generators": shas, "state": "planned",
               "generator_loads": [], "items": records}
    summary["counts"] = count(summary)
    write_summary(folder.path, summary)
    return Batch(folder.path, summary, tasks, args.retries, notice=lambda m: print(m, file=sys.stderr, flush=True)), cores


def _pool(args, batch: Batch, cores: int):
    todo = len(batch.tasks)
    if args.ray is None:
        from .pool import LocalPool

        w, t = _shape(args, cores, todo)
        return lambda: LocalPool(w, t)

    def ray_pool():
        from .ray_pool import RayPool
        from .summary import SUMMARY_FILE

        t = batch.summary["threads"]
        pool = RayPool(args.ray or None, t, str(batch.folder / SUMMARY_FILE), batch.summary["run_id"], cores)
        w = args.workers or max(1, pool.cpus // t)
        if w * t > pool.cpus:
            pool.close()
            raise InputError(f"--workers {w} x --threads {t} needs {w * t} CPUs, the Ray cluster has {pool.cpus}; "
                             f"use --workers {max(1, pool.cpus // t)}")
        pool.start(min(w, todo))
        return pool

    return ray_pool


def run(args) -> int:
    batch, cores = plan_batch(args)
    c = count(batch.summary)
    todo = len(batch.tasks)
    batch.notice(f"batch: {len(batch.summary['items'])} captures in {batch.folder}: {todo} to run, {c['skipped']} "
                 f"done before (skipped); {'Ray' if args.ray is not None else 'local'} workers, "
                 f"{batch.summary['threads']} thread(s) each, precision {batch.summary['precision']['precision']}")
    # SIGTERM stops the batch as Ctrl-C does (tilegen_mi.cli raises KeyboardInterrupt's Terminated for it)
    summary = run_batch(batch, _pool(args, batch, cores))
    c = count(summary)
    print(f"batch: {c['done']} captured, {c['skipped']} skipped, {c['failed']} failed in "
          f"{duration(summary.get('elapsed_s', 0))} -> {batch.folder / INDEX_FILE}")
    return 1 if c["failed"] else 0
