#!/usr/bin/env python
"""Batch capture throughput: one-by-one ``tilegen capture`` calls vs ``tilegen batch`` on the local pool vs
``tilegen batch --ray`` (a local Ray instance, started by the batch), in one run, on the same photos.

The photos are phone-flash-like renders of held-out procedural stone materials
(:func:`tilegen_mi.capture.target.photo_like_target`, seeds 900000+); the generator is the shipped stone model.
Each method runs in its own processes, as a user would run it; wall time includes process start-up (imports,
the generator load, for Ray the instance start). Reported per method: wall seconds, captures per hour, the
mean capture time inside the process (``run.json`` ``timings.total``); and the generator load time (in this
process, and per batch worker from ``summary.json``), whether the batch captures equal the one-thread CLI
captures (max |difference| of the maps), the CPU kind and the load average before and after.

Usage::

    python scripts/bench_batch.py --json                          # 6 photos, 64 px, 10 steps, builtin renderer
    python scripts/bench_batch.py --photos 8 --size 128 --steps 50 --methods cli1,local,ray --json
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("cli", "cli1", "local", "ray")


def log(msg: str) -> None:
    print(f"[bench_batch] {msg}", file=sys.stderr, flush=True)


def capture_opts(a) -> list:
    return ["--size", str(a.size), "--steps", str(a.steps), "--embed-steps", str(a.embed_steps), "--renderer",
            a.renderer, "--no-tiled"]


def run(cmd: list, env: dict) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    if r.returncode not in (0,):
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


def capture_seconds(folders) -> float:
    ts = [json.loads((f / "run.json").read_text())["timings"]["total"] for f in folders]
    return sum(ts) / len(ts)


def max_map_diff(a: Path, b: Path) -> float:
    from tilegen_mi.maps import load_material

    ma, mb = load_material(a / "material"), load_material(b / "material")
    return max(float((getattr(ma, k) - getattr(mb, k)).abs().max()) for k in ("albedo", "height", "roughness"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--photos", type=int, default=6)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--embed-steps", type=int, default=10)
    p.add_argument("--renderer", default="builtin", choices=("builtin", "mitsuba"))
    p.add_argument("--methods", default=",".join(METHODS),
                   help="cli (one call per photo, --threads = cores), cli1 (one call per photo, --threads 1), "
                        "local (tilegen batch, cores x 1 thread), ray (tilegen batch --ray, cores x 1 thread)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    methods = [m for m in a.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SystemExit(f"--methods: unknown {bad}; use {','.join(METHODS)}")

    from tilegen_mi.batch.cli import usable_cores
    from tilegen_mi.capture.target import photo_like_target
    from tilegen_mi.maps import save_image
    from tilegen_mi.nets import load_model
    from tilegen_mi.system.cpu import cpu_info

    cores = usable_cores()
    env = dict(os.environ, DRJIT_CACHE_DIR=os.environ.get("DRJIT_CACHE_DIR", str(ROOT / ".drjit_cache")))
    py = [sys.executable, "-m", "tilegen_mi"]
    load_before = os.getloadavg()
    out: dict = {"cpu": cpu_info().model, "cores": cores, "load_avg_before": [round(x, 2) for x in load_before],
                 "setting": {"class": "stone", "generator": "shipped", "photos": a.photos, "size": a.size,
                             "steps": a.steps, "embed_steps": a.embed_steps, "renderer": a.renderer, "tiled": False},
                 "methods": {}}
    t0 = time.perf_counter()
    load_model("stone")
    out["generator_load_s_here"] = round(time.perf_counter() - t0, 3)
    with tempfile.TemporaryDirectory(prefix="bench_batch.") as tmp:
        d = Path(tmp)
        (d / "photos").mkdir()
        for k in range(a.photos):
            save_image(d / "photos" / f"s{k}.png", photo_like_target("stone", 900000 + k, res=a.size).photo)
        names = [f"s{k}" for k in range(a.photos)]
        for m in methods:
            log(f"{m} ...")
            if m in ("cli", "cli1"):
                threads = cores if m == "cli" else 1
                wall = sum(run(py + ["capture", str(d / "photos" / f"{n}.png"), "--class", "stone", "--out",
                                     str(d / m / n), "--threads", str(threads)] + capture_opts(a), env) for n in names)
                folders = [d / m / n for n in names]
                rec = {"workers": 1, "threads": threads}
            else:
                cmd = py + ["batch", str(d / "photos"), "--class", "stone", "--out", str(d / m), "--threads", "1"]
                wall = run(cmd + capture_opts(a) + (["--ray"] if m == "ray" else []), env)
                s = json.loads((d / m / "summary.json").read_text())
                if s["counts"]["done"] != a.photos:
                    raise SystemExit(f"{m}: {s['counts']}")
                folders = [d / m / n for n in names]
                secs = sorted(it["seconds"] for it in s["items"])
                rec = {"workers": s["workers"], "threads": s["threads"],
                       "generator_load_s_per_worker": [w["seconds"] for w in s["generator_loads"]],
                       "generator_loads": len(s["generator_loads"]),
                       "worker_s_per_capture_median": round(secs[len(secs) // 2], 2),
                       "startup_s": round(wall - sum(secs) / s["workers"], 2)}
            rec.update(wall_s=round(wall, 2), captures_per_hour=round(a.photos / wall * 3600, 1),
                       capture_s_mean=round(capture_seconds(folders), 2))
            out["methods"][m] = rec
            log(f"{m}: {rec}")
        ref = "cli1" if "cli1" in methods else None
        if ref:
            out["max_map_diff_vs_cli1"] = {m: max(max_map_diff(d / ref / n, d / m / n) for n in names)
                                           for m in methods if m not in (ref, "cli")}
    out["load_avg_after"] = [round(x, 2) for x in os.getloadavg()]
    if "ray" in out["methods"] or "local" in out["methods"]:
        # 1000 photos on N nodes of this kind, one one-thread worker per core: the steady per-capture cost of a
        # worker (median over the captures: preflight, optimisation, write), plus the start-up measured here
        r = out["methods"].get("ray") or out["methods"]["local"]
        c, start = r["worker_s_per_capture_median"], max(0.0, r["startup_s"])
        out["estimate_1000_photos_h"] = {f"{n} nodes x {cores} cores": round((start + 1000 * c / (n * cores)) / 3600, 2)
                                         for n in (1, 4, 16, 64)}
    print(json.dumps(out, indent=1) if a.json else out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
