"""``tilegen dataset CLASS --count N --res R --seed S --out DIR``: write a procedural SVBRDF dataset.

Layout of DIR:

* ``000000.npz`` ... one file per sample: ``maps`` (C, R, R) float16 in [0, 1] (albedo linear RGB, height,
  roughness[, metallic]), ``pattern`` (1, R, R) for tile/leather (3 channels with ``--pattern color``),
  ``meta`` (JSON bytes: class, seed, drawn parameters, height_scale);
* ``manifest.json``: generator settings and the file list, rewritten atomically after every chunk so an
  interrupted run leaves a valid manifest describing the samples written so far;
* ``contact.png``: a contact sheet of the first samples (maps, pattern, flash rendering).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..classes import get_class, height_scale_for
from ..errors import InputError
from ..output import OutputFolder
from ..checks import check_threads

__all__ = ["add_arguments", "run", "contact_sheet", "write_dataset"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cls", metavar="CLASS", choices=["tile", "leather", "stone", "metal"],
                   help="material class: tile, leather, stone or metal")
    p.add_argument("--count", type=int, default=100, help="number of samples (default 100)")
    p.add_argument("--res", type=int, default=256, help="resolution in pixels (default 256)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--pattern", choices=["binary", "color"], default="binary",
                   help="tile only: binary brick mask or per-brick colour pattern (default binary)")
    p.add_argument("--augment", action="store_true", help="store augmented samples (hue/power/roll/rotate)")
    p.add_argument("--sheet-count", type=int, default=6, help="samples in the contact sheet (default 6)")
    p.add_argument("--sheet-cell", type=int, default=128, help="pixel size of a contact-sheet cell (default 128)")
    p.add_argument("--no-sheet", action="store_true", help="skip the contact sheet")
    p.add_argument("--resume", action="store_true", help="keep samples already listed in an existing manifest")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")


def contact_sheet(cls: str, maps, patterns, path, cell: int = 128) -> Path:
    """Write a contact-sheet PNG: one row per sample with albedo, height, roughness, (metallic,) normal,
    pattern and a flash rendering (built-in renderer, gamma 2.2 display); see :mod:`tilegen_mi.sheets`.

    Args:
        cls: class (for the metallic column and the normal intensity).
        maps: (B, C, H, W) stacked maps in [0, 1].
        patterns: (B, P, H, W) or None.
        path: output PNG.
        cell: pixel size of each cell.
    """
    from ..maps.material import Material
    from ..sheets import CONTACT_COLUMNS, save_material_sheet

    mat = Material.from_channels(maps, height_scale=height_scale_for(cls, maps.shape[-1]), material_class=cls)
    return save_material_sheet(path, mat, patterns, CONTACT_COLUMNS, cell=cell, pad=0)


def write_dataset(cls: str, count: int, res: int, seed: int, out, pattern_mode: str = "binary",
                  augment: bool = False, sheet_count: int = 6, sheet: bool = True, resume: bool = False,
                  chunk: int = 16, sheet_cell: int = 128) -> dict:
    """Write ``count`` samples to ``out`` (see the module doc); returns the final manifest."""

    import torch

    from ..progress import progress

    from ..jsonio import write_json
    from .augment import augment as _augment
    from .dataset import SAMPLE_SUFFIX, item_seed, write_sample
    from .sampling import sample_dict, sample_generator
    from .. import __version__

    if count < 1:
        raise InputError(f"--count must be >= 1, got {count}")
    if not 16 <= res <= 4096:
        raise InputError(f"--res must be from 16 to 4096 pixels (training uses 64-256), got {res}")
    if pattern_mode == "color" and cls != "tile":
        raise InputError("--pattern color is only defined for the tile class")
    folder = OutputFolder(out, "dataset").check()
    out = folder.ensure()  # a run folder: samples are written one by one (atomically), the manifest per chunk
    man_path = out / "manifest.json"
    settings = {"class": cls, "res": res, "seed": seed, "pattern_mode": pattern_mode, "augment": augment,
                "generator": "tilegen_mi.data.materials", "version": __version__,
                "height_scale": height_scale_for(cls, res),
                "channels": ["albedo_r", "albedo_g", "albedo_b", "height", "roughness"]
                + (["metallic"] if get_class(cls).metallic else []),
                "albedo": "linear", "format": "npz float16", "seed_rule": "item_seed(seed, index)"}
    done: list[str] = []
    seeds: list[int] = []
    if resume and man_path.exists():
        done, seeds = _resume_state(man_path, settings, SAMPLE_SUFFIX)
    start = time.time()
    sheet_maps, sheet_pats = [], []
    bar = progress(range(count), total=count, desc=f"dataset {cls} {res}px")

    def manifest(final: bool) -> dict:
        return {**settings, "count": len(done), "requested": count, "complete": final and len(done) == count,
                "files": done, "seeds": seeds, "seconds": round(time.time() - start, 2)}

    for i in bar:
        name = f"{i:06d}{SAMPLE_SUFFIX}"
        s = item_seed(seed, i)
        need_sheet = sheet and i < sheet_count
        if i < len(done) and not need_sheet:
            continue
        d = sample_dict(cls, s, res)
        parts = [d["albedo"], d["height"], d["roughness"]] + ([d["metallic"]] if d["metallic"] is not None else [])
        maps = torch.cat(parts, 0)
        pat = None
        if cls in ("tile", "leather"):
            pat = d["color_pattern"] if pattern_mode == "color" else d["pattern"]
        if augment:
            maps, pat = _augment(cls, maps, pat, sample_generator(cls, s, stream=1))
        if i >= len(done):
            meta = {"class": cls, "seed": s, "index": i, "res": res, "height_scale": settings["height_scale"],
                    "params": d["params"]}
            write_sample(out / name, maps, pat, meta)
            done.append(name)
            seeds.append(s)
            if len(done) % chunk == 0:
                write_json(man_path, manifest(False))
        if need_sheet:
            sheet_maps.append(maps)
            sheet_pats.append(pat)
    man = manifest(True)
    write_json(man_path, man)
    if sheet and sheet_maps:
        pats = torch.stack(sheet_pats) if sheet_pats[0] is not None else None
        contact_sheet(cls, torch.stack(sheet_maps), pats, out / "contact.png", cell=sheet_cell)
    return man


def _resume_state(man_path: Path, settings: dict, suffix: str) -> tuple[list, list]:
    """(files, seeds) of an interrupted run's manifest, checked against this run's settings; a listed sample
    that is missing or empty (a kill mid-write) ends the list there, so it is written again."""
    import json

    try:
        old = json.loads(man_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{man_path}: not readable JSON ({e}); drop --resume or use another --out") from None
    files, seeds = (old.get("files"), old.get("seeds")) if isinstance(old, dict) else (None, None)
    if not isinstance(files, list) or not isinstance(seeds, list) or len(files) != len(seeds) \
            or not all(isinstance(f, str) and f.endswith(suffix) for f in files):
        raise InputError(f"{man_path}: incomplete manifest (needs matching 'files' and 'seeds' lists); drop "
                         f"--resume or use another --out")
    same = all(old.get(k) == settings[k] for k in ("class", "res", "seed", "pattern_mode", "augment"))
    if not same:
        raise InputError(f"{man_path}: settings differ from this run; use another --out or drop --resume")
    n = 0
    while n < len(files) and (man_path.parent / files[n]).is_file() and (man_path.parent / files[n]).stat().st_size:
        n += 1
    return list(files[:n]), list(seeds[:n])


def run(args) -> int:
    import torch

    check_threads(args.threads)
    if args.sheet_count < 0:
        raise InputError(f"--sheet-count must be >= 0 (0 = no contact sheet), got {args.sheet_count}")
    if not 16 <= args.sheet_cell <= 1024:
        raise InputError(f"--sheet-cell must be a cell size from 16 to 1024 pixels, got {args.sheet_cell}")
    OutputFolder(args.out, "dataset").check()  # before any work
    torch.set_num_threads(args.threads)
    man = write_dataset(args.cls, args.count, args.res, args.seed, args.out, pattern_mode=args.pattern,
                        augment=args.augment, sheet_count=args.sheet_count, sheet=not args.no_sheet,
                        resume=args.resume, sheet_cell=args.sheet_cell)
    rate = man["count"] / max(man["seconds"], 1e-9)
    print(f"wrote {man['count']} {args.cls} samples at {args.res}px to {args.out} "
          f"({man['seconds']:.1f} s, {rate:.1f} samples/s)")
    return 0
