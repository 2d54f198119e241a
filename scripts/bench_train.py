#!/usr/bin/env python
"""Training throughput: images per second of full G+D iterations, per class, measured in one run.

Reports wall-clock images/s and images per CPU-second of this process (the throughput one dedicated
core would give, robust to other load on a shared machine). One iteration = a D step (G forward without grad, D on real and fake, lazy R1 every 16 iterations) and
a G step (G forward + D, L_shift every 4 iterations for conditional classes), exactly as ``tilegen train``
runs it, on an in-memory stand-in batch (data cost excluded). Also times the tileable ops chosen for CPU
speed against their straightforward alternatives (ratios, same process, same inputs).

Usage::

    python scripts/bench_train.py --json [--iters 16] [--threads 1] [--classes tile,stone]
"""
from __future__ import annotations

import argparse
import json
import time

import torch
import torch.nn.functional as F

from tilegen_mi import periodic, training
from tilegen_mi.nets import ops
from tilegen_mi.training.options import default


def bench_class(cls: str, iters: int, warmup: int, **kw) -> dict:
    o = training.TrainingOptions.for_class(cls, procedural=True, device="cpu", **kw)
    r, c = o.res, o.out_channels
    g = torch.Generator().manual_seed(0)
    bank = training.MapBank(torch.rand(32, c, r, r, generator=g),
                            torch.rand(32, 1, r, r, generator=g) if o.conditional else None, 1.0)
    tr = training.Trainer(o, bank)
    for _ in range(warmup):
        tr.step()
    tr.it = 0  # so the lazy regularisers run at their usual rate within the timed window
    t, c0 = time.perf_counter(), time.process_time()
    for _ in range(iters):
        tr.step()
    dt, dc = time.perf_counter() - t, time.process_time() - c0
    params_g = sum(p.numel() for p in tr.G.parameters())
    params_d = sum(p.numel() for p in tr.D.parameters())
    return {"class": cls, "res": r, "batch": o.batch, "img_per_s": round(iters * o.batch / dt, 3),
            "img_per_cpu_s": round(iters * o.batch / dc, 3),
            "s_per_iter": round(dt / iters, 4), "G_params": params_g, "D_params": params_d}


def _time(fn, x, n=10):
    x = x.detach().requires_grad_(True)
    fn(x).sum().backward()
    t = time.process_time()
    for _ in range(n):
        fn(x).sum().backward()
    return (time.process_time() - t) / n


def bench_ops() -> dict:
    """Forward+backward time ratios: chosen implementation / alternative (< 1 = chosen is faster)."""
    x = torch.randn(8, 32, 64, 64)
    pad_ref = lambda t: F.pad(t, (1, 1, 1, 1), mode="circular")

    def up_ref(t):  # the explicit periodic formula with rolls and stacks
        b, c, h, w = t.shape
        t = torch.stack([0.75 * t + 0.25 * torch.roll(t, 1, 2), 0.75 * t + 0.25 * torch.roll(t, -1, 2)], 3)
        t = t.reshape(b, c, 2 * h, w)
        t = torch.stack([0.75 * t + 0.25 * torch.roll(t, 1, 3), 0.75 * t + 0.25 * torch.roll(t, -1, 3)], 4)
        return t.reshape(b, c, 2 * h, 2 * w)

    xs = torch.randn(8, 32, 32, 32)
    return {
        "circular_pad_cat_vs_F.pad": round(_time(lambda t: periodic.circular_pad(t, 1), x) / _time(pad_ref, x), 3),
        "upsample_interp_vs_roll_stack": round(_time(ops.upsample2x, xs) / _time(up_ref, xs), 3),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    ap.add_argument("--iters", type=int, default=16, help="timed iterations per class (default 16)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--res", type=int, default=default("res"))
    ap.add_argument("--batch", type=int, default=default("batch"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = [bench_class(c, args.iters, args.warmup, res=args.res, batch=args.batch)
            for c in args.classes.split(",")]
    base = rows[0]["img_per_cpu_s"]
    for r in rows:
        r["cpu_ratio_to_first"] = round(r["img_per_cpu_s"] / base, 3)
    out = {"threads": args.threads, "classes": rows, "ops_time_ratio": bench_ops(),
           "note": "img_per_s is wall-clock (depends on machine load); img_per_cpu_s divides by this process's "
                   "CPU time, i.e. the throughput of one dedicated core"}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for r in rows:
            print(f"{r['class']:8s} {r['img_per_s']:8.2f} img/s wall, {r['img_per_cpu_s']:8.2f} img per CPU-s "
                  f"({r['s_per_iter']:.3f} s/iter, x{r['cpu_ratio_to_first']})")
        print(out["ops_time_ratio"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
