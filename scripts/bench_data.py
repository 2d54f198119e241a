#!/usr/bin/env python
"""Throughput of the procedural data generators: samples per second per class at 128² and 256².

Runs on one CPU thread by default (``--threads``). Each measurement generates ``--count`` samples with
:func:`tilegen_mi.data.sample_batch` after one warm-up sample; augmentation timing is reported separately
as samples/s of :class:`tilegen_mi.data.ProceduralDataset` items (generation + augmentation).

Usage::

    python scripts/bench_data.py --json
    python scripts/bench_data.py --res 128 256 512 --count 20
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--count", type=int, default=24, help="samples per measurement (default 24)")
    ap.add_argument("--classes", nargs="+", default=["tile", "leather", "stone", "metal"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from tilegen_mi.data import ProceduralDataset, sample_batch

    result = {"threads": args.threads, "count": args.count, "cpu_count": os.cpu_count(),
              "machine": platform.machine(), "torch": torch.__version__, "samples_per_second": {},
              "dataset_items_per_second": {}, "cpu_samples_per_second": {}, "cost_ratio_256_vs_128": {},
              "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    for res in args.res:
        for cls in args.classes:
            sample_batch(cls, [0], res=res)  # warm-up (FFT plans, caches)
            t, c = time.perf_counter(), time.process_time()
            sample_batch(cls, list(range(1, args.count + 1)), res=res)
            dt, dc = time.perf_counter() - t, time.process_time() - c
            result["samples_per_second"].setdefault(cls, {})[str(res)] = round(args.count / dt, 2)
            result["cpu_samples_per_second"].setdefault(cls, {})[str(res)] = round(args.count / max(dc, 1e-9), 2)
            ds = ProceduralDataset(cls, res=res, length=args.count, seed=1, augment=True)
            t = time.perf_counter()
            for i in range(len(ds)):
                ds[i]
            dt = time.perf_counter() - t
            result["dataset_items_per_second"].setdefault(cls, {})[str(res)] = round(args.count / dt, 2)
    for cls, d in result["cpu_samples_per_second"].items():
        if "128" in d and "256" in d:
            result["cost_ratio_256_vs_128"][cls] = round(d["128"] / d["256"], 2)
    result["note"] = ("samples_per_second is wall-clock; cpu_samples_per_second uses process CPU time and is "
                      "less sensitive to other load on the machine (see load_average_1min)")
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for key in ("samples_per_second", "cpu_samples_per_second", "dataset_items_per_second"):
            print(key)
            for cls, d in result[key].items():
                print(f"  {cls:8s} " + "  ".join(f"{r}px: {v:7.1f}/s" for r, v in d.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
