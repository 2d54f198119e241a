"""``tilegen capture PHOTO --class CLASS [--pattern P] ... --out DIR``: a tileable material from one flash photo.

Examples::

    tilegen capture photo.png --class stone --out runs/cap_stone
    tilegen capture bricks.png --class tile --pattern bricks_pattern.png --out runs/cap_tile
    tilegen capture bricks.png --class tile --pattern pattern_2x.png --out runs/cap_tile_big   # 2x larger
    tilegen capture photo.png --class metal --method pixel --renderer builtin --out runs/cap_pixel
"""
from __future__ import annotations

import argparse
import os
import sys

from ..classes import CLASSES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("photo", help="flash photo (PNG/JPEG display-encoded, or linear EXR); non-square photos "
                                 "are centre-cropped")
    p.add_argument("--class", dest="cls", required=True, choices=CLASSES, help="material class")
    p.add_argument("--pattern", default=None,
                   help="condition pattern (tile: 1 = brick face, 0 = grout; leather: crease map), square, "
                        "the photo's extent, or an integer multiple of its side for a larger material")
    p.add_argument("--out", required=True, help="output folder (written atomically)")
    p.add_argument("--method", choices=("gan", "pixel"), default="gan",
                   help="gan: optimise the generator's W+ and noise (default); pixel: per-pixel maps baseline")
    p.add_argument("--init", choices=("mean", "random", "embed"), default=None,
                   help="latent initialisation (default per class: tile mean, leather random, stone/metal embed)")
    p.add_argument("--steps", type=int, default=500, help="optimisation steps (default 500)")
    p.add_argument("--lr", type=float, default=0.02, help="Adam learning rate (default 0.02)")
    p.add_argument("--size", type=int, default=256, help="capture resolution: photo and render side (default 256)")
    p.add_argument("--scale", type=int, default=None,
                   help="material side in units of --size for unconditional classes / the pixel method "
                        "(default 1; conditional classes take it from the pattern)")
    p.add_argument("--renderer", choices=("mitsuba", "builtin"), default="mitsuba",
                   help="renderer in the loop (default mitsuba)")
    p.add_argument("--scene", default=None, help="Mitsuba scene XML replacing the flash scene "
                                                  "(texture names as in docs/scenes.md)")
    p.add_argument("--spp", type=int, default=4, help="Mitsuba samples per pixel in the loop (default 4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--generator", default=None,
                   help="generator file or run folder (default: the shipped model of --class)")
    p.add_argument("--extractor", default="default",
                   help="style features: default (vgg19 with --vgg-weights / TILEGEN_VGG19_WEIGHTS, else the "
                        "weight-free default of tilegen_mi.capture.features), vgg19, or a weight-free "
                        "extractor by name (see docs/capture.md)")
    p.add_argument("--l1-weight", type=float, default=0.1,
                   help="weight of the L1 term between 16x16 downsampled render and photo (default 0.1)")
    p.add_argument("--embed-steps", type=int, default=300,
                   help="steps of the neutral-material fit for --init embed (default 300)")
    p.add_argument("--fixed-scales", action="store_true",
                   help="do not optimise the height-to-normal intensity and the light scale")
    p.add_argument("--vgg-weights", default=None,
                   help="torchvision VGG19 state dict (.pth/.safetensors) for the style loss")
    p.add_argument("--no-shift", action="store_true", help="disable the random translations on odd steps")
    p.add_argument("--no-tiled", action="store_true", help="skip the 2x2 tiled preview render")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")


def run(args) -> int:
    import torch

    from .optimize import CaptureOptions, capture, load_inputs
    from .report import write_outputs

    if args.threads:
        torch.set_num_threads(int(args.threads))
    if args.steps < 0:
        raise ValueError(f"--steps must be >= 0, got {args.steps}")
    options = CaptureOptions(method=args.method, init=args.init, steps=args.steps, lr=args.lr, size=args.size,
                             scale=args.scale, renderer=args.renderer, scene=args.scene, spp=args.spp,
                             seed=args.seed, extractor=args.extractor, vgg_weights=args.vgg_weights,
                             shift=not args.no_shift, l1_weight=args.l1_weight, embed_steps=args.embed_steps,
                             optimize_scales=not args.fixed_scales).validate()
    if args.scene is not None and not os.path.isfile(args.scene):
        raise FileNotFoundError(f"--scene {args.scene}: no such scene file")
    out = os.path.abspath(args.out)
    from .report import _guard_out
    from pathlib import Path

    _guard_out(Path(out))  # fail before the optimisation, not after it
    note = lambda m: print(m, file=sys.stderr)  # noqa: E731
    photo, pattern, info = load_inputs(args.photo, args.cls, args.pattern, size=args.size, method=args.method,
                                       scale=args.scale, notice=note)
    G = None
    if args.method == "gan":
        from ..nets import load_generator

        G, gmeta = load_generator(args.generator or args.cls)
        info["generator"] = gmeta.get("path")
    res = capture(photo, args.cls, pattern=pattern, generator=G, options=options)
    if G is not None:
        res.generator_meta = {"path": info.get("generator")}
    for e in res.events:
        note(f"notice: {e}")
    write_outputs(res, out, inputs=info, tiled=not args.no_tiled)
    print(f"captured {args.cls} ({args.method}) -> {out}  final loss {res.final['total']:.4g} "
          f"(style {res.final['style']:.4g}, L1 {res.final['l1']:.4g}), {res.timings['total']:.1f} s; "
          f"open {os.path.join(out, 'report.html')}")
    return 0
