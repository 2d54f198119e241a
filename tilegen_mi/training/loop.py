"""The training loop: :func:`train` runs (or continues) a run in its run folder.

Run folder: ``options.json`` (resolved options), ``stats.jsonl`` (one JSON line per ``log_every``
iterations: interval means of the losses, img/s, kimg), ``samples/`` (PNG sheets every ``snap_min`` minutes
and ``latest.png`` at the end), ``data_cache.safetensors`` (the training set), ``checkpoint.safetensors`` and
``G_ema.safetensors`` (see :mod:`tilegen_mi.training.trainer`; written every ``snap_min`` minutes, at the end,
and on SIGTERM/SIGINT). The loop stops after ``kimg`` thousand images, after ``minutes`` of wall time, or on
a signal, always with a checkpoint.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import torch

from ..errors import TrainingDiverged
from ..output import OutputFolder
from ..progress import progress
from ..jsonio import write_json
from .bank import MapBank, build_bank, procedural_source
from .distributed import setup
from .options import TrainingOptions
from .trainer import Trainer

__all__ = ["train", "load_or_build_bank", "snap_seconds"]


def load_or_build_bank(opts: TrainingOptions, out: Path, rank: int = 0) -> MapBank:
    """The run's training set: ``out/data_cache.safetensors`` when present, else built (and cached by rank 0)."""
    cache = out / "data_cache.safetensors"
    if cache.is_file():
        bank = MapBank.load(cache)
        if opts.procedural and not opts.data:
            bank.source = procedural_source(opts)
        return bank
    bank = build_bank(opts)
    if rank == 0:
        bank.save(cache)
    return bank


def _stats_line(trainer: Trainer, acc: dict, n_since: int, seconds: float) -> dict:
    means = {k: round(sum(v) / len(v), 5) for k, v in acc.items()}
    return dict(it=trainer.it, kimg=round(trainer.nimg / 1000, 4), img_s=round(n_since / max(seconds, 1e-9), 3),
                time=round(time.time(), 1), precision=trainer.precision.precision, **means)


def snap_seconds(opts: TrainingOptions) -> float:
    """Seconds between checkpoints: ``snap_min``, but at most a quarter of a ``minutes`` run, so a run killed
    before its end loses at most a quarter of its time."""
    s = opts.snap_min * 60
    return min(s, opts.minutes * 15) if opts.minutes else s


def train(opts: TrainingOptions, out: Path, resume: bool = False, max_iters: int | None = None,
          quiet: bool = False) -> dict:
    """Run (or continue) a training run in ``out``; returns the last stats dict.

    Args:
        opts: resolved options (:func:`tilegen_mi.training.options.resolve_options`); the trainer sets
            ``opts.height_scale``.
        out: run folder (created if needed).
        resume: continue from ``out/checkpoint.safetensors``.
        max_iters: also stop at this iteration count.
        quiet: no progress bar.
    """
    rank, world = setup()
    torch.set_num_threads(int(opts.threads or 1))
    folder = OutputFolder(out, "run")
    out = folder.ensure() if rank == 0 else Path(out)  # a run folder: checkpoints atomically, the log appended
    bank = load_or_build_bank(opts, out, rank)
    trainer = Trainer(opts, bank, rank, world)
    if resume:
        trainer.load(out)
    if rank == 0:
        write_json(out / "options.json", trainer.opts.to_json())
        (out / "samples").mkdir(exist_ok=True)
    stop = {"flag": False}

    def _handler(sig, frame):
        stop["flag"] = True

    in_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, _handler) for s in (signal.SIGTERM, signal.SIGINT)} if in_main else {}
    total_nimg = int(opts.kimg * 1000)
    t_start = time.time()
    t_snap = time.time()
    t_log, n_log = time.time(), trainer.nimg
    last, acc = {}, {}
    diverged, saved = False, {"it": trainer.it}
    bar = progress(total=total_nimg, desc=f"train {opts.material_class}", unit="img", disable=quiet or None)
    bar.update(trainer.nimg)
    try:
        while trainer.nimg < total_nimg and not stop["flag"]:
            if max_iters is not None and trainer.it >= max_iters:
                break
            if opts.minutes and time.time() - t_start > opts.minutes * 60:
                break
            stats = trainer.step()
            bar.update(opts.batch * world)
            for k, v in stats.items():
                if not math.isfinite(v):
                    kept = (f"keeps its checkpoint of iteration {saved['it']}"
                            if (out / "checkpoint.safetensors").is_file() else "has no checkpoint yet")
                    raise TrainingDiverged(
                        f"non-finite {k} = {v} at iteration {trainer.it}: the step was not saved and {out} {kept}; "
                        f"resume with a lower --lr (this run: {opts.lr:g}) or a higher --r1-gamma")
            last = stats
            for k, v in stats.items():
                acc.setdefault(k, []).append(v)
            if rank == 0 and trainer.it % opts.log_every == 0:
                line = _stats_line(trainer, acc, trainer.nimg - n_log, time.time() - t_log)
                folder.append("stats.jsonl", json.dumps(line) + "\n")
                t_log, n_log = time.time(), trainer.nimg
                acc = {}
            if rank == 0 and time.time() - t_snap > snap_seconds(opts):
                trainer.save(out)
                saved["it"] = trainer.it
                trainer.sample_sheet(out / "samples" / f"sheet_{trainer.nimg // 1000:06d}k.png")
                t_snap = time.time()
    except TrainingDiverged:
        diverged = True
        raise
    finally:
        bar.close()
        if rank == 0 and not diverged:
            trainer.save(out)
            try:
                trainer.sample_sheet(out / "samples" / "latest.png")
            except Exception as e:  # a sheet must never lose a checkpoint
                print(f"sample sheet failed: {e}", file=sys.stderr)
        for s, h in old.items():
            signal.signal(s, h)
    return dict(last, iteration=trainer.it, kimg=trainer.nimg / 1000)
