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


# -- speed levers -------------------------------------------------------------------------------------
def _cat_pad(x, p):
    """The previous wrap-around padding: two concatenations, autograd of cat backward."""
    if p == 0:
        return x
    x = torch.cat([x[:, :, -p:], x, x[:, :, :p]], dim=2)
    return torch.cat([x[..., -p:], x, x[..., :p]], dim=3)


def _conv_phase(self, pattern, noise=None):
    """The previous pattern phase: a float64 conv2d (slow path on CPU), same result."""
    s = self.cfg.total_stride
    b, _, h, w = pattern.shape

    def fold(x):
        return x.reshape(x.shape[0], h // s, s, w // s, s).sum(dim=(1, 3)).reshape(x.shape[0], s * s)

    with torch.no_grad():
        g = torch.Generator().manual_seed(20240517)
        k = torch.randn(1, 1, 5, 5, generator=g, dtype=torch.float64)
        x = pattern.detach().to(torch.float64) * 2.0 - 1.0
        score = fold(F.conv2d(F.pad(x, (2, 2, 2, 2), mode="circular"), k).square())
        if noise is not None:
            top = score.max(dim=1, keepdim=True).values
            tied = score >= top - 1e-9 * top.abs().clamp_min(1e-30)
            tie_break = fold(noise.detach().to(torch.float64)[:, :1]).expand(b, -1)
            score = torch.where(tied, tie_break, torch.full_like(tie_break, -float("inf")))
        idx = score.argmax(dim=1)
    return torch.stack([idx // s, idx % s], dim=1)


#: name -> (options, use the previous padding and phase implementations, threads)
LEVERS = {
    "fp32, previous pad+phase": (dict(precision="fp32"), True, 1),
    "fp32": (dict(precision="fp32"), False, 1),
    "bf16 autocast": (dict(precision="bf16"), False, 1),
    "bf16, r1_every 32": (dict(precision="bf16", r1_every=32), False, 1),
    "bf16, 2 threads": (dict(precision="bf16"), False, 2),
    "bf16, channel_base 2048": (dict(precision="bf16", channel_base=2048), False, 1),
}


def bench_levers(cls: str, iters: int, warmup: int, res: int, batch: int) -> list:
    """Each speed lever of one class in turn, in the same process (ratios to the first row)."""
    from tilegen_mi.nets.generator import TileGenerator

    rows = []
    orig_pad, orig_phase = ops.circular_pad, TileGenerator.pattern_phase
    for name, (kw, previous, threads) in LEVERS.items():
        ops.circular_pad = _cat_pad if previous else orig_pad
        TileGenerator.pattern_phase = _conv_phase if previous else orig_phase
        torch.set_num_threads(threads)
        try:
            r = bench_class(cls, iters, warmup, res=res, batch=batch, **kw)
        finally:
            ops.circular_pad, TileGenerator.pattern_phase = orig_pad, orig_phase
        rows.append({"lever": name, "threads": threads, **r})
    for r in rows:
        r["wall_ratio_to_first"] = round(r["img_per_s"] / rows[0]["img_per_s"], 3)
        r["cpu_ratio_to_first"] = round(r["img_per_cpu_s"] / rows[0]["img_per_cpu_s"], 3)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    ap.add_argument("--iters", type=int, default=16, help="timed iterations per class (default 16)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--res", type=int, default=default("res"))
    ap.add_argument("--batch", type=int, default=default("batch"))
    ap.add_argument("--levers", action="store_true",
                    help="time every speed lever (precision, padding/phase implementation, threads, lazy R1, "
                         "width) on the first class instead of the per-class table")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.levers:
        cls = args.classes.split(",")[0]
        rows = bench_levers(cls, args.iters, args.warmup, args.res, args.batch)
        out = {"class": cls, "levers": rows, "load_avg": list(__import__("os").getloadavg())}
        if args.json:
            print(json.dumps(out, indent=1))
        else:
            for r in rows:
                print(f"{r['lever']:28s} {r['img_per_s']:7.2f} img/s ({r['wall_ratio_to_first']:.2f}x), "
                      f"{r['img_per_cpu_s']:7.2f} img/CPU-s ({r['cpu_ratio_to_first']:.2f}x)")
        return 0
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
