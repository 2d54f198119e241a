"""Synthetic multi-photo benchmark with ground truth, in the geometry of real phone flash photos
(docs/multiview.md).

Geometry and photometry of a rectified phone capture (the layout ``tilegen rectify`` writes): a 6.85 cm
sample square, cameras 16-19 cm above it and up to 3 cm off its centre, the flash at the camera, light power
1500 in the layout's units (W/sr with cm), photos stored as 8-bit sRGB; the highlight (below the camera) lies
inside the frame in every photo. The layout's cm are converted to plane units exactly as
``tilegen_mi.capture.views.views_from_params`` does (positions x 4 / 6.85, power x (4 / 6.85)^2).

For each class and procedural material (``tilegen_mi.data.sample_material``, seeds from 9000 up, not used in
training): the 9 photos are rendered by Mitsuba (rectified views) with the ``principled`` BSDF (not the
``lambert_ggx`` model of the loop), degraded like photos (exposure 0.5 x U(0.9, 1.1), Gaussian noise sigma 0.01
on display values, 8 bit). The first K photos (K in 1 / 3 / 8) are captured; the 9th is held out.

Methods (``--methods``):

- ``gan``, ``pixel``: ``capture_multi`` with that method (Mitsuba rectified renderer in the loop, free
  per-photo exposure), with the capture's defaults for K photos;
- ``aligned``: the GAN capture with its per-pixel refinement registered to the photos (``output="aligned"``);
- ``simple``: a per-pixel optimiser written the plain way (:func:`simple_fit`): raw albedo / normal /
  roughness / metallic tensors (the metallic map frees the specular albedo) from a uniform random start, the built-in Lambert + GGX shading
  (``tilegen_mi.render.builtin.shade`` via ``render_flash(normal=...)``), pixel-aligned L2 of the display
  images over the photos, Adam lr 0.01, 1000 steps, no exposure or light variables;
- ``truth``: no capture: the ground-truth maps rendered in the loop's model (``lambert_ggx``) with the photos'
  true exposures (the held-out photo with the seen photos' mean, as a capture's light scale would be). Its
  scores are the floor the loop's model reaches with perfect maps: what is left is the model mismatch with the
  photos' BSDF, the noise, the 8 bits and the held-out photo's unknown exposure.

Per row: seen-photo L1 (mean |display render - photo| over the captured photos, with the capture's light
scale and gains), held-out style distance, mean-colour error and L1 (light scale only: the held-out photo's
exposure is not known), and the |mean| / |std| errors of roughness and albedo luminance vs the ground truth.

Usage::

    python scripts/bench_multi.py --json --size 128
    python scripts/bench_multi.py --classes stone --photos 8 --methods pixel simple --size 64
"""
from __future__ import annotations

import argparse
import json
import time

import torch

from tilegen_mi.capture.multi import capture_multi
from tilegen_mi.capture.validate import compare_images
from tilegen_mi.capture.views import View
from tilegen_mi.data import sample_material
from tilegen_mi.maps.color import luminance, tonemap
from tilegen_mi.maps.material import Material
from tilegen_mi.render.builtin import PLANE_SIZE, render_flash
from tilegen_mi.render.rectified import RectifiedMitsubaRenderer

#: the sample square (cm) and the flash power (W/sr in cm units) of the rectified layout
SQUARE_CM = 6.85
LIGHT_POW = 1500.0
#: camera (= flash) positions in cm above the square's centre; the last one is held out
CAMERAS_CM = [(0.0, 0.0, 17.0), (2.5, 1.0, 16.0), (-2.0, -1.5, 18.0), (-2.8, 0.8, 17.5), (0.5, 2.8, 16.5),
              (2.2, -2.0, 19.0), (-1.0, -2.9, 17.0), (-2.5, 2.2, 16.0), (1.2, -1.6, 18.5)]
#: the photos' exposure (unknown to every method): -1 EV against the flash, so that a light material is not
#: clipped everywhere (the captures fit a light scale; the plain optimiser's albedo absorbs it)
EXPOSURE = 0.5
SIMPLE_STEPS, SIMPLE_LR = 1000, 0.01


def photo_views():
    s = PLANE_SIZE / SQUARE_CM
    return [View(tuple(c * s for c in cam), None, LIGHT_POW * s * s, name=f"{k:02d}")
            for k, cam in enumerate(CAMERAS_CM)]


def make_photos(mat, views, seed: int, photo_bsdf: str = "principled"):
    g = torch.Generator().manual_seed(seed)
    r = RectifiedMitsubaRenderer(views, bsdf=photo_bsdf)
    with torch.no_grad():
        lin = r(mat)
    exposure = EXPOSURE * (0.9 + 0.2 * torch.rand(len(views), generator=g))
    disp = tonemap(lin * exposure.view(-1, 1, 1, 1))
    disp = (disp + 0.01 * torch.randn(disp.shape, generator=g)).clamp(0, 1)
    return torch.round(disp * 255) / 255, exposure


def simple_fit(photos, views, metallic: bool = True, steps: int = SIMPLE_STEPS, lr: float = SIMPLE_LR, seed: int = 0):
    """The plain per-pixel optimiser: returns (Material with the fitted normals in ``meta``, per-step s)."""
    g = torch.Generator().manual_seed(seed)
    n = photos.shape[-1]
    albedo = torch.rand(1, 3, n, n, generator=g).requires_grad_(True)
    nxy = (0.2 * torch.rand(1, 2, n, n, generator=g) - 0.1).requires_grad_(True)
    rough = torch.rand(1, 1, n, n, generator=g).requires_grad_(True)
    metal = torch.rand(1, 1, n, n, generator=g).requires_grad_(metallic)
    opt = torch.optim.Adam([albedo, nxy, rough] + ([metal] if metallic else []), lr=lr)

    def maps():
        nrm = torch.cat([nxy, torch.ones_like(rough)], 1)
        nrm = nrm / nrm.norm(dim=1, keepdim=True)
        mat = Material(albedo.clamp(0, 1), torch.zeros_like(rough), rough.clamp(0, 1),
                       metal.clamp(0, 1) if metallic else None)
        return mat, nrm

    def render(mat, nrm, vs):
        return torch.cat([render_flash(mat, camera_pos=v.camera_pos, light_pos=v.light, light_intensity=v.intensity,
                                       normal=nrm) for v in vs], 0)

    t0 = time.perf_counter()
    for _ in range(steps):
        mat, nrm = maps()
        loss = ((tonemap(render(mat, nrm, views)) - photos) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    per = (time.perf_counter() - t0) / max(steps, 1)
    with torch.no_grad():
        mat, nrm = maps()
    return mat, nrm, (lambda vs: render(mat, nrm, vs)), per


def map_errors(est, gt) -> dict:
    re, rg = est.roughness, gt.roughness
    ae, ag = luminance(est.albedo), luminance(gt.albedo)
    return {"rough_mean_err": float((re.mean() - rg.mean()).abs()), "rough_std_err": float((re.std() - rg.std()).abs()),
            "albedo_mean_err": float((ae.mean() - ag.mean()).abs()), "albedo_std_err": float((ae.std() - ag.std()).abs())}


def _capture(method, photos, views, cls, pat, size, steps, overrides):
    kw = dict(overrides)
    if method == "aligned":
        kw["output"] = "aligned"
    res = capture_multi(photos, views, cls, pattern=pat if method != "pixel" else None,
                        method="pixel" if method == "pixel" else "gan", size=size,
                        progress=False, seed=0, **({"steps": steps} if steps else {}), **kw)
    mat = res.material.map_tensors(lambda t: t[..., :size, :size])
    ls = res.material.meta["light_scale"]
    gains = torch.tensor(res.material.meta["exposure_gains"])

    def render(vs, k=None):
        r = RectifiedMitsubaRenderer(vs)
        with torch.no_grad():
            return r(mat, light_scale=ls * (gains if k is None else torch.ones(1)))
    return res.material, render, res.timings["per_step_after_first"], res


def run(classes, materials: int, size: int, steps, methods, nphotos, seed0: int = 9000, overrides=None,
        sheets=None, photo_bsdf: str = "principled") -> dict:
    """Rows with ``photos``, ``method``, ``per_step_s`` and the metrics (module docstring); ``steps`` None: the
    capture's default steps. ``sheets``: a folder to write ``CLASS_METHOD_K_views.png`` sheets into.
    ``photo_bsdf``: the BSDF the photos are rendered with (``lambert_ggx``, the loop's own model, takes the
    model mismatch out)."""
    from tilegen_mi.capture.multi import views_sheet
    from tilegen_mi.maps import save_image

    views = photo_views()
    held = views[-1]
    rows = []
    for cls in classes:
        for i in range(materials):
            seed = seed0 + i
            gt, pat = sample_material(cls, seed, size)
            photos, exposure = make_photos(gt, views, seed, photo_bsdf)
            for method in methods:
                for k in nphotos:
                    t0 = time.perf_counter()
                    if method == "simple":
                        mat, nrm, rend, per = simple_fit(photos[:k], views[:k])
                        seen, out = rend(views[:k]), rend([held])
                    elif method == "truth":
                        mat, per = gt, 0.0
                        with torch.no_grad():
                            seen = RectifiedMitsubaRenderer(views[:k])(gt, light_scale=exposure[:k])
                            out = RectifiedMitsubaRenderer([held])(gt, light_scale=exposure[:k].mean().view(1))
                    else:
                        mat, rend, per, _ = _capture(method, photos[:k], views[:k], cls, pat, size, steps,
                                                     overrides or {})
                        seen, out = rend(views[:k]), rend([held], k=0)
                    v = compare_images(tonemap(out), photos[-1:], pixel_aligned=True)
                    seen_l1 = float((tonemap(seen) - photos[:k]).abs().mean())
                    row = {"class": cls, "seed": seed, "method": method, "photos": k, "seen_l1": seen_l1,
                           "heldout_l1": v["pixel_error"], "heldout_style": v["style_distance"],
                           "heldout_colour_err": v["mean_colour_error"], **map_errors(mat, gt),
                           "per_step_s": per, "seconds": time.perf_counter() - t0}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
                    if sheets:
                        save_image(f"{sheets}/{cls}_{method}_{k}_views.png",
                                   views_sheet(torch.cat([photos[:k], photos[-1:]]), torch.cat([seen, out])))
    return {"setting": {"classes": classes, "materials_per_class": materials, "size": size, "steps": steps,
                        "methods": methods, "photos": nphotos, "cameras_cm": CAMERAS_CM, "square_cm": SQUARE_CM,
                        "light_pow": LIGHT_POW, "photo_bsdf": photo_bsdf, "loop_bsdf": "lambert_ggx",
                        "degradation": "exposure 0.5 x U(0.9,1.1), noise 0.01, 8 bit", "overrides": overrides or {}},
            "rows": rows, "summary": summary(rows)}


def summary(rows) -> dict:
    """Per (class, method, photos) means, and the targets against the ``simple`` and 1-photo rows."""
    keys = ("seen_l1", "heldout_l1", "heldout_style", "heldout_colour_err", "rough_mean_err", "albedo_mean_err",
            "per_step_s")
    groups = {}
    for r in rows:
        groups.setdefault((r["class"], r["method"], r["photos"]), []).append(r)
    summ = {f"{c}/{m}/{k}": {q: sum(x[q] for x in v) / len(v) for q in keys} for (c, m, k), v in groups.items()}
    targets = {}
    for (c, m, k) in groups:
        s = summ[f"{c}/{m}/{k}"]
        t = {"rough_mean_err_ok": s["rough_mean_err"] <= 0.05}
        base = summ.get(f"{c}/simple/{k}")
        if base and m != "simple":
            t["seen_l1_vs_simple"] = s["seen_l1"] / max(base["seen_l1"], 1e-12)
        one = summ.get(f"{c}/gan/1")
        if one and k == 8:
            t["heldout_style_vs_gan1"] = s["heldout_style"] / max(one["heldout_style"], 1e-12)
        targets[f"{c}/{m}/{k}"] = t
    return {"means": summ, "targets": targets}


def _value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", nargs="+", default=["tile", "leather", "stone", "metal"])
    ap.add_argument("--materials", type=int, default=1, help="materials per class")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--steps", type=int, default=None, help="capture steps (default: the capture's default)")
    ap.add_argument("--methods", nargs="+", default=["gan", "aligned", "pixel", "simple", "truth"],
                    choices=("gan", "aligned", "pixel", "simple", "truth"))
    ap.add_argument("--photos", nargs="+", type=int, default=[1, 3, 8])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="capture option overrides")
    ap.add_argument("--sheets", metavar="DIR", help="write a views.png sheet per capture into DIR")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: small ops on 2 shared cores)")
    ap.add_argument("--photo-bsdf", default="principled", choices=("principled", "lambert_ggx"),
                    help="BSDF the photos are rendered with (lambert_ggx: the loop's own model, no mismatch)")
    ap.add_argument("--json", action="store_true", help="print the full report as JSON at the end")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    over = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    if a.sheets:
        import os

        os.makedirs(a.sheets, exist_ok=True)
    rep = run(a.classes, a.materials, a.size, a.steps, a.methods, a.photos, overrides=over, sheets=a.sheets,
              photo_bsdf=a.photo_bsdf)
    if a.json:
        print(json.dumps(rep, indent=1))
    else:
        for k, v in rep["summary"]["means"].items():
            print(k, {m: round(x, 4) for m, x in v.items()})
        print(rep["summary"]["targets"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
