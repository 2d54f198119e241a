#!/usr/bin/env python
"""Memory check of the torch -> Mitsuba bridge: many forward+backward iterations through ``dr.wrap``.

Each iteration renders the current maps with :class:`MitsubaRenderer` (flash scene, lambert_ggx), takes an
MSE loss against a fixed target, back-propagates through ``dr.wrap`` into the torch maps, height_scale
and light_scale, and takes an Adam step (a capture-style optimisation loop). Only ``loss.item()`` is kept.
Resident memory (VmRSS) is sampled after the warm-up and every ``--every`` iterations; the check passes
when the final RSS is within ``--tolerance`` (default 10%) of the post-warm-up value.

Usage:
    python scripts/memory_wrap.py [--iters 1000] [--res 128] [--spp 4] [--out memory_wrap.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def rss_mb() -> float:
    """Current resident set size in MiB (Linux /proc; falls back to the peak RSS elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=50, help="iterations before the reference RSS sample")
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--integrator", default="direct")
    ap.add_argument("--every", type=int, default=50, help="RSS sampling period (iterations)")
    ap.add_argument("--tolerance", type=float, default=0.10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="write the JSON report here too")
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

    r = MitsubaRenderer("flash", res=args.res, spp=args.spp, integrator=args.integrator)
    with torch.no_grad():
        target = render_flash(smooth_test_material(args.res, seed=1))
    init = smooth_test_material(args.res, seed=2)
    logits = {k: torch.logit(v.clamp(0.02, 0.98)).requires_grad_(True) for k, v in init.maps().items()}
    hs = torch.tensor(float(init.height_scale), requires_grad=True)
    ls = torch.tensor(1.0, requires_grad=True)
    opt = torch.optim.Adam([*logits.values(), hs, ls], lr=0.01)

    losses, samples = [], []
    rss_warm = None
    t0 = time.perf_counter()
    for it in progress(range(args.iters + args.warmup), desc="fwd+bwd"):
        opt.zero_grad(set_to_none=True)
        m = init.replace(height_scale=hs, **{k: torch.sigmoid(v) for k, v in logits.items()})
        img = r(m, light_scale=ls)
        loss = torch.nn.functional.mse_loss(img, target)
        loss.backward()
        opt.step()
        losses.append(loss.item())
        del img, loss, m
        done = it + 1 - args.warmup
        if done == 0:
            dr.sync_thread()
            rss_warm = rss_mb()
            samples.append({"iter": 0, "rss_mb": round(rss_warm, 1)})
            t_warm = time.perf_counter()
        elif done > 0 and (done % args.every == 0 or done == args.iters):
            samples.append({"iter": done, "rss_mb": round(rss_mb(), 1)})
    dr.sync_thread()
    elapsed = time.perf_counter() - t_warm
    rss_end = rss_mb()
    growth = (rss_end - rss_warm) / rss_warm
    peak = max(s["rss_mb"] for s in samples)
    report = {"iters": args.iters, "warmup": args.warmup, "res": args.res, "spp": args.spp,
              "integrator": args.integrator, "rss_after_warmup_mb": round(rss_warm, 1),
              "rss_end_mb": round(rss_end, 1), "rss_peak_sampled_mb": peak, "growth_fraction": round(growth, 4),
              "peak_growth_fraction": round((peak - rss_warm) / rss_warm, 4), "tolerance": args.tolerance,
              "passed": abs(growth) <= args.tolerance, "ms_per_iteration": round(elapsed / args.iters * 1000, 2),
              "loss_first": losses[0], "loss_last": losses[-1], "total_seconds": round(time.perf_counter() - t0, 1),
              "samples": samples}
    if args.out:
        write_json(args.out, report)
    print(json.dumps(report, indent=1))
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
