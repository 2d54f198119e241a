#!/usr/bin/env python
"""Speed of the capture step and of training on this CPU, per precision, and whether ``--precision auto``
picked the faster one.

Every row names the CPU kind (:func:`tilegen_mi.system.cpu.cpu_info`). Measured in one run, one after the
other, so the rows share the machine's load (quote them as ratios):

* ``capture``: seconds per step of a tile capture (shipped generator, procedural pattern, the default loss,
  Mitsuba in the loop unless ``--renderer builtin``) at each ``--sizes`` side, for each precision, the median
  of ``--steps`` steps after ``--warmup`` steps; the projected wall time of a 500-step capture;
* ``train``: images per second of ``--train-iters`` training iterations at 128², batch 8, for each precision;
* ``auto``: what ``auto`` resolves to and why, and ``auto_is_fastest``: whether that precision was within 5 %
  of the fastest measured one for every capture size and for training (the check that auto is never the
  slow choice lives here, not in a timed test).

Usage::

    python scripts/bench_speed.py --json
    python scripts/bench_speed.py --sizes 128,256,512 --precisions fp32,bf16 --json
"""
from __future__ import annotations

import argparse
import json
import statistics
import time


def capture_seconds(size: int, precision: str, steps: int, warmup: int, renderer: str, threads: int) -> float:
    """Median seconds per step of a tile capture at ``size``."""
    import torch

    from tilegen_mi.capture import CaptureOptions, capture
    from tilegen_mi.capture.target import photo_like_target
    from tilegen_mi.nets import load_model

    torch.set_num_threads(threads)
    G, _ = load_model("tile")
    tgt = photo_like_target("tile", 5, res=size)
    times = []
    opts = CaptureOptions(steps=warmup + steps, size=size, renderer=renderer, precision=precision, progress=False,
                          threads=threads)
    capture(tgt.photo, "tile", pattern=tgt.pattern, generator=G, options=opts,
            callback=lambda step, rec: times.append(rec["seconds"]))
    return statistics.median(times[warmup:])


def train_img_s(precision: str, iters: int, threads: int) -> float:
    """Images per second of ``iters`` training iterations (tile, 128², batch 8, procedural bank of 64)."""
    import torch

    from tilegen_mi.training.bank import build_bank
    from tilegen_mi.training.options import TrainingOptions
    from tilegen_mi.training.trainer import Trainer

    torch.set_num_threads(threads)
    opts = TrainingOptions.for_class("tile", procedural=True, precision=precision, cache_size=64, threads=threads)
    tr = Trainer(opts, build_bank(opts))
    for _ in range(3):  # warm-up (allocations, the first lazy R1 pass)
        tr.step()
    t0 = time.perf_counter()
    for _ in range(iters):
        tr.step()
    return iters * opts.batch / (time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="256", help="capture sides, comma-separated (default 256)")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--renderer", default="mitsuba", choices=("mitsuba", "builtin"))
    ap.add_argument("--train-iters", type=int, default=12, help="training iterations per precision (0: skip)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from tilegen_mi.system.cpu import cpu_info, resolve_precision

    info = cpu_info()
    auto = resolve_precision("auto", threads=args.threads)
    precisions = [p for p in args.precisions.split(",") if p]
    rows = []
    for size in [int(s) for s in args.sizes.split(",") if s]:
        for p in precisions:
            s = capture_seconds(size, p, args.steps, args.warmup, args.renderer, args.threads)
            rows.append({"what": "capture", "size": size, "precision": p, "renderer": args.renderer,
                         "s_per_step": round(s, 4), "projected_500_steps_s": round(500 * s, 1),
                         "threads": args.threads, "cpu": info.kind})
    if args.train_iters:
        for p in precisions:
            rows.append({"what": "train", "res": 128, "batch": 8, "precision": p,
                         "img_s": round(train_img_s(p, args.train_iters, args.threads), 2),
                         "threads": args.threads, "cpu": info.kind})

    def fastest(group, key, lower_is_better):
        best = min(group, key=lambda r: r[key]) if lower_is_better else max(group, key=lambda r: r[key])
        mine = next(r for r in group if r["precision"] == auto.precision)
        ratio = mine[key] / best[key] if lower_is_better else best[key] / mine[key]
        return ratio <= 1.05, round(ratio, 3)

    checks = []
    if auto.precision in precisions:
        for size in sorted({r["size"] for r in rows if r["what"] == "capture"}):
            ok, ratio = fastest([r for r in rows if r["what"] == "capture" and r["size"] == size], "s_per_step", True)
            checks.append({"capture_size": size, "auto_within_5pct_of_fastest": ok, "auto_time_over_best": ratio})
        tr = [r for r in rows if r["what"] == "train"]
        if tr:
            ok, ratio = fastest(tr, "img_s", False)
            checks.append({"train": True, "auto_within_5pct_of_fastest": ok, "best_rate_over_auto": ratio})
    out = {"cpu": info.to_json(), "auto": auto.to_json(), "rows": rows, "auto_checks": checks,
           "auto_is_fastest": all(c["auto_within_5pct_of_fastest"] for c in checks) if checks else None}
    print(json.dumps(out, indent=1 if args.json else None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
