#!/usr/bin/env python
"""Benchmark the renderers: ms per forward and per forward+backward, built-in torch vs Mitsuba 3.

Mitsuba runs through ``dr.wrap`` (MitsubaRenderer) with the ``lambert_ggx`` flash scene, integrators
``direct`` and ``prb`` at 1/4/16 spp; everything is measured in ONE run so the ratios are comparable.
Each configuration is warmed up (kernel compilation excluded) and the median of ``--iters`` timed
iterations is reported; Dr.Jit work is synchronised with ``dr.sync_thread()`` before the clock stops.

Usage:
    python scripts/bench_render.py [--json] [--res 128 256] [--spp 1 4 16] [--iters 5] [--threads 1]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--spp", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--integrators", nargs="+", default=["direct", "prb"])
    ap.add_argument("--iters", type=int, default=5, help="timed iterations per configuration (median)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from tilegen_mi.render import MitsubaRenderer, render_flash
    from tilegen_mi.render.crosscheck import smooth_test_material
    from tilegen_mi.progress import progress
    from tilegen_mi.jsonio import write_json

    from tilegen_mi.system.backend import mitsuba

    mitsuba()  # chooses a working libLLVM, then initialises Dr.Jit (import drjit only after this)
    import drjit as dr

    def timed(fn, sync):
        for _ in range(args.warmup):
            fn()
            sync()
        ts = []
        for _ in range(args.iters):
            t0 = time.perf_counter()
            fn()
            sync()
            ts.append((time.perf_counter() - t0) * 1000)
        return statistics.median(ts)

    def step_fn(render, base, backward):
        def run():
            if backward:
                leaves = {k: v.detach().clone().requires_grad_(True) for k, v in base.maps().items()}
                img = render(base.replace(**leaves))
                img.mean().backward()
            else:
                with torch.no_grad():
                    render(base)
        return run

    results = []
    configs = [(res, "builtin", None, None) for res in args.res]
    configs += [(res, "mitsuba", integ, spp) for res in args.res for integ in args.integrators for spp in args.spp]
    for res, kind, integ, spp in progress(configs, desc="bench"):
        base = smooth_test_material(res, seed=0)
        if kind == "builtin":
            render, sync = (lambda m: render_flash(m)), (lambda: None)
        else:
            r = MitsubaRenderer("flash", res=res, spp=spp, integrator=integ)
            render, sync = (lambda m, r=r: r(m)), dr.sync_thread
        t_first = time.perf_counter()
        step_fn(render, base, True)()
        sync()
        first = (time.perf_counter() - t_first) * 1000
        fwd = timed(step_fn(render, base, False), sync)
        fb = timed(step_fn(render, base, True), sync)
        results.append({"res": res, "renderer": kind, "integrator": integ, "spp": spp, "fwd_ms": round(fwd, 2),
                        "fwd_bwd_ms": round(fb, 2), "first_fwd_bwd_ms": round(first, 1)})
    builtin = {r["res"]: r for r in results if r["renderer"] == "builtin"}
    for r in results:
        b = builtin[r["res"]]
        r["ratio_fwd_bwd_vs_builtin"] = round(r["fwd_bwd_ms"] / b["fwd_bwd_ms"], 2)
        r["ratio_fwd_vs_builtin"] = round(r["fwd_ms"] / b["fwd_ms"], 2)
    report = {"machine": {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                          "drjit_threads": dr.thread_count(), "platform": platform.platform(),
                          "python": sys.version.split()[0], "torch": torch.__version__, "drjit": dr.__version__},
              "iters": args.iters, "warmup": args.warmup, "material": "smooth_test_material (lambert_ggx scene)",
              "results": results}
    if args.out:
        write_json(args.out, report)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{'res':>4} {'renderer':>8} {'integ':>6} {'spp':>3} {'fwd ms':>8} {'fwd+bwd ms':>10} "
              f"{'x builtin':>9} {'first ms':>8}")
        for r in results:
            print(f"{r['res']:>4} {r['renderer']:>8} {str(r['integrator'] or '-'):>6} {str(r['spp'] or '-'):>3} "
                  f"{r['fwd_ms']:>8.2f} {r['fwd_bwd_ms']:>10.2f} {r['ratio_fwd_bwd_vs_builtin']:>9.2f} "
                  f"{r['first_fwd_bwd_ms']:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
