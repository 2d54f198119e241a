"""``tilegen generate``: sample tileable materials from a trained generator.

For every seed the command writes ``OUT/<class>_seed<NNNN>/``, a material folder
(:func:`tilegen_mi.maps.io.save_material`: albedo, height, roughness[, metallic], normal, EXR, JSON) plus

* ``flash.png``: the built-in flash render (:func:`tilegen_mi.render.render_flash`, display-encoded),
* ``tiled_2x2.png``: a 2x2 tiled preview rendered with Mitsuba (:func:`tilegen_mi.render.render_tiled`);
  if Mitsuba cannot run here, the built-in renderer on the 2x2-tiled maps is used and the JSON says so,
* ``pattern.png`` for conditional classes (the condition used).

Conditional classes (tile, leather) take ``--pattern FILE`` (grey/RGB/16-bit PNG, JPEG or EXR; 1 = brick
face, 0 = mortar for tiles). Without it, a procedural pattern from :mod:`tilegen_mi.data` is drawn per seed
at the model's training resolution and tiled to ``--size`` (so features keep their trained pixel size).
A pattern or ``--size`` k times the training resolution gives maps k times larger (fully convolutional).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError, OutputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("material_class", metavar="CLASS", help="tile, leather, stone or metal (shipped model), or "
                                                           "a generator .safetensors / run folder")
    p.add_argument("--pattern", metavar="FILE", help="condition pattern image (conditional classes)")
    p.add_argument("--seeds", default="0-7", help="seeds, e.g. 0-7 or 1,5,9 (default 0-7)")
    p.add_argument("--size", type=int, help="output size in pixels (default: the pattern's size, or the "
                                            "training resolution); rounded to a multiple the model supports")
    p.add_argument("--truncation", type=float, default=1.0, help="truncation psi toward w_avg (default 1)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-tiled", action="store_true", help="skip the 2x2 tiled Mitsuba preview")
    p.add_argument("--tiled-res", type=int, default=512, help="tiled preview resolution (default 512)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel of the tiled preview (default 16)")


def round_size(n: int, multiple: int) -> int:
    """Nearest positive multiple of ``multiple``."""
    return max(multiple, int(round(n / multiple)) * multiple)


def procedural_pattern(cls: str, seed: int, train_res: int, size: int):
    """A (1, 1, size, size) procedural pattern drawn at ``train_res`` and tiled (size % train_res == 0)."""
    from .data import sample_material

    _, pat = sample_material(cls, seed, res=train_res)
    if pat is None:
        raise InputError(f"class {cls!r} has no procedural pattern; pass --pattern FILE or a conditional class")
    k = size // train_res
    return pat[:1].float().repeat(1, 1, k, k)


def generate(G, seeds, pattern=None, size=None, truncation: float = 1.0, procedural_class: str | None = None):
    """Yield (seed, maps (1, C, H, W) in [0, 1], pattern (1, 1, H, W) or None) for each seed.

    z and the noise inputs come from ``torch.Generator().manual_seed(seed)``, so a seed always gives the
    same material at a given size.
    """
    import torch

    cfg = G.cfg
    for seed in seeds:
        pat = pattern
        if cfg.conditional and pat is None:
            n = round_size(size or cfg.res, cfg.res)
            pat = procedural_pattern(procedural_class or cfg.material_class, seed, cfg.res, n)
        out_size = tuple(pat.shape[-2:]) if cfg.conditional else round_size(size or cfg.res, cfg.res)
        g = torch.Generator().manual_seed(int(seed))
        z = torch.randn(1, G.z_dim, generator=g)
        noise = [torch.randn(1, *s, generator=g) for s in G.noise_shapes(out_size)]
        with torch.no_grad():
            x = G(z, pat, noise=noise, size=out_size, truncation=truncation)
        yield seed, x, pat


def run(args) -> int:
    import torch

    from .maps.color import tonemap
    from .maps.io import save_material
    from .maps.images import load_pattern, save_image
    from .nets import load_generator
    from .render import render_flash
    from .sheets import flash_display
    from .util import parse_seeds, progress, write_json

    from .util import check_finite, check_output_dir  # before any work: options, the output folder
    check_output_dir(args.out, "--out"), check_finite(("--truncation", args.truncation))
    for flag, value in (("--size", args.size), ("--tiled-res", args.tiled_res), ("--spp", args.spp)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be a positive integer, got {value}")
    torch.set_num_threads(1)
    G, meta = load_generator(args.material_class)
    cfg = G.cfg
    cls = cfg.material_class or Path(args.material_class).stem
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"--out {out}: cannot create the folder ({e.strerror or e}); choose another --out") from e
    pattern, pattern_source = None, None
    if args.pattern:
        if not cfg.conditional:
            raise InputError(f"the {cls} model is unconditional; drop --pattern")
        pattern = load_pattern(args.pattern)
        n = args.size or pattern.shape[-1]
        n = round_size(n, cfg.total_stride)
        if tuple(pattern.shape[-2:]) != (n, n):
            pattern = load_pattern(args.pattern, size=n)
        pattern_source = str(args.pattern)
    elif cfg.conditional:
        pattern_source = f"procedural ({cls}, drawn per seed at {cfg.res} px, tiled)"
        print(f"no --pattern given: using a procedural {cls} pattern per seed", file=sys.stderr)
    if args.size and not cfg.conditional and args.size % cfg.res:
        print(f"--size {args.size} rounded to {round_size(args.size, cfg.res)} (multiple of {cfg.res})",
              file=sys.stderr)
    tiled_note = None
    written = []
    for seed, x, pat in progress(generate(G, seeds, pattern, args.size, args.truncation, cls), total=len(seeds),
                                 desc=f"generate {cls}"):
        mat = G.to_material(x, model=meta.get("path"), seed=int(seed), truncation=args.truncation,
                            pattern=pattern_source)
        folder = out / f"{cls}_seed{seed:04d}"
        save_material(mat, folder, extra_meta={"generator_kimg": meta.get("kimg")})
        save_image(folder / "flash.png", flash_display(mat))
        if pat is not None:
            save_image(folder / "pattern.png", pat[0])
        if not args.no_tiled:
            try:
                from .render import render_tiled

                img = render_tiled(mat, n=2, res=args.tiled_res, spp=args.spp, seed=int(seed))
                tiled_note = "mitsuba render_tiled (scenes/preview.xml)"
            except Exception as e:  # Mitsuba unavailable: still give a tiled preview
                import torch.nn.functional as F

                t = mat.tile(2)
                img = F.interpolate(render_flash(t), size=(args.tiled_res, args.tiled_res), mode="area")
                tiled_note = f"built-in renderer on 2x2 tiled maps (Mitsuba failed: {e})"
            save_image(folder / "tiled_2x2.png", tonemap(img))
        written.append(str(folder))
    write_json(out / "generate.json", {"class": cls, "model": meta.get("path"), "kimg": meta.get("kimg"),
                                       "seeds": seeds, "truncation": args.truncation, "pattern": pattern_source,
                                       "size": list(x.shape[-2:]), "tiled_preview": tiled_note,
                                       "materials": written})
    print(json.dumps({"out": str(out), "materials": len(written), "size": list(x.shape[-2:])}))
    return 0
