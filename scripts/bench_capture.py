#!/usr/bin/env python
"""Synthetic capture benchmark with ground truth: GAN (W+N) capture vs the per-pixel baseline.

For every class and held-out seed, a procedural material (:mod:`tilegen_mi.data`; seeds 900000+ are far
from the hashed 62-bit training seeds) is rendered as a phone-flash-like photo
(:func:`tilegen_mi.capture.target.photo_like_target`: off-axis flash, vignetting, noise, 8-bit, a
non-tileable crop). Both methods capture it; capture and ground truth are then compared without pixel
alignment (the GAN method matches style, not pixels):

* ``style``: style distance between the two Mitsuba renderings (flash scene, 16 spp, light scale 1) under
  the capture light (``point``) and novel lights (``moved`` point light, ``area`` soft box, ...);
* ``colour``: mean absolute difference of the renderings' mean display colour;
* ``map_mean`` / ``map_std``: absolute error of each map's mean and spread (albedo, roughness, metallic);
* ``leakage``: correlation of the recovered albedo luminance with the flash falloff (0 = nothing baked in;
  the ground truth's own value is reported as ``leakage_truth``);
* ``seam``: wrap-around seam ratio of the captured albedo (about 1 = tileable).

``--timing`` instead measures seconds per step at 256^2 (tile generator + pattern) with Mitsuba and with
the built-in renderer, in one run, and projects a 500-step capture.

Usage::

    python scripts/bench_capture.py --json                           # 4 classes x 4 seeds, 128 px, 200 steps
    python scripts/bench_capture.py --classes stone --seeds 900000-900001 --steps 50
    python scripts/bench_capture.py --timing --json
    python scripts/bench_capture.py --generator-dir runs --json      # runs/<class>/G_ema.safetensors
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from tilegen_mi.util import parse_seeds, progress


def map_stats(mat, n: int) -> dict:
    win = mat.map_tensors(lambda t: t[..., :n, :n])
    out = {"albedo_mean": win.albedo.mean((2, 3))[0].tolist(), "albedo_std": win.albedo.std((2, 3))[0].tolist(),
           "roughness_mean": float(win.roughness.mean()), "roughness_std": float(win.roughness.std())}
    if win.metallic is not None:
        out.update(metallic_mean=float(win.metallic.mean()), metallic_std=float(win.metallic.std()))
    return out


def compare(cap, gt, renderers: dict, n: int) -> dict:
    """Alignment-free comparison of a captured material with the ground truth."""
    from tilegen_mi.capture.target import flash_falloff, highlight_leakage
    from tilegen_mi.features import get_extractor, style_distance
    from tilegen_mi.maps.color import tonemap
    from tilegen_mi.tiling import seam_ratio

    ex = get_extractor()
    win = cap.map_tensors(lambda t: t[..., :n, :n])
    res = {"style": {}, "colour": {}}
    with torch.no_grad():
        for name, r in renderers.items():
            a = tonemap(r(win, seed=11))
            b = tonemap(r(gt, seed=11))
            res["style"][name] = float(style_distance(a, b, ex))
            res["colour"][name] = float((a.mean((2, 3)) - b.mean((2, 3))).abs().mean())
    sc, sg = map_stats(cap, n), map_stats(gt, n)
    res["map_mean"] = {"albedo": sum(abs(x - y) for x, y in zip(sc["albedo_mean"], sg["albedo_mean"])) / 3,
                       "roughness": abs(sc["roughness_mean"] - sg["roughness_mean"])}
    res["map_std"] = {"albedo": sum(abs(x - y) for x, y in zip(sc["albedo_std"], sg["albedo_std"])) / 3,
                      "roughness": abs(sc["roughness_std"] - sg["roughness_std"])}
    if gt.metallic is not None:
        cm = sc.get("metallic_mean", 0.0)
        cs = sc.get("metallic_std", 0.0)
        res["map_mean"]["metallic"] = abs(cm - sg["metallic_mean"])
        res["map_std"]["metallic"] = abs(cs - sg["metallic_std"])
    f = flash_falloff(n)
    res["leakage"] = highlight_leakage(win.albedo, f)
    res["leakage_truth"] = highlight_leakage(gt.albedo, f)
    res["seam"] = seam_ratio(cap.albedo)
    return res


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def aggregate(rows: list[dict], lights: list[str], novel: list[str]) -> dict:
    out = {}
    for cls in sorted({r["class"] for r in rows}):
        out[cls] = {}
        for m in sorted({r["method"] for r in rows if r["class"] == cls}):
            rs = [r for r in rows if r["class"] == cls and r["method"] == m]
            agg = {"n": len(rs),
                   "style": {L: _mean([r["style"][L] for r in rs]) for L in lights},
                   "colour": {L: _mean([r["colour"][L] for r in rs]) for L in lights},
                   "style_novel": _mean([r["style"][L] for r in rs for L in novel]),
                   "leakage": _mean([r["leakage"] for r in rs]),
                   "abs_leakage": _mean([abs(r["leakage"]) for r in rs]),
                   "leakage_truth": _mean([r["leakage_truth"] for r in rs]),
                   "seam": _mean([r["seam"] for r in rs]),
                   "capture_loss": _mean([r["final"]["total"] for r in rs]),
                   "seconds": _mean([r["seconds"] for r in rs])}
            for key in ("map_mean", "map_std"):
                agg[key] = {k: _mean([r[key].get(k) for r in rs]) for k in rs[0][key]}
            out[cls][m] = agg
        if {"gan", "pixel"} <= set(out[cls]):
            g, p = out[cls]["gan"], out[cls]["pixel"]
            out[cls]["gan_better"] = {"style_novel": g["style_novel"] < p["style_novel"],
                                      "leakage": g["abs_leakage"] < p["abs_leakage"]}
    return out


def run_bench(args) -> dict:
    from tilegen_mi.capture import CaptureOptions, capture, class_generator
    from tilegen_mi.capture.target import photo_like_target
    from tilegen_mi.render import get_renderer

    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    seeds = parse_seeds(args.seeds)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    lights = [s.strip() for s in args.lights.split(",") if s.strip()]
    novel = [L for L in lights if L != "point"]
    n = args.size
    renderers = {L: get_renderer("mitsuba", res=n, spp=16, light=L) for L in lights}
    rows = []
    gens = {}
    jobs = [(c, s, m) for c in classes for s in seeds for m in methods]
    for cls, seed, method in progress(jobs, desc="bench capture", disable=False):
        if method == "gan" and cls not in gens:
            gens[cls] = class_generator(cls, args.generator_dir)
        tgt = photo_like_target(cls, seed, res=n)
        opts = CaptureOptions(method=method, steps=args.steps, size=n, renderer=args.renderer, seed=seed,
                              progress=False)
        t0 = time.perf_counter()
        G = gens[cls] if method == "gan" else None
        res = capture(tgt.photo, cls, pattern=tgt.pattern if method == "gan" else None, generator=G, options=opts)
        row = {"class": cls, "seed": seed, "method": method, "seconds": time.perf_counter() - t0,
               "final": res.final, "height_scale": res.height_scale, "light_scale": res.light_scale,
               "events": res.events, **compare(res.material, tgt.material, renderers, n)}
        rows.append(row)
        if args.out:
            from tilegen_mi.capture.report import write_outputs

            write_outputs(res, Path(args.out) / f"{cls}_{seed}_{method}", tiled=False,
                          inputs={"photo": f"synthetic {cls} seed {seed}"},
                          extra_materials={"ground_truth": tgt.material}, extra={"bench": row})
    gen_info = {c: g.source["path"] for c, g in gens.items()}
    return {"settings": {"classes": classes, "seeds": seeds, "methods": methods, "lights": lights,
                         "novel_lights": novel, "size": n, "steps": args.steps, "renderer": args.renderer,
                         "generators": gen_info, "threads": torch.get_num_threads()},
            "summary": aggregate(rows, lights, novel), "rows": rows}


def run_timing(args) -> dict:
    """Seconds per capture step at 256^2 with Mitsuba and the built-in renderer, measured in one run."""
    from tilegen_mi.capture import CaptureOptions, capture, class_generator
    from tilegen_mi.capture.target import photo_like_target

    G = class_generator("tile", args.generator_dir)
    tgt = photo_like_target("tile", 900000, res=256)
    out = {"size": 256, "steps": args.timing_steps, "generator": G.source["path"],
           "threads": torch.get_num_threads()}
    for method in ("gan", "pixel"):
        for r in ("mitsuba", "builtin"):
            opts = CaptureOptions(method=method, steps=args.timing_steps, size=256, renderer=r, progress=False,
                                  init="mean")
            c0 = time.process_time()
            res = capture(tgt.photo, "tile", pattern=tgt.pattern if method == "gan" else None,
                          generator=G if method == "gan" else None, options=opts)
            cpu = time.process_time() - c0
            steady = res.timings["per_step_after_first"]
            out[f"{method}_{r}"] = {"s_per_step": round(steady, 4), "first_step_s": round(res.timings["first_step"], 3),
                                    "setup_s": round(res.timings["setup"], 3),
                                    "cpu_s_per_step": round(cpu / max(1, args.timing_steps), 4),
                                    "projected_500_steps_s": round(res.timings["setup"] + res.timings["first_step"]
                                                                   + 499 * steady, 1)}
    out["mitsuba_over_builtin_gan"] = round(out["gan_mitsuba"]["s_per_step"] / out["gan_builtin"]["s_per_step"], 3)
    out["mitsuba_over_builtin_pixel"] = round(out["pixel_mitsuba"]["s_per_step"] / out["pixel_builtin"]["s_per_step"], 3)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    ap.add_argument("--seeds", default="900000-900003", help="held-out procedural seeds (default 4 per class)")
    ap.add_argument("--methods", default="gan,pixel")
    ap.add_argument("--lights", default="point,moved,area", help="capture light first (point), then novel lights")
    ap.add_argument("--size", type=int, default=128, help="photo / render side (default 128)")
    ap.add_argument("--steps", type=int, default=200, help="capture steps (default 200)")
    ap.add_argument("--renderer", default="mitsuba", choices=("mitsuba", "builtin"))
    ap.add_argument("--generator-dir", default=None, help="folder with <class>.safetensors or <class>/G_ema.safetensors "
                                                          "(default: the shipped weights)")
    ap.add_argument("--out", default=None, help="also write every capture folder here")
    ap.add_argument("--timing", action="store_true", help="measure s/step at 256^2, Mitsuba vs built-in")
    ap.add_argument("--timing-steps", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    result = run_timing(args) if args.timing else run_bench(args)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        if args.timing:
            for k, v in result.items():
                print(k, v)
        else:
            for cls, d in result["summary"].items():
                for m, a in d.items():
                    if m == "gan_better":
                        print(f"{cls:8s} GAN better than pixel: {a}")
                        continue
                    print(f"{cls:8s} {m:5s} style {a['style']}  novel {a['style_novel']:.4g}  leakage "
                          f"{a['leakage']:+.3f} (truth {a['leakage_truth']:+.3f})  map mean err {a['map_mean']}  "
                          f"seam {a['seam']:.2f}  {a['seconds']:.0f}s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
