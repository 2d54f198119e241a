"""``tilegen render``: render a material folder in a Mitsuba scene (or with the built-in flash renderer).

Examples::

    tilegen render out/mat0 --out mat0.png                       # flash photo, 256^2 ... material size
    tilegen render out/mat0 --tile 2 --spp 64 --out tiled.png    # 2x2 tiled preview (scenes/preview.xml)
    tilegen render out/mat0 --light envmap --out sky.exr         # linear EXR under a procedural sky
    tilegen render out/mat0 --scene my_scene.xml --set bsdf=principled --out mine.png

PNG/JPEG output is tone-mapped (clamp + gamma 2.2); EXR output is linear radiance.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import InputError, SceneError


#: the largest image side and samples per pixel `tilegen render` accepts (Dr.Jit indexes samples in 32 bits)
MAX_RES = 16384
MAX_SPP = 65536
#: bytes per image pixel a Mitsuba render holds (film, wavefront state, the float32 output and its encoding)
RENDER_BYTES_PER_PIXEL = 96

def add_arguments(p) -> None:
    p.add_argument("material", help="material folder (albedo/height/roughness[/metallic] maps + material.json)")
    p.add_argument("--out", required=True, help="output image: .exr (linear) or .png/.jpg (tone-mapped)")
    p.add_argument("--scene", default=None,
                   help="scene XML file, or 'flash' / 'preview' (default: flash, or preview when --tile > 1)")
    p.add_argument("--tile", type=int, default=1, help="repeat the material N x N times (default 1)")
    p.add_argument("--res", type=int, default=None, help="image size (default: material size x tile)")
    p.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    p.add_argument("--light", default=None, help="light file from scenes/lights: point | moved | area | envmap")
    p.add_argument("--bsdf", default=None, help="material model: lambert_ggx | principled | roughconductor")
    p.add_argument("--integrator", default="direct", help="direct (default) | prb | path")
    p.add_argument("--light-scale", type=float, default=1.0, help="multiplier on the light (default 1)")
    p.add_argument("--height-scale", type=float, default=None, help="override the material's normal intensity")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--renderer", choices=("mitsuba", "builtin"), default="mitsuba",
                   help="mitsuba (default) or the built-in torch flash renderer (ignores scene options)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any other <default> parameter of the scene (repeatable)")


def _parse_sets(items) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError(f"--set expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def run(args) -> int:
    import torch

    from ..maps import load_material, save_image
    from ..maps.io import check_height_scale
    from .scenes import check_part_name, check_scene, resolve_scene, scene_defaults

    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    out = Path(args.out)
    if out.suffix.lower() not in (".exr", ".png", ".jpg", ".jpeg"):
        raise InputError(f"--out {out}: use a .exr, .png or .jpg file name")
    if args.tile < 1:
        raise InputError(f"--tile must be >= 1, got {args.tile}")
    from ..output import check_output_file  # before any work: options, the output file
    from ..checks import check_positive
    check_output_file(out, "--out"), check_positive(("--res", args.res), ("--spp", args.spp))
    if args.res is not None and args.res > MAX_RES:
        raise InputError(f"--res {args.res}: at most {MAX_RES} pixels per side; use --res {MAX_RES} or less")
    if args.res is not None:
        from ..system.memory import available_memory_bytes

        need, avail = args.res ** 2 * RENDER_BYTES_PER_PIXEL, available_memory_bytes()
        if need > avail:
            fit = int((avail / RENDER_BYTES_PER_PIXEL) ** 0.5) // 256 * 256
            raise InputError(f"--res {args.res}: the image needs about {need / 2 ** 30:.1f} GiB to render, "
                             f"{avail / 2 ** 30:.1f} GiB are available; use --res {max(fit, 256)} or less")
    if args.spp is not None and args.spp > MAX_SPP:
        raise InputError(f"--spp {args.spp}: at most {MAX_SPP} samples per pixel (noise falls as 1/sqrt(spp)); use "
                         f"--spp 1024 or less")
    used = "built-in flash renderer (lambert_ggx model, co-located point light)"
    if args.renderer == "mitsuba":  # resolve the scene, its includes and files before loading the maps
        scene = args.scene or ("preview" if args.tile > 1 else "flash")
        declared = scene_defaults(resolve_scene(scene))
        params = _parse_sets(args.set)
        for name, value in (("light", args.light), ("bsdf", args.bsdf)):
            if value is not None:
                check_part_name(name, value, scene)
                if name not in declared:
                    raise SceneError(f"--{name} {value}: scene {resolve_scene(scene)} declares no '{name}' "
                                     f"parameter (no <default name=\"{name}\">); edit the XML instead or add "
                                     f"the parameter, see docs/scenes.md")
                params[name] = value
        if "tile" in declared:
            params.setdefault("tile", str(args.tile))
            if "wrap" in declared and args.tile > 1:
                params.setdefault("wrap", "repeat")
        elif args.tile > 1:
            raise SceneError(f"--tile {args.tile}: scene {resolve_scene(scene)} declares no 'tile' parameter; "
                             f"use --scene preview, see docs/scenes.md")
        info = check_scene(scene, params)  # the shipped scenes' includes never leave the scene search path
        files = {p.parent.name: p for p in info["includes"]}
        used = (f"scene {info['path']}; bsdf {info['bsdf'] or '(in the XML)'}"
                + (f" ({files['bsdfs']})" if "bsdfs" in files else "")
                + f"; light {info['light'] or '(in the XML)'}" + (f" ({files['lights']})" if "lights" in files else ""))
    material = load_material(args.material)
    if args.height_scale is not None:
        material = material.replace(height_scale=check_height_scale(args.height_scale, "--height-scale"))
    h, w = material.size
    res = args.res or max(h, w) * args.tile
    t0 = time.perf_counter()
    with torch.no_grad():
        if args.renderer == "builtin":
            from .builtin import render_flash

            m = material.tile(args.tile) if args.tile > 1 else material
            if res != m.size[0]:
                m = m.map_tensors(lambda t: torch.nn.functional.interpolate(t, size=(res, res), mode="bilinear",
                                                                            align_corners=False))
            img = render_flash(m, args.light_scale)
        else:
            from .mitsuba import MitsubaRenderer

            r = MitsubaRenderer(scene, res=res, spp=args.spp, integrator=args.integrator, seed=args.seed, **params)
            img = r(material, seed=args.seed, light_scale=args.light_scale)
    dt = time.perf_counter() - t0
    save_image(out, img[0], linear=True)
    print(f"wrote {out} ({res}x{res}, {args.renderer}, {dt:.2f} s, mean linear radiance {float(img.mean()):.4f})",
          file=sys.stderr)
    print(f"used {used}", file=sys.stderr)
    return 0
