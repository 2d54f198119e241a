"""``tilegen crosscheck``: the built-in torch renderer against Mitsuba 3 on the same maps.

Checks (thresholds from the project's acceptance criteria):

- images: mean relative difference of the ``lambert_ggx`` Mitsuba render vs :func:`render_flash`
  <= 1% (default 256^2, 64 spp);
- gradients: cosine similarity of d(loss)/d(map) between the two renderers >= 0.9 for albedo, height,
  roughness and metallic (default 64^2, 16 spp), plus the ratio of the height_scale / light_scale gradients;
- reported, not thresholded: ``principled`` and ``roughconductor`` (on a fully metallic copy of the maps)
  in the flash geometry, and the off-axis ``moved`` light.

The test material is a random smooth, exactly periodic material (:func:`smooth_test_material`), and the
gradient loss is ``sum(w * render)`` with a fixed smooth positive weight image ``w``.
"""
from __future__ import annotations

import json
import math
import sys
import time

import torch

from ..tiling import seam_score

from ..maps.material import Material

IMAGE_TOL = 0.01
GRAD_TOL = 0.9
GRAD_MAPS = ("albedo", "height", "roughness", "metallic")


def periodic_field(res: int, generator: torch.Generator, kmax: int = 3, terms: int = 6) -> torch.Tensor:
    """A smooth, exactly periodic random field: a sum of ``terms`` integer-frequency cosines, scaled to [0, 1].

    Returns:
        (1, 1, res, res) float32.
    """
    y, x = torch.meshgrid(torch.arange(res) / res, torch.arange(res) / res, indexing="ij")
    f = torch.zeros(res, res)
    for _ in range(terms):
        kx, ky = torch.randint(-kmax, kmax + 1, (2,), generator=generator).tolist()
        if kx == 0 and ky == 0:
            kx = 1
        phase = float(torch.rand((), generator=generator)) * 2 * math.pi
        amp = float(torch.rand((), generator=generator)) + 0.25
        f = f + amp * torch.cos(2 * math.pi * (kx * x + ky * y) + phase)
    f = (f - f.min()) / (f.max() - f.min()).clamp_min(1e-8)
    return f[None, None].float()


def smooth_test_material(res: int = 256, seed: int = 0, metallic: bool = True) -> Material:
    """A random smooth tileable material for renderer comparisons.

    albedo in [0.1, 0.9] (linear RGB), height in [0, 1] with ``height_scale = 10 * res / 256`` (the same
    physical relief at every resolution), roughness in [0.2, 0.8], metallic in [0, 1] (or None).
    """
    g = torch.Generator().manual_seed(int(seed))
    albedo = torch.cat([periodic_field(res, g) for _ in range(3)], 1) * 0.8 + 0.1
    height = periodic_field(res, g)
    rough = periodic_field(res, g) * 0.6 + 0.2
    metal = periodic_field(res, g) if metallic else None
    return Material(albedo, height, rough, metal, height_scale=10.0 * res / 256, meta={"test_seed": seed})


def relative_difference(img: torch.Tensor, ref: torch.Tensor, floor: float = 1e-3) -> dict:
    """Per-pixel |img - ref| / max(ref, floor) statistics over all channels."""
    rel = ((img - ref).abs() / ref.abs().clamp_min(floor)).flatten()
    return {"mean": float(rel.mean()), "median": float(rel.median()),
            "p99": float(torch.quantile(rel[:: max(1, rel.numel() // 100000)], 0.99)), "max": float(rel.max()),
            "mean_img": float(img.mean()), "mean_ref": float(ref.mean())}


def image_check(res: int = 256, spp: int = 64, seed: int = 0, bsdf: str = "lambert_ggx", light: str = "point",
                metallic_all: bool = False, builtin_kw: dict | None = None) -> dict:
    """Render the test material with Mitsuba (``bsdf``, ``light``) and with the built-in renderer."""
    from .builtin import render_flash
    from .mitsuba import MitsubaRenderer

    m = smooth_test_material(res, seed)
    if metallic_all:
        m = m.replace(metallic=torch.ones_like(m.roughness))
    r = MitsubaRenderer("flash", res=res, spp=spp, bsdf=bsdf, light=light)
    t0 = time.perf_counter()
    with torch.no_grad():
        img = r(m, seed=seed)
        t1 = time.perf_counter()
        ref = render_flash(m, **(builtin_kw or {}))
        t2 = time.perf_counter()
    out = relative_difference(img, ref)
    out.update({"res": res, "spp": spp, "bsdf": bsdf, "light": light, "metallic_all": metallic_all,
                "seconds_mitsuba": t1 - t0, "seconds_builtin": t2 - t1})
    return out


def gradient_check(res: int = 64, spp: int = 16, seed: int = 0, integrator: str = "direct",
                   filter: str = "bilinear") -> dict:
    """Cosine similarity of the gradients of ``sum(w * render)`` w.r.t. each map (built-in vs Mitsuba).

    Also reports the ratio Mitsuba/built-in of the gradients w.r.t. ``height_scale`` and ``light_scale``.
    """
    from .builtin import render_flash
    from .mitsuba import MitsubaRenderer

    base = smooth_test_material(res, seed)
    g = torch.Generator().manual_seed(int(seed) + 1000)
    w = torch.cat([periodic_field(res, g, kmax=4) for _ in range(3)], 1) + 0.5
    r = MitsubaRenderer("flash", res=res, spp=spp, integrator=integrator, filter=filter)

    def grads(render):
        leaves = {k: v.detach().clone().requires_grad_(True) for k, v in base.maps().items()}
        hs = torch.tensor(float(base.height_scale), requires_grad=True)
        ls = torch.tensor(1.0, requires_grad=True)
        m = base.replace(height_scale=hs, **leaves)
        (render(m, ls) * w).sum().backward()
        out = {k: v.grad for k, v in leaves.items()}
        out.update(height_scale=hs.grad, light_scale=ls.grad)
        return out

    t0 = time.perf_counter()
    gb = grads(lambda m, ls: render_flash(m, ls))
    t1 = time.perf_counter()
    gm = grads(lambda m, ls: r(m, seed=seed, light_scale=ls))
    t2 = time.perf_counter()
    cos = {k: float(torch.nn.functional.cosine_similarity(gb[k].flatten(), gm[k].flatten(), dim=0))
           for k in GRAD_MAPS}
    norm_ratio = {k: float(gm[k].norm() / gb[k].norm().clamp_min(1e-20)) for k in GRAD_MAPS}
    scal = {k: float(gm[k] / gb[k]) if float(gb[k]) != 0 else float("nan") for k in ("height_scale", "light_scale")}
    return {"res": res, "spp": spp, "integrator": integrator, "filter": filter, "cosine": cos,
            "norm_ratio": norm_ratio, "scalar_grad_ratio": scal, "seconds_builtin": t1 - t0,
            "seconds_mitsuba": t2 - t1}


def seam_check(tex_res: int = 128, n: int = 2, spp: int = 64, seed: int = 0) -> dict:
    """Seam measurements of a Mitsuba ``n x n`` tiled preview (1 pixel per texel) of the periodic test material.

    Reports:
        seam_score: :func:`seam_score` of the Mitsuba preview (display values).
        seam_score_reference: the same for the built-in render of ``material.tile(n)`` (seam-free by
            construction; what the material's own detail at the boundary lines scores).
        seam_score_nontileable_control: the Mitsuba preview of a material cropped from a 1.25x larger period
            (opposite edges do not match): what a real seam scores.
        boundary_rel_err / interior_rel_err: mean relative difference of the Mitsuba preview from the
            built-in reference on the two lines at each tile boundary vs all other lines.
    """
    from ..maps.color import tonemap
    from .builtin import render_flash
    from .mitsuba import render_tiled

    res = n * tex_res
    m = smooth_test_material(tex_res, seed)
    big = smooth_test_material(tex_res * 5 // 4, seed)
    ctrl = big.map_tensors(lambda t: t[..., :tex_res, :tex_res].contiguous())
    with torch.no_grad():
        img = render_tiled(m, n=n, res=res, spp=spp, seed=seed)
        ref = render_flash(m.tile(n))
        img_c = render_tiled(ctrl, n=n, res=res, spp=spp, seed=seed)
    rel = ((img - ref).abs() / ref.clamp_min(1e-3)).mean(dim=(0, 1))        # (H, W)
    lines = torch.zeros(res, dtype=torch.bool)
    for k in range(1, n):
        lines[k * tex_res - 1:k * tex_res + 1] = True
    on_b = lines[:, None] | lines[None, :]
    return {"tex_res": tex_res, "n": n, "res": res, "spp": spp,
            "seam_score": seam_score(tonemap(img), n),
            "seam_score_reference": seam_score(tonemap(ref), n),
            "seam_score_nontileable_control": seam_score(tonemap(img_c), n),
            "boundary_rel_err": float(rel[on_b].mean()), "interior_rel_err": float(rel[~on_b].mean())}


def run_all(res: int = 256, spp: int = 64, grad_res: int = 64, grad_spp: int = 16, seed: int = 0,
            models: bool = True) -> dict:
    """Every check; ``passed`` is True when the image and gradient thresholds hold."""
    from ..progress import progress

    jobs = [("image", lambda: image_check(res, spp, seed)),
            ("gradient", lambda: gradient_check(grad_res, grad_spp, seed)),
            ("tiling", lambda: seam_check(seed=seed))]
    if models:
        jobs += [
            ("principled", lambda: image_check(res, spp, seed, bsdf="principled")),
            ("roughconductor_metal", lambda: image_check(res, spp, seed, bsdf="roughconductor", metallic_all=True)),
            ("lambert_ggx_metal", lambda: image_check(res, spp, seed, metallic_all=True)),
            ("moved_light", lambda: image_check(res, spp, seed, light="moved",
                                                builtin_kw={"light_pos": (1.0, 1.0, 4.0)})),
        ]
    report: dict = {}
    for name, job in progress(jobs, desc="crosscheck"):
        if name in ("image", "gradient", "tiling"):
            report[name] = job()
        else:
            report.setdefault("models", {})[name] = job()
    img_ok = report["image"]["mean"] <= IMAGE_TOL
    grad_ok = all(c >= GRAD_TOL for c in report["gradient"]["cosine"].values())
    report["thresholds"] = {"image_mean_rel": IMAGE_TOL, "grad_cosine": GRAD_TOL}
    report["passed"] = bool(img_ok and grad_ok)
    return report


# -- CLI ----------------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    p.add_argument("--res", type=int, default=256, help="image check resolution (default 256)")
    p.add_argument("--spp", type=int, default=64, help="image check samples per pixel (default 64)")
    p.add_argument("--grad-res", type=int, default=64, help="gradient check resolution (default 64)")
    p.add_argument("--grad-spp", type=int, default=16, help="gradient check samples per pixel (default 16)")
    p.add_argument("--seed", type=int, default=0, help="test material / sampler seed")
    p.add_argument("--no-models", action="store_true", help="skip the principled/roughconductor/moved-light report")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args) -> int:
    import torch as _t

    from ..checks import check_positive  # option checks before any work
    check_positive(("--res", args.res), ("--spp", args.spp), ("--grad-res", args.grad_res), ("--grad-spp", args.grad_spp))
    _t.set_num_threads(max(1, min(2, _t.get_num_threads())))
    rep = run_all(args.res, args.spp, args.grad_res, args.grad_spp, args.seed, models=not args.no_models)
    if args.json:
        print(json.dumps(rep, indent=1))
    else:
        im, gr = rep["image"], rep["gradient"]
        print(f"image  {im['res']}^2 {im['spp']} spp  lambert_ggx vs built-in: mean rel diff {im['mean']:.4%} "
              f"(median {im['median']:.4%}, p99 {im['p99']:.4%}, max {im['max']:.4%})  [<= {IMAGE_TOL:.0%}]")
        print(f"grad   {gr['res']}^2 {gr['spp']} spp  cosine: " +
              ", ".join(f"{k} {v:.4f}" for k, v in gr["cosine"].items()) + f"  [>= {GRAD_TOL}]")
        print("       d/d height_scale ratio {height_scale:.4f}, d/d light_scale ratio {light_scale:.4f}"
              .format(**gr["scalar_grad_ratio"]))
        tl = rep["tiling"]
        print(f"tiling {tl['n']}x{tl['n']} preview seam score {tl['seam_score']:.3f} (seam-free built-in reference "
              f"{tl['seam_score_reference']:.3f}, non-tileable control {tl['seam_score_nontileable_control']:.3f}); "
              f"rel. diff to reference on tile boundaries {tl['boundary_rel_err']:.4%} vs elsewhere "
              f"{tl['interior_rel_err']:.4%}")
        for name, r in rep.get("models", {}).items():
            print(f"model  {name:22s} mean rel diff {r['mean']:.4%} (p99 {r['p99']:.4%})")
        print("PASSED" if rep["passed"] else "FAILED")
    return 0 if rep["passed"] else 1


if __name__ == "__main__":  # pragma: no cover
    import argparse

    ap = argparse.ArgumentParser(prog="tilegen crosscheck")
    add_arguments(ap)
    sys.exit(run(ap.parse_args()))
