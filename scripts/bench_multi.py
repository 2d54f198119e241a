"""Synthetic multi-photo benchmark with ground truth (docs/multiview.md).

For each class and held-out procedural material (``tilegen_mi.data.sample_material``, seeds from 9000 up,
not used in training): photos are rendered by Mitsuba in rectified views with the ``principled`` BSDF (not
the ``lambert_ggx`` model in the loop) at hand-held-phone positions (camera 3.4-4 units above the plane,
up to ~1.3 units off-centre, flash 0.3 units beside the lens), degraded like photos (per-photo exposure
x U(0.85, 1.15), Gaussian noise sigma 0.01 on display values, 8-bit quantisation). The first K in {1, 2, 3}
photos are captured (GAN and per-pixel baseline, same photos, Mitsuba rectified renderer in the loop,
free per-photo exposure); the held-out position (the last one) is predicted and compared:

- held-out: style distance and mean-colour error of the re-render vs the held-out photo (validate metrics);
- maps: |mean| and |std| errors of roughness and albedo (luminance) vs the ground truth.

Usage::

    python scripts/bench_multi.py --json --classes stone metal --size 32 --steps 20 --materials 1
"""
from __future__ import annotations

import argparse
import json
import math
import time

import torch

from tilegen_mi.capture.multi import capture_multi
from tilegen_mi.capture.views import View
from tilegen_mi.data import sample_material
from tilegen_mi.maps.color import tonemap
from tilegen_mi.render.rectified import RectifiedMitsubaRenderer
from tilegen_mi.capture.validate import compare_images

I0 = 16 * math.pi
#: (camera, light) of hand-held flash photos; the last one is held out.
POSITIONS = [((0.0, 0.0, 4.0), (0.3, 0.0, 4.0)), ((1.2, 0.5, 3.6), (1.5, 0.5, 3.6)),
             ((-1.0, -0.9, 3.8), (-0.7, -0.9, 3.8)), ((-1.3, 0.6, 3.7), (-1.0, 0.6, 3.7)),
             ((0.2, 1.3, 3.5), (0.5, 1.3, 3.5)), ((1.4, -0.4, 3.9), (1.7, -0.4, 3.9)),
             ((-0.5, -1.4, 3.6), (-0.2, -1.4, 3.6)), ((-1.4, -0.2, 3.5), (-1.1, -0.2, 3.5)),
             ((0.6, -1.3, 3.4), (0.9, -1.3, 3.4))]  # the last one is held out


def photo_views():
    return [View(c, l, I0, name=f"pos{k}") for k, (c, l) in enumerate(POSITIONS)]


def make_photos(mat, views, seed: int, photo_bsdf: str = "principled"):
    g = torch.Generator().manual_seed(seed)
    r = RectifiedMitsubaRenderer(views, bsdf=photo_bsdf)
    with torch.no_grad():
        lin = r(mat)
    exposure = 0.85 + 0.3 * torch.rand(len(views), generator=g)
    disp = tonemap(lin * exposure.view(-1, 1, 1, 1))
    disp = (disp + 0.01 * torch.randn(disp.shape, generator=g)).clamp(0, 1)
    return torch.round(disp * 255) / 255, exposure


def _lum(a):
    return 0.2126 * a[:, 0] + 0.7152 * a[:, 1] + 0.0722 * a[:, 2]


def map_errors(est, gt) -> dict:
    re, rg = est.roughness, gt.roughness
    ae, ag = _lum(est.albedo), _lum(gt.albedo)
    return {"rough_mean_err": float((re.mean() - rg.mean()).abs()), "rough_std_err": float((re.std() - rg.std()).abs()),
            "albedo_mean_err": float((ae.mean() - ag.mean()).abs()), "albedo_std_err": float((ae.std() - ag.std()).abs())}


def run(classes, materials: int, size: int, steps: int, methods, nphotos, seed0: int = 9000) -> dict:
    views = photo_views()
    held = views[-1]
    rows = []
    for cls in classes:
        for i in range(materials):
            seed = seed0 + i
            gt, pat = sample_material(cls, seed, size)
            photos, exposure = make_photos(gt, views, seed)
            for method in methods:
                for k in nphotos:
                    t0 = time.perf_counter()
                    res = capture_multi(photos[:k], views[:k], cls, pattern=pat if method == "gan" else None,
                                        method=method, size=size, steps=steps, progress=False, seed=0)
                    ls = res.material.meta["light_scale"]
                    with torch.no_grad():
                        rr = RectifiedMitsubaRenderer([held])(res.material.map_tensors(lambda t: t[..., :size, :size]),
                                                              light_scale=ls)
                    v = compare_images(tonemap(rr), photos[-1:], pixel_aligned=(method == "pixel"))
                    row = {"class": cls, "seed": seed, "method": method, "photos": k,
                           "heldout_style": v["style_distance"], "heldout_colour_err": v["mean_colour_error"],
                           "heldout_colour_err_fit": v["mean_colour_error_fit"], **map_errors(res.material, gt),
                           "per_step_s": res.timings["per_step_after_first"], "seconds": time.perf_counter() - t0}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    # summary: per (class, method, photos) means, and the targets
    summary = {}
    for r in rows:
        key = f"{r['class']}/{r['method']}/{r['photos']}"
        summary.setdefault(key, []).append(r)
    summ = {k: {m: sum(x[m] for x in v) / len(v) for m in ("heldout_style", "heldout_colour_err", "rough_mean_err",
                                                            "albedo_mean_err", "rough_std_err", "albedo_std_err")}
            for k, v in summary.items()}
    targets = {}
    for cls in classes:
        for method in methods:
            if 3 in nphotos and 1 in nphotos:
                s3, s1 = summ[f"{cls}/{method}/3"], summ[f"{cls}/{method}/1"]
                targets[f"{cls}/{method}"] = {
                    "rough_mean_err_3": s3["rough_mean_err"], "rough_target_met": s3["rough_mean_err"] <= 0.05,
                    "style_ratio_3_vs_1": s3["heldout_style"] / max(s1["heldout_style"], 1e-12),
                    "style_target_met": s3["heldout_style"] <= 0.6 * s1["heldout_style"]}
    return {"setting": {"classes": classes, "materials_per_class": materials, "size": size, "steps": steps,
                        "methods": methods, "photos": nphotos, "positions": POSITIONS, "photo_bsdf": "principled",
                        "loop_bsdf": "lambert_ggx", "degradation": "exposure U(0.85,1.15), noise 0.01, 8 bit"},
            "rows": rows, "summary": summ, "targets": targets}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", nargs="+", default=["tile", "leather", "stone", "metal"])
    ap.add_argument("--materials", type=int, default=1, help="materials per class")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--methods", nargs="+", default=["gan", "pixel"])
    ap.add_argument("--photos", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", action="store_true", help="print the full report as JSON at the end")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    rep = run(a.classes, a.materials, a.size, a.steps, a.methods, a.photos)
    if a.json:
        print(json.dumps(rep, indent=1))
    else:
        for k, v in rep["summary"].items():
            print(k, {m: round(x, 4) for m, x in v.items()})
        print(rep["targets"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
