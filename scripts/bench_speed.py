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

``--levers`` instead times the capture step's speed levers at 256² (GAN + Mitsuba, tile, fp32), every
``before`` (the step as it was: pattern encoder every step, one feature pyramid per rescale, FFT filtering,
4 spp, 2 threads), each lever alone on top of ``before``, and ``after`` (today's defaults, also with the
built-in renderer and with the per-pixel method), all in one process with the package's OpenMP wait policy
(passive); then ``before`` and ``after`` in a second process with OpenMP's default (spinning) wait. Two
rounds in opposite orders; each row keeps the faster median, so a burst of load on the machine costs one
round, not the row. The coarse-to-fine schedule's row runs each render size's steps and weights their
medians by the schedule (half at N/2, half at N). ``--curve`` adds today's step at 128², 256² and 512² and, with ``--photos``, the
multi-photo step with 1 / 3 / 8 photos at 128².

Usage::

    python scripts/bench_speed.py --json
    python scripts/bench_speed.py --sizes 128,256,512 --precisions fp32,bf16 --json
    python scripts/bench_speed.py --levers --curve --photos 1,3,8 --json
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import statistics
import subprocess
import sys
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
                          threads=threads, coarse=0.0)  # every step at ``size`` (the schedule: --levers)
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


#: Settings of the step as it was and as it is now (see :func:`lever_settings`); a lever row is ``before``
#: with one setting changed. The OpenMP wait policy is read when torch loads: :func:`run_levers` times it in a
#: second process.
BEFORE = {"encoder_once": False, "shared_pyramid": False, "filtering": "fft", "spp": 4, "threads": 2,
          "channels_last": False, "renderer": "mitsuba", "method": "gan", "coarse": 0.0}
AFTER = {**BEFORE, "encoder_once": True, "shared_pyramid": True, "filtering": None, "spp": None, "coarse": None}
LEVERS = {
    "before": {},
    "+ pattern encoder once per capture": {"encoder_once": True},
    "+ one shared feature pyramid": {"shared_pyramid": True},
    "+ separable Gabor filtering": {"filtering": "separable"},
    "+ direct-convolution filtering": {"filtering": "direct"},
    "+ Mitsuba 2 spp": {"spp": 2},
    "+ Mitsuba 1 spp": {"spp": 1},
    "+ 1 thread": {"threads": 1},
    "+ channels-last generator": {"channels_last": True},
    "+ coarse to fine (half the steps at N/2)": {"coarse": 0.5},
}
#: Today's defaults with another renderer or method (for the comparison rows).
VARIANTS = {"after": {}, "after, built-in renderer": {"renderer": "builtin"},
            "after, per-pixel method (fair baseline)": {"method": "pixel"}}


@contextlib.contextmanager
def lever_settings(cfg: dict):
    """Patch the capture code to the lever settings ``cfg`` for the duration (the old behaviours are
    reachable only from this benchmark)."""
    from tilegen_mi.capture import params as params_mod
    from tilegen_mi.features import FeatureExtractor, FilterBank, get_extractor

    init, stats = params_mod.GanParams.__init__, FilterBank.style_statistics
    bank = get_extractor("filterbank")
    filtering = bank.filtering
    if not cfg["encoder_once"]:  # the pattern encoder inside every step, as before
        def per_step(self, *a, **k):
            init(self, *a, **k)
            self.start = None

        params_mod.GanParams.__init__ = per_step
    if not cfg["shared_pyramid"]:
        FilterBank.style_statistics = FeatureExtractor.style_statistics
    if cfg["filtering"]:
        bank.filtering = cfg["filtering"]
    try:
        yield
    finally:
        params_mod.GanParams.__init__, FilterBank.style_statistics, bank.filtering = init, stats, filtering


def lever_step(cfg: dict, size: int, steps: int, warmup: int, models: dict, targets: dict) -> dict:
    """Seconds per step of a tile capture under the lever settings ``cfg`` (median after ``warmup``).

    With a coarse-to-fine schedule (``cfg["coarse"]`` c > 0, or the default where it is None) the capture runs
    ``warmup + steps`` steps at each render size, and a step of the whole schedule is
    ``c x median(coarse steps) + (1 - c) x median(full steps)``, each median after its own ``warmup``."""
    import torch

    from tilegen_mi.capture import CaptureOptions, capture
    from tilegen_mi.capture.target import photo_like_target
    from tilegen_mi.nets import load_model

    torch.set_num_threads(cfg["threads"])
    key = "channels_last" if cfg["channels_last"] else "plain"
    if key not in models:
        G = load_model("tile")[0]
        models[key] = G.to(memory_format=torch.channels_last) if cfg["channels_last"] else G
    if size not in targets:
        targets[size] = photo_like_target("tile", 5, res=size)
    tgt, gan = targets[size], cfg["method"] == "gan"
    times, last = {}, [time.process_time()]

    def record(step, rec):  # wall seconds of the step, and this process's CPU seconds (all its threads)
        now = time.process_time()
        times.setdefault(rec["render_size"], []).append((rec["seconds"], now - last[0]))
        last[0] = now

    c = CaptureOptions.coarse if cfg["coarse"] is None else cfg["coarse"]
    extra = {"spp": cfg["spp"]} if cfg["spp"] else {}
    n = warmup + steps
    opts = CaptureOptions(method=cfg["method"], steps=2 * n if c else n, coarse=0.5 if c else 0.0, size=size,
                          precision="fp32", progress=False, threads=cfg["threads"], renderer=cfg["renderer"], **extra)
    with lever_settings(cfg):
        res = capture(tgt.photo, "tile", pattern=tgt.pattern if gan else None, generator=models[key] if gan else None,
                      options=opts, callback=record)
    # each render size's median after its warm-up, weighted by its share of the schedule
    share = {size // 2: c, size: 1.0 - c} if len(times) > 1 else {r: 1.0 for r in times}
    med = sum(share[r] * statistics.median(w for w, _ in v[warmup:]) for r, v in times.items())
    cpu_med = sum(share[r] * statistics.median(u for _, u in v[warmup:]) for r, v in times.items())
    fixed = res.timings["setup"] + res.timings["init"] + res.timings["first_step"] + res.timings["final"]
    return {"s_per_step": round(med, 4), "cpu_s_per_step": round(cpu_med, 4),
            "projected_500_steps_s": round(fixed + 499 * med, 1)}


def lever_table(names: dict, size: int, steps: int, warmup: int) -> dict:
    """``{name: row}`` for configurations ``names`` (name -> cfg), two rounds in opposite orders, the
    faster median of each kept (a burst of load costs one round, not the row)."""
    models, targets, best = {}, {}, {}
    order = list(names)
    for rnd in (order, order[::-1]):
        for n in rnd:
            r = lever_step(names[n], size, steps, warmup, models, targets)
            if n not in best or r["s_per_step"] < best[n]["s_per_step"]:
                best[n] = r
            print(json.dumps({"config": n, **r}), file=sys.stderr, flush=True)
    return best


def _child(what: str, steps: int, warmup: int, omp: str) -> dict:
    """This script's ``--child WHAT`` in a fresh interpreter with ``OMP_WAIT_POLICY=omp`` (``"default"``:
    a value libgomp ignores, so its default spinning applies; the package keeps a value it finds)."""
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE" if omp == "PASSIVE" else "default-spin")
    arg = json.dumps({"what": what, "steps": steps, "warmup": warmup})
    out = subprocess.run([sys.executable, __file__, "--child", arg], env=env, capture_output=True, text=True)
    sys.stderr.write(out.stderr)
    if out.returncode:
        raise RuntimeError(f"benchmark child failed (exit {out.returncode})")
    return json.loads(out.stdout.strip().splitlines()[-1])


def child_main(job: dict) -> dict:
    """What one ``--child`` process measures: the lever table, or before/after only, or the size curve."""
    steps, warmup = job["steps"], job["warmup"]
    if job["what"] == "levers":
        cfgs = {n: {**BEFORE, **LEVERS[n]} for n in LEVERS}
        cfgs.update({n: {**AFTER, **v} for n, v in VARIANTS.items()})
        return lever_table(cfgs, 256, steps, warmup)
    if job["what"] == "before_after":
        return lever_table({"before": dict(BEFORE), "after": dict(AFTER)}, 256, steps, warmup)
    models, targets = {}, {}
    return {str(n): lever_step(dict(AFTER), n, max(3, steps // (1 + n // 256)), warmup, models, targets)
            for n in (128, 256, 512)}


def run_levers(steps: int, warmup: int, curve: bool, photos: str, kind: str) -> dict:
    """The lever table (OpenMP passive, the package default), the OpenMP rows, the cost curve."""
    passive = _child("levers", steps, warmup, "PASSIVE")
    spin = _child("before_after", steps, warmup, "default")
    base = passive["before"]["s_per_step"]
    rows = [{"lever": n, "omp_wait_policy": "PASSIVE", "size": 256, **r,
             "speedup_vs_before": round(base / r["s_per_step"], 2), "cpu": kind} for n, r in passive.items()]
    rows += [{"lever": f"{n}, OpenMP default (spinning) wait", "omp_wait_policy": "default", "size": 256, **r,
              "speedup_vs_before": round(base / r["s_per_step"], 2), "cpu": kind} for n, r in spin.items()]
    out = {"levers": rows}
    if curve:
        out["curve"] = [{"size": int(n), **r, "cpu": kind} for n, r in _child("curve", steps, warmup, "PASSIVE").items()]
    if photos:
        spec = importlib.util.spec_from_file_location("bench_multi", os.path.join(os.path.dirname(__file__),
                                                                                  "bench_multi.py"))
        bm = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bm)
        counts = [int(c) for c in photos.split(",") if c]
        with contextlib.redirect_stdout(sys.stderr):  # its per-capture lines; this script prints one JSON
            rep = bm.run(["tile"], 1, 128, max(4, steps), ["gan", "pixel"], counts)
        out["photos"] = [{"photos": r["photos"], "method": r["method"], "size": 128,
                          "s_per_step": round(r["per_step_s"], 4), "cpu": kind} for r in rep["rows"]]
    return out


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
    ap.add_argument("--levers", action="store_true", help="time the capture step's speed levers (see above)")
    ap.add_argument("--curve", action="store_true", help="with --levers: today's step at 128, 256 and 512 px")
    ap.add_argument("--photos", default="", help="with --levers: multi-photo step for these photo counts, e.g. 1,3,8")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child_main(json.loads(args.child))))
        return 0

    from tilegen_mi.system.cpu import cpu_info, resolve_precision

    info = cpu_info()
    if args.levers:
        out = {"cpu": info.to_json(), **run_levers(args.steps, args.warmup, args.curve, args.photos, info.kind)}
        print(json.dumps(out, indent=1 if args.json else None))
        return 0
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
