"""``tilegen edit CAPTURE_DIR [--pattern P] [--size N] --out DIR``: regenerate a captured material from its
latent (``latent.safetensors``, :mod:`tilegen_mi.capture.latent`) with a new or larger pattern or at a larger
size, without optimising again.

* Same pattern, same size: the captured maps exactly (same W+, noise and pattern phase).
* Conditional classes (tile, leather): ``--pattern FILE`` gives the captured style on a new layout; a pattern
  k times the captured side gives a k times larger material. ``--size N`` without a pattern tiles the
  captured pattern (N must be a multiple of the captured side).
* Unconditional classes (stone, metal): ``--size N`` (a multiple of the model's training resolution).
* A refined capture (per-pixel refinement after the GAN stage, the default with several photos): the latent
  holds the GAN stage, so edit regenerates the GAN material without the refinement; it says so on stderr and
  in ``edit.json`` (``regenerates``).

Noise for a size other than the captured one (``--noise``): the capture optimised its noise maps, so they
are part of the captured appearance.

* ``tile`` (default): every noise map is extended periodically (``noise[y mod h, x mod w]``). With a pattern
  that repeats the captured one (or for unconditional classes at k times the size) the result is exactly the
  captured material repeated k x k; with a new pattern the captured noise is reused under it.
* ``fresh``: the captured noise is kept in the top-left window and fresh N(0, 1) noise from ``--seed`` is
  drawn elsewhere: a larger material that does not repeat the capture (still exactly tileable at its own size).

The pattern phase of phase-aligned models is the captured one when the pattern is the captured pattern or a
tiling of it, and is recomputed from the new pattern otherwise.

Generator identity: the latent records the generator's sha256. The model is ``--generator PATH`` when given,
else the recorded path, else the shipped model of the recorded name; one whose sha256 differs is refused
with an error (a latent only means something for the exact weights it was optimised with).

The output folder is a material folder (maps, ``material.json``) with ``flash.png``, ``tiled_2x2.png``,
``pattern.png`` (conditional classes), its own ``latent.safetensors`` (so edits can be edited again) and
``edit.json``; it is written atomically. ``--export FORMATS`` also writes ``OUT/export/``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional

import torch

from .errors import InputError, InputFileNotFound, notice

NOISE_MODES = ("tile", "fresh")
EDIT_FILE = "edit.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("capture", metavar="CAPTURE_DIR", help="folder written by `tilegen capture` (or `tilegen edit`)")
    p.add_argument("--pattern", metavar="FILE", help="new condition pattern (conditional classes); k times the "
                                                     "captured side gives a k times larger material")
    p.add_argument("--size", type=int, help="material side in pixels (unconditional: a multiple of the training "
                                            "resolution; conditional without --pattern: a multiple of the "
                                            "captured side, the pattern is tiled)")
    p.add_argument("--noise", choices=NOISE_MODES, default="tile",
                   help="noise beyond the captured size: tile = repeat the optimised noise (default), fresh = new "
                        "N(0, 1) noise outside the captured window")
    p.add_argument("--seed", type=int, default=0, help="seed of the fresh noise (--noise fresh)")
    p.add_argument("--generator", metavar="PATH", help="the capture's generator file, if it moved")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (written atomically)")
    p.add_argument("--no-tiled", action="store_true", help="skip the 2x2 tiled Mitsuba preview")
    p.add_argument("--tiled-res", type=int, default=512, help="tiled preview resolution (default 512)")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel of the tiled preview (default 16)")
    p.add_argument("--export", metavar="FORMATS", help="also export (gltf | mtlx | usd | mitsuba | all) into OUT/export/")


# ------------------------------------------------------------------------------------------------
# the generator of a latent
# ------------------------------------------------------------------------------------------------
def latent_generator(meta: dict, generator: Optional[str] = None):
    """Load the generator a latent was optimised with and check its sha256 (see the module doc).

    Raises:
        InputFileNotFound: no candidate file exists. InputError: the files found have another sha256.
    """
    from .nets import load_model
    from .nets.checkpoint import file_sha256, resolve_generator_path

    src = meta.get("generator") or {}
    want = src.get("sha256")
    cands = [generator] if generator else [c for c in (src.get("path"),) if c]
    if not generator and src.get("name") and "/" not in src["name"] and not src["name"].endswith(".safetensors"):
        cands.append(("shipped", src["name"]))
    if not cands:
        raise InputError("the latent records no generator (captured with an in-memory model); pass --generator PATH")
    seen = []
    for c in cands:
        try:
            if isinstance(c, tuple):
                G, _ = load_model(c[1])
            else:
                path = resolve_generator_path(c)
                if want and file_sha256(path) != want:
                    seen.append(f"{path} (sha256 {file_sha256(path)[:12]})")
                    continue
                G, _ = load_model(str(path), str(path))
        except (FileNotFoundError, InputFileNotFound):
            continue
        got = G.source.get("sha256")
        if want and got != want:
            seen.append(f"{G.source['path']} (sha256 {got[:12]})")
            continue
        gcls, lcls = getattr(G.cfg, "material_class", None), meta.get("class")
        if gcls and lcls and gcls != lcls:
            raise InputError(f"the latent says class {lcls!r} but its generator {G.source['path']} is a {gcls!r} "
                             f"model; restore the latent's 'class' ({gcls!r}) or capture again")
        return G
    if seen:
        raise InputError(f"the capture's generator (sha256 {want[:12]}, {src.get('path')}) is not available: "
                         f"{', '.join(seen)} differ (re-trained or re-exported?); pass the original file with "
                         f"--generator PATH, or capture again")
    raise InputFileNotFound(f"the capture's generator {src.get('path') or src.get('name')} was not found; pass it "
                            f"with --generator PATH")


# ------------------------------------------------------------------------------------------------
# noise, pattern, synthesis
# ------------------------------------------------------------------------------------------------
def extend_noise(noise: list[torch.Tensor], shapes: list[tuple], mode: str = "tile",
                 generator: Optional[torch.Generator] = None) -> list[torch.Tensor]:
    """Bring every (1, C, h, w) noise map to its new (C, H, W) shape (see ``--noise`` in the module doc).

    ``tile``: periodic extension ``n[y mod h, x mod w]`` (cropped when smaller); ``fresh``: N(0, 1) from
    ``generator`` everywhere except the top-left ``min(h, H) x min(w, W)`` window, which keeps the captured noise.
    """
    if mode not in NOISE_MODES:
        raise InputError(f"--noise must be one of {NOISE_MODES}, got {mode!r}")
    out = []
    for n, shp in zip(noise, shapes):
        c, H, W = (int(v) for v in shp)
        if n.shape[1] != c:
            raise InputError(f"noise map with {n.shape[1]} channels, the generator expects {c}; wrong --generator?")
        h, w = n.shape[-2:]
        if (h, w) == (H, W):
            out.append(n)
        elif mode == "tile":
            out.append(n.repeat(1, 1, -(-H // h), -(-W // w))[..., :H, :W].contiguous())
        else:
            f = torch.randn(1, c, H, W, generator=generator)
            f[..., :min(h, H), :min(w, W)] = n[..., :min(h, H), :min(w, W)]
            out.append(f)
    return out


def _tiles(pattern: torch.Tensor, base: torch.Tensor) -> bool:
    """Whether ``pattern`` is ``base`` repeated an integer number of times (or ``base`` itself)."""
    H, W = pattern.shape[-2:]
    h, w = base.shape[-2:]
    return H % h == 0 and W % w == 0 and torch.equal(pattern, base.repeat(1, 1, H // h, W // w))


def edit_maps(G, lat: dict, pattern: Optional[torch.Tensor] = None, size: Optional[int] = None,
              noise: str = "tile", seed: int = 0) -> tuple[torch.Tensor, dict]:
    """Regenerate the maps of a latent (:func:`tilegen_mi.capture.latent.load_latent`).

    Args:
        G: the latent's generator (:func:`latent_generator`).
        lat: the loaded latent.
        pattern: new (1, 1, M, M) pattern (conditional), or None for the captured one (tiled to ``size``).
        size: material side (unconditional; conditional without ``pattern``).
        noise, seed: see ``--noise``.

    Returns:
        (maps (1, C, M, M), latent dict {ws, noise, phase} of the result).
    """
    meta = lat["meta"]
    m0 = int(meta["material_size"][0])
    if G.cfg.conditional:
        base = lat["pattern"]
        if pattern is None:
            n = size or m0
            if n % m0:
                raise InputError(f"--size {n}: without --pattern the captured {m0}px pattern is tiled, so --size "
                                 f"must be a multiple of {m0}; or pass --pattern FILE")
            pattern = base.repeat(1, 1, n // m0, n // m0)
        elif size is not None and size != pattern.shape[-1]:
            raise InputError(f"--size {size} disagrees with the pattern ({pattern.shape[-1]} px); drop --size")
        try:
            G.check_size(tuple(pattern.shape[-2:]))
        except ValueError as e:
            raise InputError(f"--pattern: {e}") from None
        out_size = tuple(pattern.shape[-2:])
        keep_phase = _tiles(pattern, base) and (noise == "tile" or out_size == tuple(base.shape[-2:]))
        phase = lat["phase"] if keep_phase else None
    else:
        if pattern is not None:
            raise InputError(f"the {meta.get('class')} model is unconditional; drop --pattern (use --size)")
        out_size = G.fit_size(size or m0, notice)
        phase = None
    from .maps.io import check_material_memory

    hw = out_size if isinstance(out_size, tuple) else (out_size, out_size)
    check_material_memory(hw[0], hw[1], "--size")  # before the synthesis, not an allocation error after it
    g = torch.Generator().manual_seed(int(seed))
    nz = extend_noise(lat["noise"], G.noise_shapes(out_size), noise, g)
    with torch.no_grad():
        if G.phase_aligned and phase is None:
            k = 0 if G.cfg.conditional else 1
            phase = G.pattern_phase(pattern, nz[k] if len(nz) > k else None)
        from .nets.memory import choose_tile
        from .nets.tiled import synthesize_tiled

        side = max(out_size) if isinstance(out_size, (tuple, list)) else int(out_size)
        tile = choose_tile(G, out_size)  # tiles only when the whole material would not fit in memory
        if tile >= side:
            x = G.synthesis(lat["ws"], pattern, nz, size=out_size, phase=phase)
        else:
            print(f"edit: synthesising the {side} px material in {tile} px tiles (same maps)", file=sys.stderr)
            x = synthesize_tiled(G, lat["ws"], pattern, nz, size=out_size, tile=tile, phase=phase)
    return x, {"ws": lat["ws"], "noise": nz, "phase": phase, "pattern": pattern}


def refinement_notice(meta: dict) -> Optional[str]:
    """What an edit of a refined capture regenerates (None for a capture without refinement): the latent
    holds the GAN stage, so the per-pixel refinement (and, for an aligned output, the registration to the
    photos) is not part of the edited material."""
    ref = meta.get("refinement")
    if not ref:
        return None
    return (f"the capture was refined per pixel after its GAN stage ({ref.get('steps')} steps, {ref.get('output')} "
            f"output); edit regenerates the GAN material from the latent, without that refinement (the capture's "
            f"material/ folder holds the refined maps)")


# ------------------------------------------------------------------------------------------------
# command
# ------------------------------------------------------------------------------------------------
def run(args) -> int:
    from .capture.latent import LATENT_FILE, load_latent, save_latent
    from .export import check_export_formats
    from .generate import write_material_folder
    from .jsonio import write_json
    from .maps.material import Material
    from .output import OutputFolder

    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    for flag, value in (("--size", args.size), ("--tiled-res", args.tiled_res), ("--spp", args.spp)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be a positive integer, got {value}")
    export = check_export_formats(args.export)
    out_folder = OutputFolder(args.out, "edit").check()
    out = out_folder.path
    if not args.no_tiled:
        from .render.scenes import check_scene

        check_scene("preview")
    lat = load_latent(args.capture)
    meta = lat["meta"]
    cls = meta.get("class")
    G = latent_generator(meta, args.generator)
    pattern = None
    if args.pattern:
        if not G.cfg.conditional:
            raise InputError(f"the {cls} model is unconditional; drop --pattern (use --size)")
        from .data.patterns import validate_pattern
        from .maps.images import load_pattern

        pattern = load_pattern(args.pattern, crop="none")
        validate_pattern(cls, pattern, str(args.pattern))
    refined = refinement_notice(meta)
    if refined:
        print(f"edit: {refined}", file=sys.stderr)
    x, new = edit_maps(G, lat, pattern, args.size, args.noise, args.seed)
    mat = Material.from_channels(x, height_scale=float(meta["height_scale"]), material_class=cls,
                                 meta={"source": "edit", "capture": str(lat["path"]), "noise": args.noise,
                                       "light_scale": float(meta.get("light_scale", 1.0))})
    used = None
    if G.cfg.conditional:
        used = str(args.pattern) if args.pattern else \
            "captured" + (" (tiled)" if new["pattern"].shape != lat["pattern"].shape else "")
    record = {"capture": str(Path(args.capture).resolve()), "class": cls, "material_size": list(x.shape[-2:]),
              "captured_size": meta.get("material_size"), "pattern": used,
              "noise": args.noise, "seed": args.seed if args.noise == "fresh" else None,
              "generator": G.source, "height_scale": float(meta["height_scale"]),
              "light_scale": float(meta.get("light_scale", 1.0)), "regenerates": refined or "the captured material"}
    with out_folder.write() as tmp:  # one swap: material, previews, latent, edit.json and the export
        record["tiled_preview"] = write_material_folder(
            mat, tmp, new["pattern"], not args.no_tiled, args.tiled_res, args.spp,
            extra_meta={"edit": {k: record[k] for k in ("capture", "pattern", "noise")}},
            light_scale=float(meta.get("light_scale", 1.0)))
        save_latent(tmp / LATENT_FILE, new, cls, meta.get("generator"), new["pattern"], meta["height_scale"],
                    meta.get("light_scale", 1.0), {"edited_from": str(lat["path"]), "pattern_file": args.pattern})
        if export:
            from .export import export_material

            record["export"] = {k: str(out / Path(v).relative_to(tmp)) for k, v in
                                export_material(tmp, export, tmp / "export").items()}
        write_json(tmp / EDIT_FILE, record)
    print(json.dumps({"out": str(out), "class": cls, "size": list(x.shape[-2:])}))
    print(f"edited {cls} capture {args.capture} -> {out} ({x.shape[-1]}x{x.shape[-2]}, noise {args.noise})",
          file=sys.stderr)
    return 0
