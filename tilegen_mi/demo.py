"""``tilegen demo``: the main job end to end on embedded defaults.

1. Makes a phone-flash-like photo of a procedural material the package generates itself
   (:func:`tilegen_mi.capture.target.photo_like_target`: off-axis flash, vignetting, sensor noise, gamma,
   8-bit; a crop of a larger material, so the photo is not tileable), with its pattern for tile/leather.
2. Captures a tileable material from it with the shipped generator of the class and Mitsuba in the loop.
3. Writes the capture folder (material, renders, 2x2 tiled render, loss plot, report.html, run.json) plus the
   ground-truth material, and prints how close the capture is (style distance of the renders, mean colour).

Defaults are small so it finishes in a few minutes on 2 CPU cores (128 px, 200 steps); ``--size 256
--steps 500`` is the paper's setting.
"""
from __future__ import annotations

import argparse
import sys

from .capture.options import METHODS, RENDERERS, CaptureOptions
from .classes import CLASSES
from .system.cpu import PRECISIONS

#: What the demo changes from :class:`~tilegen_mi.capture.options.CaptureOptions` (small and quick).
DEMO_OPTIONS = {"steps": 200, "size": 128, "seed": 7}


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = CaptureOptions(**DEMO_OPTIONS)
    paper = CaptureOptions()
    p.add_argument("--class", dest="cls", default="tile", choices=CLASSES, help="material class (default tile)")
    p.add_argument("--seed", type=int, default=d.seed,
                   help=f"seed of the synthetic photo and capture (default {d.seed})")
    p.add_argument("--steps", type=int, default=d.steps,
                   help=f"optimisation steps (default {d.steps}; paper {paper.steps})")
    p.add_argument("--size", type=int, default=d.size,
                   help=f"photo / render side (default {d.size}; paper {paper.size})")
    p.add_argument("--renderer", choices=RENDERERS, default=d.renderer,
                   help=f"renderer in the loop (default {d.renderer})")
    p.add_argument("--method", choices=METHODS, default=d.method, help=f"capture method (default {d.method})")
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--generator", default=None, help="generator file (default: the shipped model of --class)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--precision", choices=PRECISIONS, default=d.precision,
                   help=f"generator arithmetic in the loop (default {d.precision}: bf16 only where native and "
                        f"measured faster; see `tilegen doctor`)")


def run(args) -> int:
    import torch

    from .capture.pipeline import CaptureJob, preflight, run_capture
    from .capture.target import leakage_measures, photo_like_target
    from .checks import check_threads
    from .features import get_extractor, style_distance
    from .maps.color import tonemap

    check_threads(args.threads)
    if args.threads:
        torch.set_num_threads(int(args.threads))
    opts = CaptureOptions(method=args.method, steps=args.steps, size=args.size, renderer=args.renderer,
                          seed=args.seed, precision=args.precision).validate()
    tgt = photo_like_target(args.cls, args.seed, res=args.size)
    summary: dict = {}

    def report(res) -> dict:
        """The demo's own record: the capture against the ground truth it was made from."""
        ex = get_extractor(opts.extractor)
        truth = leakage_measures(tgt.material.albedo, args.size, periodic=False)  # the photo-like truth is not tileable
        with torch.no_grad():
            from .render import get_renderer

            r = get_renderer("mitsuba", res=args.size, spp=16) if args.renderer == "mitsuba" else get_renderer("builtin")
            gt_img = tonemap(r(tgt.material, seed=1))
            cap_img = tonemap(r(res.material.map_tensors(lambda t: t[..., :args.size, :args.size]), seed=1,
                                light_scale=res.light_scale))
            summary.update({"class": args.cls, "seed": args.seed, "target": tgt.meta,
                            "style_distance_capture_vs_truth": float(style_distance(cap_img, gt_img, ex)),
                            "style_distance_photo_vs_truth": float(style_distance(tgt.photo, gt_img, ex)),
                            "mean_colour_error": float((cap_img.mean((2, 3)) - gt_img.mean((2, 3))).abs().mean()),
                            **{f"{k}_capture": v for k, v in leakage_measures(res.material.albedo, args.size).items()},
                            **{f"{k}_truth": v for k, v in truth.items()}})
        return {"extra": {"demo": summary}, "extra_materials": {"ground_truth": tgt.material},
                "extra_images": {"truth_render.png": gt_img}}

    job = CaptureJob(cls=args.cls, out=args.out, photos=[tgt.photo], options=opts, pattern=tgt.pattern,
                     generator=args.generator, tiled=True, report=report,
                     inputs={"photo": f"synthetic {args.cls} seed {args.seed}",
                             "pattern": "procedural" if tgt.pattern is not None else None})
    prep = preflight(job)  # every check before the work starts
    print(f"demo: synthetic {args.cls} flash photo (seed {args.seed}, {args.size}x{args.size}, not tileable); "
          f"capturing with {args.method} + {args.renderer} for {args.steps} steps", file=sys.stderr)
    res, out = run_capture(job, prep)
    d = summary
    print(f"demo: precision {res.precision['precision']} ({res.precision['reason']})", file=sys.stderr)
    print(f"demo: done in {res.timings['total']:.0f} s ({res.timings['per_step']:.2f} s/step). Style distance "
          f"of the capture's render to the truth's render {d['style_distance_capture_vs_truth']:.4g} (the noisy "
          f"photo itself: {d['style_distance_photo_vs_truth']:.4g}); mean colour error {d['mean_colour_error']:.3f}; "
          f"highlight leakage {d['leakage_capture']:+.2f} (truth {d['leakage_truth']:+.2f}), its amplitude "
          f"{d['leakage_amplitude_capture']:+.3f} (truth {d['leakage_amplitude_truth']:+.3f}).")
    print(f"open {out / 'report.html'}")
    return 0
