"""``tilegen capture PHOTO --class CLASS [--pattern P] ... --out DIR``: a tileable material from one flash photo.

Examples::

    tilegen capture photo.png --class stone --out runs/cap_stone
    tilegen capture bricks.png --class tile --pattern bricks_pattern.png --out runs/cap_tile
    tilegen capture bricks.png --class tile --pattern pattern_2x.png --out runs/cap_tile_big   # 2x larger
    tilegen capture photo.png --class metal --method pixel --renderer builtin --out runs/cap_pixel

Every default comes from :class:`~tilegen_mi.capture.options.CaptureOptions`.
"""
from __future__ import annotations

import argparse
import dataclasses

from ..checks import check_threads
from ..classes import CLASSES
from ..system.cpu import PRECISIONS
from .multi import EXPOSURES
from .options import CLASS_INIT, CLASS_REGION_WEIGHT, INITS, METHODS, OUTPUTS, REFINE_LR, REFINE_MULTI, RENDERERS, CaptureOptions
from .pipeline import CaptureJob, run_capture

#: The option fields set from same-named arguments (``shift`` and ``optimize_scales`` come from
#: ``--no-shift`` and ``--fixed-scales``).
_FROM_ARGS = ("method", "init", "init_candidates", "race_steps", "steps", "lr", "size", "scale", "renderer", "scene", "spp", "coarse", "seed",
              "extractor", "vgg_weights", "l1_weight", "embed_steps", "refine", "refine_lr", "refine_weight", "output",
              "precision", "camera_field", "band_weight", "region_weight", "threads")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("photo", nargs="+", help="flash photo (PNG/JPEG display-encoded, or linear EXR); non-square "
                                            "photos are centre-cropped. Several photos (or a MaterialGAN-layout "
                                            "folder) give a multi-photo capture, see docs/multiview.md")
    p.add_argument("--class", dest="cls", required=True, choices=CLASSES, help="material class")
    p.add_argument("--pattern", default=None,
                   help="condition pattern (tile: 1 = brick face, 0 = grout; leather: crease map), square, "
                        "the photo's extent, or an integer multiple of its side for a larger material")
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.add_argument("--scene", dest="scene_list", action="append", default=None,
                   help="Mitsuba scene XML replacing the flash scene (texture names as in docs/scenes.md); with "
                        "several photos: once per photo, the photo's camera and point light")
    p.add_argument("--params", default=None, help="MaterialGAN-layout parameters.json with the photos' geometry")
    p.add_argument("--leave-out", type=int, default=None,
                   help="multi-photo: capture without photo K and validate on it (written to OUT/validation)")
    add_option_arguments(p)


def add_option_arguments(p: argparse.ArgumentParser) -> None:
    """The capture options (every :class:`CaptureOptions` field a user sets, ``--generator``, ``--exposure``,
    ``--no-tiled`` and ``--export``): ``tilegen capture`` and ``tilegen batch`` take the same ones."""
    d = CaptureOptions()
    init_help = ", ".join(f"{c} {i}" for c, i in CLASS_INIT.items())
    p.add_argument("--method", choices=METHODS, default=d.method,
                   help=f"gan: optimise the generator's W+ and noise; pixel: per-pixel maps fitted with a "
                        f"pixel-aligned L1 loss (the baseline); pixel-style: per-pixel maps with the GAN "
                        f"method's style loss (default {d.method})")
    p.add_argument("--init", choices=INITS, default=d.init,
                   help=f"latent initialisation: mean (w_avg), random (one mapped z), embed (fitted to a flat "
                        f"neutral material), best (the lowest capture loss of w_avg and --init-candidates random "
                        f"latents), race (embed and best each run --race-steps steps, the lower loss goes on) "
                        f"(default per class: {init_help})")
    p.add_argument("--init-candidates", type=int, default=d.init_candidates,
                   help=f"random latents that --init best scores besides w_avg (default {d.init_candidates})")
    p.add_argument("--race-steps", type=int, default=d.race_steps,
                   help=f"steps each start of --init race runs before the lower loss goes on (default "
                        f"{d.race_steps}; the loser's steps come on top of --steps)")
    p.add_argument("--steps", type=int, default=d.steps, help=f"optimisation steps (default {d.steps})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"Adam learning rate (default {d.lr})")
    p.add_argument("--size", type=int, default=d.size,
                   help=f"capture resolution: photo and render side (default {d.size})")
    p.add_argument("--scale", type=int, default=d.scale,
                   help="material side in units of --size for unconditional classes / the pixel method "
                        "(default 1; conditional classes take it from the pattern)")
    p.add_argument("--renderer", choices=RENDERERS, default=d.renderer,
                   help=f"renderer in the loop (default {d.renderer})")
    p.add_argument("--exposure", choices=EXPOSURES, default="free",
                   help="multi-photo: optimise a per-photo exposure gain (free) or not (default free)")
    p.add_argument("--spp", type=int, default=d.spp, help=f"Mitsuba samples per pixel in the loop (default {d.spp})")
    p.add_argument("--coarse", type=float, default=d.coarse, metavar="FRACTION",
                   help=f"coarse to fine: this fraction of the steps renders at half resolution first (one "
                        f"photo, style loss; 0 = every step at full resolution; default {d.coarse})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"random seed (default {d.seed})")
    p.add_argument("--generator", default=None,
                   help="generator file or run folder (default: the shipped model of --class)")
    p.add_argument("--extractor", default=d.extractor,
                   help=f"style features (default {d.extractor!r}: vgg19 with --vgg-weights / TILEGEN_VGG19_WEIGHTS, "
                        f"else the weight-free default of tilegen_mi.features), vgg19, or a weight-free "
                        f"extractor by name (see docs/capture.md)")
    p.add_argument("--l1-weight", type=float, default=d.l1_weight,
                   help=f"weight of the L1 term between 16x16 downsampled render and photo (default {d.l1_weight})")
    p.add_argument("--embed-steps", type=int, default=d.embed_steps,
                   help=f"steps of the neutral-material fit for --init embed (default {d.embed_steps})")
    p.add_argument("--fixed-scales", action="store_true",
                   help="do not optimise the height-to-normal intensity and the light scale")
    p.add_argument("--vgg-weights", default=d.vgg_weights,
                   help="torchvision VGG19 state dict (.pth/.safetensors) for the style loss")
    p.add_argument("--no-shift", action="store_true", help="disable the random translations (every step)")
    p.add_argument("--no-tiled", action="store_true", help="skip the 2x2 tiled preview render")
    p.add_argument("--threads", type=int, default=d.threads,
                   help="CPU threads of torch and Dr.Jit (default: all cores; 1 makes the capture bit-reproducible "
                        "for a given --seed)")
    p.add_argument("--refine", type=int, default=d.refine, metavar="STEPS",
                   help=f"after the GAN stage, refine the maps per pixel for STEPS steps, coarse to fine, kept "
                        f"near the GAN maps (default {REFINE_MULTI:g} x --steps with several photos, 0 with one)")
    p.add_argument("--output", choices=OUTPUTS, default=d.output,
                   help=f"what the refinement fits: tileable = exact periodicity (style loss on the torus), "
                        f"aligned = maps registered to the sample in the photos, pixel for pixel (need not tile; "
                        f"default {d.output})")
    p.add_argument("--refine-lr", type=float, default=d.refine_lr, metavar="LR",
                   help="Adam learning rate of --refine (default "
                        + ", ".join(f"{v:g} {k}" for k, v in REFINE_LR.items()) + ")")
    p.add_argument("--refine-weight", type=float, default=d.refine_weight,
                   help=f"weight of the pull toward the GAN maps during --refine (default {d.refine_weight})")
    p.add_argument("--precision", choices=PRECISIONS, default=d.precision,
                   help=f"generator forward pass in the loop: auto picks bf16 only on a CPU with native bf16 "
                        f"(AMX-BF16/AVX512-BF16) where it is measured faster, else fp32 (default {d.precision}; "
                        f"final maps are always float32; `tilegen doctor` shows the choice)")
    p.add_argument("--camera-field", type=int, default=d.camera_field, metavar="DEGREE",
                   help=f"degree of the smooth exposure field (vignetting, flash falloff) fitted with the "
                        f"material, 0 = none (default 2 with one photo, 0 with several)")
    p.add_argument("--band-weight", type=float, default=d.band_weight,
                   help=f"penalty on the albedo's lowest spatial frequency, i.e. light baked in as a band at the "
                        f"tile boundaries (default {d.band_weight})")
    p.add_argument("--region-weight", type=float, default=d.region_weight,
                   help=f"weight of a term that matches the mean colours of the pattern's faces and of the rest "
                        f"(bricks and grout) to the photo's, the pattern aligned to the photo once; one photo with "
                        f"a pattern; 0 = off (default per class: "
                        f"{', '.join(f'{c} {w:g}' for c, w in CLASS_REGION_WEIGHT.items())})")
    p.add_argument("--export", default=None, metavar="FORMATS",
                   help="also export the material (gltf | mtlx | usd | mitsuba | all, or a comma list) into OUT/export/")


def options_from_args(args) -> CaptureOptions:
    """The validated :class:`CaptureOptions` of parsed ``tilegen capture`` arguments."""
    args.scene = None  # scenes travel in the job (one per photo, or one replacing the flash scene)
    kw = {name: getattr(args, name) for name in _FROM_ARGS}
    return dataclasses.replace(CaptureOptions(), **kw, shift=not args.no_shift,
                               optimize_scales=not args.fixed_scales).validate()


def job_from_args(args) -> CaptureJob:
    """The :class:`~tilegen_mi.capture.pipeline.CaptureJob` of parsed ``tilegen capture`` arguments."""
    check_threads(args.threads)
    options = options_from_args(args)
    return CaptureJob(cls=args.cls, out=args.out, photos=list(args.photo), options=options, pattern=args.pattern,
                      generator=args.generator, scenes=list(getattr(args, "scene_list", None) or []),
                      params=args.params, leave_out=args.leave_out, exposure=args.exposure, export=args.export,
                      tiled=not args.no_tiled)


def run(args) -> int:
    job = job_from_args(args)
    res, out = run_capture(job)
    n = len(res.target)
    print(f"captured {args.cls} ({job.options.method}){f' from {n} photos' if n > 1 else ''} -> {out}  final loss "
          f"{res.final['total']:.4g} (style {res.final['style']:.4g}, L1 {res.final['l1']:.4g}), "
          f"{res.timings['total']:.1f} s ({res.timings['per_step']:.3f} s/step); open {out / 'report.html'}")
    return 0
