"""``tilegen generate``: sample tileable materials from a trained generator.

For every seed the command writes ``OUT/<class>_seed<NNNN>/``, a material folder
(:func:`tilegen_mi.maps.io.save_material`: albedo, height, roughness[, metallic], normal, EXR, JSON) plus

* ``flash.png``: the built-in flash render (:func:`tilegen_mi.render.render_flash`, display-encoded),
* ``tiled_2x2.png``: a 2x2 tiled preview rendered with Mitsuba (:func:`tilegen_mi.render.render_tiled`);
  if Mitsuba cannot run here, the built-in renderer on the 2x2-tiled maps is used and the JSON says so,
* ``pattern.png`` for conditional classes (the condition used).

Conditional classes (tile, leather) take ``--pattern FILE`` (grey/RGB/16-bit PNG, JPEG or EXR; 1 = brick
face, 0 = mortar for tiles). Without it, a procedural pattern from :mod:`tilegen_mi.data` is drawn per seed
directly at ``--size`` (one layout over the whole material, not a small pattern repeated). The procedural
layouts are defined in fractions of the tile (a fixed number of brick rows / crease lines per tile), so at
``--size`` k times the training resolution the bricks and creases are k times larger in pixels than the
ones the model was trained on; pass a pattern of your own to control the feature size. A pattern or
``--size`` k times the training resolution gives maps k times larger (fully convolutional).

The model argument is a class name (the shipped model) unless it contains a path separator or ends in
``.safetensors``; ``--generator PATH`` names a file or run folder explicitly. A folder that happens to be
called ``metal`` in the working directory is therefore never mistaken for the model.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError, notice
from .system.llvm import LLVMNotFoundError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("material_class", metavar="CLASS", help="tile, leather, stone or metal (shipped model), or a "
                                                           "path (with a '/' or ending in .safetensors)")
    p.add_argument("--generator", metavar="PATH", help="generator .safetensors or run folder (instead of the "
                                                       "shipped model of CLASS)")
    p.add_argument("--pattern", metavar="FILE", help="condition pattern image (conditional classes)")
    p.add_argument("--seeds", default="0-7", help="seeds, e.g. 0-7 or 1,5,9 (default 0-7)")
    p.add_argument("--size", type=int, help="output size in pixels (default: the pattern's size, or the "
                                            "training resolution); rounded to a multiple the model supports. "
                                            "Without --pattern the procedural layout is drawn at this size with "
                                            "a fixed brick/crease count per tile, so features grow with --size")
    p.add_argument("--truncation", type=float, default=1.0, help="truncation psi toward w_avg (default 1)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-tiled", action="store_true", help="skip the 2x2 tiled Mitsuba preview")
    p.add_argument("--tiled-res", type=int, default=512, help="tiled preview resolution (default 512)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel of the tiled preview (default 16)")
    p.add_argument("--export", metavar="FORMATS", help="also export every material (gltf | mtlx | usd | mitsuba | "
                                                       "all, or a comma list) into OUT/export/<material>/")


#: the most materials one `tilegen generate` writes (each is a folder of maps and previews)
MAX_SEEDS = 10000

#: Largest side of the material that the flash and tiled previews are rendered from (bigger materials are
#: area-downsampled for the previews only; the maps are written at full size).
PREVIEW_MAX = 2048


def write_material_folder(mat, folder, pattern=None, tiled: bool = True, tiled_res: int = 512, spp: int = 16,
                          seed: int = 0, extra_meta: dict | None = None, light_scale: float = 1.0) -> str | None:
    """Write a material folder with its previews, as ``tilegen generate`` does for every seed: the maps
    (:func:`~tilegen_mi.maps.io.save_material`), ``flash.png``, ``viewer.html``, ``pattern.png`` (when given) and
    ``tiled_2x2.png`` (Mitsuba, or the built-in renderer when Mitsuba cannot run). Returns how the tiled
    preview was made (None without it)."""
    from .maps.color import tonemap
    from .maps.images import save_image
    from .maps.io import save_material
    from .render import render_flash
    from .sheets import flash_display

    folder = Path(folder)
    save_material(mat, folder, extra_meta=extra_meta)
    if max(mat.albedo.shape[-2:]) > PREVIEW_MAX:  # previews of a large material from an area-downsampled copy
        import torch.nn.functional as F

        from dataclasses import replace

        k = -(-max(mat.albedo.shape[-2:]) // PREVIEW_MAX)
        mat = replace(mat.map_tensors(lambda t: F.avg_pool2d(t, k)), height_scale=mat.height_scale / k)
    save_image(folder / "flash.png", flash_display(mat))
    _write_viewer(folder)
    if pattern is not None:
        save_image(folder / "pattern.png", pattern[0])
    if not tiled:
        return None
    try:
        from .render import render_tiled

        img = render_tiled(mat, n=2, res=tiled_res, spp=spp, seed=int(seed), light_scale=light_scale)
        note = "mitsuba render_tiled (scenes/preview.xml)"
    except (ImportError, LLVMNotFoundError) as e:  # no usable Mitsuba here (only that): a built-in preview
        import torch.nn.functional as F

        img = F.interpolate(render_flash(mat.tile(2), light_scale), size=(tiled_res, tiled_res), mode="area")
        note = f"built-in renderer on 2x2 tiled maps (Mitsuba failed: {e})"
    save_image(folder / "tiled_2x2.png", tonemap(img))
    return note


def _write_viewer(folder: Path) -> None:
    """``viewer.html``, the relightable tiled preview in the browser (:mod:`tilegen_mi.view`)."""
    from .view import write_viewer

    write_viewer(folder)


def procedural_pattern(cls: str, seed: int, size: int):
    """A (1, 1, size, size) procedural pattern drawn directly at ``size`` (one layout per material; its
    features are fractions of the tile, so they scale with ``size``)."""
    from .data import sample_material

    _, pat = sample_material(cls, seed, res=size)
    if pat is None:
        raise InputError(f"class {cls!r} has no procedural pattern; pass --pattern FILE or a conditional class")
    return pat[:1].float()


def generate(G, seeds, pattern=None, size=None, truncation: float = 1.0, procedural_class: str | None = None):
    """Yield (seed, maps (1, C, H, W) in [0, 1], pattern (1, 1, H, W) or None) for each seed.

    z and the noise inputs come from ``torch.Generator().manual_seed(seed)``, so a seed always gives the
    same material at a given size.
    """
    import sys

    import torch

    from .nets.memory import choose_tile, estimate_synthesis_bytes
    from .nets.tiled import synthesize_tiled

    from .maps.io import check_material_memory

    cfg = G.cfg
    for seed in seeds:
        pat = pattern
        if cfg.conditional and pat is None:
            n = G.fit_size(size or cfg.res)
            check_material_memory(n, n, "--size")  # before the pattern is drawn at that size
            pat = procedural_pattern(procedural_class or cfg.material_class, seed, n)
        out_size = tuple(pat.shape[-2:]) if cfg.conditional else G.fit_size(size or cfg.res)
        hw = out_size if isinstance(out_size, tuple) else (out_size, out_size)
        check_material_memory(hw[0], hw[1], "--size")  # the maps must fit even when synthesised in tiles
        g = torch.Generator().manual_seed(int(seed))
        z = torch.randn(1, G.z_dim, generator=g)
        noise = [torch.randn(1, *s, generator=g) for s in G.noise_shapes(out_size)]
        side = max(out_size) if isinstance(out_size, tuple) else out_size
        tile = choose_tile(G, out_size)  # the largest tile that fits half the available memory
        with torch.no_grad():
            if tile >= side:
                x = G(z, pat, noise=noise, size=out_size, truncation=truncation)
            else:
                print(f"generate: {side} px needs about {estimate_synthesis_bytes(G, out_size) / 2 ** 30:.1f} GiB "
                      f"at once; synthesising in {tile} px tiles (same maps)", file=sys.stderr)
                ws = G.mapping_forward(z, truncation=truncation)
                x = synthesize_tiled(G, ws, pat, noise, size=out_size, tile=tile)
        yield seed, x, pat


def run(args) -> int:
    import torch

    from .export import check_export_formats
    from .maps.images import load_pattern
    from .output import OutputFolder
    from .checks import parse_seeds
    from .progress import progress
    from .jsonio import write_json

    from .checks import check_finite  # before any work: options, the output folder

    check_finite(("--truncation", args.truncation))
    if not -2.0 <= args.truncation <= 2.0:
        raise InputError(f"--truncation {args.truncation:g}: psi must be within [-2, 2] (1 = none, 0.7 typical, 0 = "
                         f"the mean material)")
    for flag, value in (("--size", args.size), ("--tiled-res", args.tiled_res), ("--spp", args.spp)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be a positive integer, got {value}")
    export = check_export_formats(getattr(args, "export", None))
    out_folder = OutputFolder(args.out, "generate").check()
    out = out_folder.path
    if not args.no_tiled:
        from .render.scenes import check_scene

        check_scene("preview")
    torch.set_num_threads(1)
    from .nets import load_model

    G, meta = load_model(args.material_class, getattr(args, "generator", None))
    cfg = G.cfg
    cls = cfg.material_class or Path(args.material_class).stem
    seeds = parse_seeds(args.seeds)
    if args.size:
        from .maps.io import check_material_memory

        check_material_memory(args.size, args.size, "--size")  # before anything is drawn at that size
    if len(seeds) > MAX_SEEDS:
        raise InputError(f"--seeds {args.seeds}: {len(seeds)} materials, more than {MAX_SEEDS} in one run; split it "
                         f"into several runs (e.g. --seeds 0-{MAX_SEEDS - 1})")
    pattern, pattern_source, size = None, None, args.size  # size: what generate() draws, rounded here once
    if args.pattern:
        if not cfg.conditional:
            raise InputError(f"the {cls} model is unconditional; drop --pattern")
        pattern = load_pattern(args.pattern)
        size = n = G.fit_size(args.size, notice) if args.size else G.fit_size(pattern.shape[-1], notice, "pattern side")
        if tuple(pattern.shape[-2:]) != (n, n):
            pattern = load_pattern(args.pattern, size=n)
        pattern_source = str(args.pattern)
    elif cfg.conditional:
        size = n = G.fit_size(args.size or cfg.res, notice)
        pattern_source = f"procedural ({cls}, drawn per seed at {n} px)"
        print(f"no --pattern given: using a procedural {cls} pattern per seed, drawn at {n} px", file=sys.stderr)
    elif args.size:
        size = G.fit_size(args.size, notice)
    tiled_note = None
    written, exported = [], {}
    with out_folder.write() as tmp:  # one swap: every material folder, the exports and generate.json
        for seed, x, pat in progress(generate(G, seeds, pattern, size, args.truncation, cls),
                                     total=len(seeds), desc=f"generate {cls}"):
            mat = G.to_material(x, model=meta.get("path"), seed=int(seed), truncation=args.truncation,
                                pattern=pattern_source)
            name = f"{cls}_seed{seed:04d}"
            tiled_note = write_material_folder(mat, tmp / name, pat, not args.no_tiled, args.tiled_res, args.spp,
                                               int(seed), extra_meta={"generator_kimg": meta.get("kimg")})
            if export:
                from .export import export_material

                exported[name] = {k: str(out / Path(v).relative_to(tmp)) for k, v in
                                  export_material(tmp / name, export, tmp / "export" / name).items()}
            written.append(str(out / name))
        write_json(tmp / "generate.json", {"class": cls, "model": meta.get("path"), "kimg": meta.get("kimg"),
                                           "seeds": seeds, "truncation": args.truncation, "pattern": pattern_source,
                                           "size": list(x.shape[-2:]), "tiled_preview": tiled_note,
                                           "materials": written, **({"export": exported} if export else {})})
    print(json.dumps({"out": str(out), "materials": len(written), "size": list(x.shape[-2:])}))
    return 0
