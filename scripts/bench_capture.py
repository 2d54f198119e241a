#!/usr/bin/env python
"""Synthetic capture benchmark with ground truth: GAN capture, GAN + per-pixel refinement, and the fair
per-pixel baseline.

For every class and held-out seed, a procedural material (:mod:`tilegen_mi.data`; seeds 900000+ are far
from the hashed 62-bit training seeds) is photographed **with a model other than the one in the capture
loop**: Mitsuba's ``principled`` BSDF with a seeded specular level (0.3-0.8), sheen (0.2-0.6) and
clearcoat (0.1-0.4), and phone-like degradations
(:func:`tilegen_mi.capture.target.photo_like_target`: exposure and white-balance jitter, vignetting, an
off-axis flash falloff of a seeded direction, shot and read noise, 8 bits, JPEG at quality 85-95, a
non-tileable crop). Each method captures it; capture and ground truth are then compared without pixel
alignment (the GAN method matches style, not pixels), each rendered by its own model (the capture with
``lambert_ggx``, the ground truth with its ``principled`` variant), light scale 1:

* ``style``: style distance between the two renderings under the capture light (``point``) and novel
  lights: ``moved`` (point light at (1, 1, 4)), ``grazing`` (point light at (3.5, 0, 1.2)) and ``area``
  (soft box); ``style_novel`` is their mean;
* ``photo``: style distance of the capture's own re-render (its light scale and camera field) to the photo;
* ``map_mean`` / ``map_std``: absolute error of each map's mean and spread (albedo, roughness, metallic);
* ``leakage``: correlation of the recovered albedo luminance with the flash falloff (0 = nothing baked in;
  the ground truth's own value is reported as ``leakage_truth``);
* ``seam``: the largest wrap-around seam ratio over the captured maps (about 1 = seamless). The patterns of
  the conditional classes are crops of a larger periodic pattern, not tileable themselves
  (``pattern_seam``), and a conditional generator follows its pattern across the border;
* ``band``: :func:`tilegen_mi.tiling.boundary_band` of the captured albedo (lowest-frequency amplitude / mean).

Time per step (speed levers, renderers, methods, sizes): ``scripts/bench_speed.py --levers``.

Usage::

    python scripts/bench_capture.py --json                       # 4 classes x 4 seeds, 256 px, 500 steps (CPU-hours)
    python scripts/bench_capture.py --size 128 --steps 150 --refine 50 --seeds 900000-900001 --json
    python scripts/bench_capture.py --generator-dir runs --json  # runs/<class>/G_ema.safetensors
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from tilegen_mi.capture.options import COARSE, CaptureOptions
from tilegen_mi.checks import parse_seeds

from tilegen_mi.progress import progress

ROOT = Path(__file__).resolve().parents[1]
#: Method labels of the benchmark -> capture options.
METHOD_OPTIONS = {"gan": {"method": "gan"}, "gan-refine": {"method": "gan"}, "pixel": {"method": "pixel"},
                  "pixel-style": {"method": "pixel-style"}}
GRAZING = """<?xml version="1.0" encoding="utf-8"?>
<scene version="3.0.0">
    <emitter type="point" id="light">
        <point name="position" x="3.5" y="0" z="1.2"/>
        <rgb name="intensity" value="50.26548245743669"/>
    </emitter>
</scene>
"""


def bench_scene_dir() -> Path:
    """A temporary copy of ``scenes/`` with the extra ``grazing`` light (the package's scenes stay as they are)."""
    d = Path(tempfile.mkdtemp(prefix="tilegen_bench_scenes_"))
    for sub in ("bsdfs", "lights"):
        shutil.copytree(ROOT / "scenes" / sub, d / sub)
    (d / "textures").symlink_to(ROOT / "scenes" / "textures")
    shutil.copy(ROOT / "scenes" / "flash.xml", d / "flash.xml")
    (d / "lights" / "grazing.xml").write_text(GRAZING)
    return d


def truth_bsdf(scene_dir: Path, seed: int) -> tuple[str, dict]:
    """Write a seeded ``principled`` variant (specular, sheen, clearcoat) and return its name and values."""
    g = torch.Generator().manual_seed(int(seed) * 31 + 5)
    u = lambda a, b: round(float(a + (b - a) * torch.rand((), generator=g)), 3)  # noqa: E731
    vals = {"specular": u(0.3, 0.8), "sheen": u(0.2, 0.6), "clearcoat": u(0.1, 0.4), "clearcoat_gloss": 0.7}
    text = (scene_dir / "bsdfs" / "principled.xml").read_text()
    extra = "".join(f'            <float name="{k}" value="{v}"/>\n' for k, v in vals.items() if k != "specular")
    text = text.replace('<float name="specular" value="0.5"/>',
                        f'<float name="specular" value="{vals["specular"]}"/>\n{extra}')
    name = f"truth_{seed}"
    (scene_dir / "bsdfs" / f"{name}.xml").write_text(text)
    return name, vals


def map_stats(mat, n: int) -> dict:
    win = mat.map_tensors(lambda t: t[..., :n, :n])
    out = {"albedo_mean": win.albedo.mean((2, 3))[0].tolist(), "albedo_std": win.albedo.std((2, 3))[0].tolist(),
           "roughness_mean": float(win.roughness.mean()), "roughness_std": float(win.roughness.std())}
    if win.metallic is not None:
        out.update(metallic_mean=float(win.metallic.mean()), metallic_std=float(win.metallic.std()))
    return out


def compare(cap, gt, renderers: dict, n: int, gt_renderers: dict | None = None) -> dict:
    """Alignment-free comparison of a captured material with the ground truth (each rendered by its own
    renderer of the same light: ``renderers`` for the capture, ``gt_renderers`` for the truth)."""
    from tilegen_mi.capture.target import flash_falloff, highlight_leakage
    from tilegen_mi.features import get_extractor, style_distance
    from tilegen_mi.maps.color import tonemap
    from tilegen_mi.tiling import boundary_band, seam_ratio

    gt_renderers = gt_renderers or renderers
    ex = get_extractor()
    win = cap.map_tensors(lambda t: t[..., :n, :n])
    res = {"style": {}, "colour": {}}
    with torch.no_grad():
        for name, r in renderers.items():
            a = tonemap(r(win, seed=11))
            b = tonemap(gt_renderers[name](gt, seed=11))
            res["style"][name] = float(style_distance(a, b, ex))
            res["colour"][name] = float((a.mean((2, 3)) - b.mean((2, 3))).abs().mean())
    sc, sg = map_stats(cap, n), map_stats(gt, n)
    res["map_mean"] = {"albedo": sum(abs(x - y) for x, y in zip(sc["albedo_mean"], sg["albedo_mean"])) / 3,
                       "roughness": abs(sc["roughness_mean"] - sg["roughness_mean"]),
                       "roughness_signed": sc["roughness_mean"] - sg["roughness_mean"]}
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
    maps = {"albedo": cap.albedo, "height": cap.height, "roughness": cap.roughness}
    if cap.metallic is not None:
        maps["metallic"] = cap.metallic
    res["seam_maps"] = {k: seam_ratio(v) for k, v in maps.items()}
    res["seam"] = max(res["seam_maps"].values())
    res["band"] = boundary_band(cap.albedo)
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
                   "photo": _mean([r["final"]["style_distance"] for r in rs]),
                   "leakage": _mean([r["leakage"] for r in rs]),
                   "abs_leakage": _mean([abs(r["leakage"]) for r in rs]),
                   "leakage_truth": _mean([r["leakage_truth"] for r in rs]),
                   "seam": _mean([r["seam"] for r in rs]), "seam_max": max(r["seam"] for r in rs),
                   "band": _mean([r["band"] for r in rs]),
                   "capture_loss": _mean([r["final"]["total"] for r in rs]),
                   "seconds": _mean([r["seconds"] for r in rs])}
            for key in ("map_mean", "map_std"):
                agg[key] = {k: _mean([r[key].get(k) for r in rs]) for k in rs[0][key]}
            out[cls][m] = agg
    return out


def targets(summary: dict, default: str, baseline: str = "pixel") -> dict:
    """The benchmark targets, over all classes (means of the per-class means): ``default``'s novel-light
    style distance <= 0.7x the baseline's, |leakage| <= 0.5x, roughness mean error <= 0.08, distance to the
    photo under the capture light <= 1.5x the baseline's."""
    def avg(m, f):
        return _mean([f(d[m]) for d in summary.values() if m in d])

    if not all(default in d and baseline in d for d in summary.values()):
        return {}
    out = {"default": default, "baseline": baseline}
    for key, f, bound in (("style_novel", lambda a: a["style_novel"], 0.7), ("abs_leakage", lambda a: a["abs_leakage"], 0.5),
                          ("photo", lambda a: a["photo"], 1.5)):
        d, b = avg(default, f), avg(baseline, f)
        out[key] = {"default": d, "baseline": b, "ratio": d / b if b else None, "target_ratio": bound,
                    "met": bool(b and d / b <= bound)}
    r = avg(default, lambda a: a["map_mean"]["roughness"])
    out["roughness_mean_error"] = {"default": r, "target": 0.08, "met": r <= 0.08,
                                   "baseline": avg(baseline, lambda a: a["map_mean"]["roughness"])}
    # the same ratios per class: a mean over classes can hide a class where the default loses
    out["per_class"] = {c: {"style_novel": d[default]["style_novel"] / d[baseline]["style_novel"],
                            "abs_leakage": d[default]["abs_leakage"] / max(d[baseline]["abs_leakage"], 1e-12),
                            "photo": d[default]["photo"] / d[baseline]["photo"],
                            "roughness_mean_error": d[default]["map_mean"]["roughness"]}
                        for c, d in summary.items()}
    return out


def run_bench(args) -> dict:
    from tilegen_mi.capture import CaptureOptions, capture
    from tilegen_mi.nets import load_model
    from tilegen_mi.capture.target import photo_like_target
    from tilegen_mi.render import get_renderer
    from tilegen_mi.tiling import seam_ratio

    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    seeds = parse_seeds(args.seeds)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    lights = [s.strip() for s in args.lights.split(",") if s.strip()]
    novel = [L for L in lights if L != "point"]
    n = args.size
    scene_dir = bench_scene_dir()
    scene = str(scene_dir / "flash.xml")
    renderers = {L: get_renderer("mitsuba", scene=scene, res=n, spp=16, light=L) for L in lights}
    rows = []
    gens = {}
    jobs = [(c, s) for c in classes for s in seeds]
    for cls, seed in progress(jobs, desc="bench capture", disable=False):
        bsdf, bsdf_values = truth_bsdf(scene_dir, seed)
        truth_r = {L: get_renderer("mitsuba", scene=scene, res=n, spp=16, light=L, bsdf=bsdf) for L in lights}
        photo_r = get_renderer("mitsuba", scene=scene, res=n, spp=64, bsdf=bsdf)
        g = torch.Generator().manual_seed(int(seed) * 13 + 1)
        ang = float(torch.rand((), generator=g)) * 6.2832
        falloff = (0.9 * torch.cos(torch.tensor(ang)).item(), 0.9 * torch.sin(torch.tensor(ang)).item())
        quality = int(85 + 10 * float(torch.rand((), generator=g)))
        tgt = photo_like_target(cls, seed, res=n, render=lambda m: photo_r(m, seed=seed), falloff_offset=falloff,
                                jpeg_quality=quality)
        for label in methods:
            over = dict(METHOD_OPTIONS[label])
            method = over["method"]
            if method == "gan" and cls not in gens:
                gens[cls] = load_model(cls, args.generator_dir)[0]
            opts = CaptureOptions(steps=args.steps, size=n, renderer=args.renderer, seed=seed, progress=False,
                                  refine=args.refine if label == "gan-refine" else 0, spp=args.spp,
                                  coarse=args.coarse, **over)
            t0 = time.perf_counter()
            G = gens[cls] if method == "gan" else None
            res = capture(tgt.photo, cls, pattern=tgt.pattern if method == "gan" else None, generator=G,
                          options=opts)
            row = {"class": cls, "seed": seed, "method": label, "seconds": time.perf_counter() - t0,
                   "final": res.final, "height_scale": res.height_scale, "light_scale": res.light_scale,
                   "truth_bsdf": bsdf_values, "falloff_offset": falloff, "jpeg_quality": quality,
                   "pattern_seam": None if tgt.pattern is None else seam_ratio(tgt.pattern),
                   "events": res.events, **compare(res.material, tgt.material, renderers, n, truth_r)}
            rows.append(row)
            if args.rows:  # one JSON line per finished capture, so that partial runs can be merged
                with open(args.rows, "a") as f:
                    f.write(json.dumps(row, default=float) + "\n")
            if args.out:
                from tilegen_mi.capture.report import write_outputs

                write_outputs(res, Path(args.out) / f"{cls}_{seed}_{label}", tiled=False,
                              inputs={"photo": f"synthetic {cls} seed {seed}"},
                              extra_materials={"ground_truth": tgt.material}, extra={"bench": row})
    gen_info = {c: g.source["path"] for c, g in gens.items()}
    summary = aggregate(rows, lights, novel)
    default = "gan-refine" if "gan-refine" in methods else "gan"
    shutil.rmtree(scene_dir, ignore_errors=True)
    return {"settings": {"classes": classes, "seeds": seeds, "methods": methods, "lights": lights,
                         "novel_lights": novel, "size": n, "steps": args.steps, "refine": args.refine,
                         "renderer": args.renderer, "spp": args.spp, "coarse": args.coarse, "generators": gen_info, "threads": torch.get_num_threads()},
            "summary": summary, "targets": {m: targets(summary, m) for m in ("gan", "gan-refine") if m in methods},
            "default": default, "rows": rows}


def merge_rows(args) -> dict:
    """Summary and targets of the rows of one or more ``--rows`` files."""
    rows = [json.loads(line) for p in args.merge for line in Path(p).read_text().splitlines() if line.strip()]
    lights = [s.strip() for s in args.lights.split(",") if s.strip()]
    novel = [L for L in lights if L != "point"]
    methods = sorted({r["method"] for r in rows})
    summary = aggregate(rows, lights, novel)
    return {"settings": {"merged": args.merge, "lights": lights, "novel_lights": novel, "methods": methods},
            "summary": summary, "targets": {m: targets(summary, m) for m in ("gan", "gan-refine") if m in methods},
            "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    ap.add_argument("--methods", default="gan,gan-refine,pixel",
                    help=f"comma-separated, of {', '.join(METHOD_OPTIONS)} ")
    ap.add_argument("--lights", default="point,moved,grazing,area",
                    help="capture light first (point), then novel lights")
    ap.add_argument("--size", type=int, default=256, help="photo / render side (default 256, the capture default)")
    ap.add_argument("--steps", type=int, default=500, help="capture steps (default 500, the capture default)")
    ap.add_argument("--refine", type=int, default=150, help="refinement steps of gan-refine (default 150)")
    ap.add_argument("--seeds", default="900000-900003", help="held-out procedural seeds (default 4 per class)")
    ap.add_argument("--renderer", default="mitsuba", choices=("mitsuba", "builtin"))
    ap.add_argument("--spp", type=int, default=CaptureOptions.spp,
                    help=f"Mitsuba samples per pixel in the loop (default {CaptureOptions.spp}, the capture default)")
    ap.add_argument("--coarse", type=float, default=COARSE,
                    help=f"fraction of the steps at half resolution (default {COARSE}, the capture default)")
    ap.add_argument("--generator-dir", default=None, help="folder with <class>.safetensors or <class>/G_ema.safetensors "
                                                          "(default: the shipped weights)")
    ap.add_argument("--out", default=None, help="also write every capture folder here")
    ap.add_argument("--rows", default=None, help="append every finished capture's row (JSON lines) to this file")
    ap.add_argument("--merge", nargs="+", default=None, metavar="ROWS",
                    help="summarise --rows files of earlier (e.g. parallel) runs instead of capturing")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    result = merge_rows(args) if args.merge else run_bench(args)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for cls, d in result["summary"].items():
            for m, a in d.items():
                print(f"{cls:8s} {m:5s} style {a['style']}  novel {a['style_novel']:.4g}  leakage "
                      f"{a['leakage']:+.3f} (truth {a['leakage_truth']:+.3f})  map mean err {a['map_mean']}  "
                      f"seam {a['seam']:.2f}  band {a['band']:.3f}  photo {a['photo']:.4g}  {a['seconds']:.0f}s")
        print(json.dumps(result["targets"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
