#!/usr/bin/env python
"""Capture every real flash photo of ``../shared/data/photos`` (read in place, never copied).

For each manifest entry: tile photos use their first listed pattern (photos without one are skipped, as in
the reference code); leather photos take a crease pattern from the manifest's leather pool (entry i gets
pattern i * 7 mod pool size, deterministic); stone and metal are unconditional. Each capture writes a full
capture folder under ``--out`` (report.html etc.; these contain the photo, so keep them out of the
repository) and is checked for:

* finishing (no error, finite maps);
* exact tileability: :func:`~tilegen_mi.capture.loop.periodicity_error` (the generator fed 2x2-tiled
  inputs must reproduce the 2x2-tiled maps; ``tileable`` = error < 1e-4), plus the seam score of
  ``../shared/tools/seam.py`` (independent of this package; about 1.2 or less for an exact tile) on the
  captured albedo, height and roughness PNGs, and the package's own
  :func:`~tilegen_mi.tiling.seam_ratio`;
* the style distance of the final render to the photo;
* light baked into the albedo: :func:`~tilegen_mi.tiling.boundary_band` of the captured albedo (the
  amplitude of its lowest spatial frequency, one period per tile, relative to its mean; a band at the tile
  boundaries when large), the highlight leakage (:func:`~tilegen_mi.capture.target.highlight_leakage`) and,
  beside it, the same leakage averaged over the material's placements under the flash
  (:func:`~tilegen_mi.capture.target.placement_leakage`, ``leakage_placement``) and its size in the
  albedo's own units (:func:`~tilegen_mi.capture.target.leakage_amplitude`, ``leakage_amplitude``: how much
  brighter the albedo is under the flash, relative to its mean) and where the final placement's leakage falls
  among those of the material's shifts (:func:`~tilegen_mi.capture.target.placement_leakage_z`, ``leakage_z``,
  signed: its mean over photos is the systematic part of the leakage); the last three are reported, not in
  the verdict;
* conditional classes (the prior's gate): the pattern contrast of photo and re-render
  (:func:`~tilegen_mi.capture.validate.pattern_contrast`: mean luminance inside / outside the pattern, aligned
  by the circular shift of strongest correlation) and whether the re-render keeps it (same side of 1, within
  x1.5: :func:`~tilegen_mi.capture.validate.contrast_kept`).

``--baseline FILE`` (an earlier ``--json`` output of this script, e.g. the shipped model's, which the prior's
gate records once) compares every capture with the baseline's capture of the same photo: the ratio of the style
distances, the change of |highlight leakage| and whether the baseline kept the contrast; per class, the ratios of
the means and the gate's verdict for classes without a pattern (``within_10pct``: style distance and |leakage|
means at most 1.1x the baseline's) or with one (``contrast_kept`` on every photo); the ratio of the
placement-averaged leakage means and of the mean |leakage amplitude| are reported beside the verdict.

``--lattice-roll PX`` (a diagnostic, unconditional classes) rolls the generator's maps by PX pixels down and
right before the capture sees them. The capture translates the material at random on every step, so nothing
in it ties the material to the photo's frame except the generator's own layout lattice (its constant repeats
every training-size tile) and the final, unshifted placement; a light baked at the flash would stay under
the flash when the lattice moves, while structure that belongs to the lattice moves with it (docs/capture.md,
"What the leakage at one placement measures"). The settings record it.

``--sheets DIR`` also writes small report sheets ``capture_<class>_<name>.png`` (re-render, 2x2 tiled
render, maps; no photo pixels) for the first ``--sheet-count`` captures of each class.

``--merge A.json B.json`` joins the outputs of one run split over processes (disjoint ``--only`` lists, the
same settings) into one result with the per-class summary over all photos and, with ``--baseline``, the
comparison; it captures nothing. ``--remeasure ROOT`` first recomputes the leakage measures of every merged
row from the maps its capture folder saved (``material/``; a row's ``folder`` relative to ROOT when it is
relative), so a record gains a measure added after its captures ran.

``--contact FILE`` writes the gate's contact sheet: the re-renders only (no photo pixels), one column per
selected photo, one row per ``--contact-row LABEL=DIR[,DIR...]`` (the ``--out`` folders of earlier runs, e.g.
the baseline's and the two halves of a candidate's captures) and, unless ``--no-capture``, a last row with
this run's captures. ``--no-capture`` only assembles the sheet from the given rows.

Usage::

    python scripts/capture_real.py --json                         # all photos, 128 px, 150 steps
    python scripts/capture_real.py --classes tile --max-per-class 2 --steps 500 --size 256
    python scripts/capture_real.py --sheets docs --sheet-count 1 --generator-dir runs
    python scripts/capture_real.py --classes stone --size 256 --steps 500 --generator CANDIDATE \
        --baseline docs/bench/gate_stone_shipped.json --json
    python scripts/capture_real.py --classes stone --no-capture --contact docs/bench/gate_stone_rerenders.png \
        --contact-row "shipped=runs/base_a,runs/base_b" --contact-row "candidate=runs/cand_a,runs/cand_b"
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

from tilegen_mi.capture.options import CLASS_INIT, CLASS_REGION_WEIGHT, INITS
from tilegen_mi.classes import CLASS_TABLE
from tilegen_mi.progress import progress

ROOT = Path(__file__).resolve().parents[1]

PHOTOS = ROOT.parent / "shared" / "data" / "photos"
SEAM_TOOL = ROOT.parent / "shared" / "tools" / "seam.py"


def seam_scores(files: list[Path]) -> dict:
    """Scores of the independent seam tool (empty when the tool is absent)."""
    if not SEAM_TOOL.is_file():
        return {}
    out = subprocess.run([sys.executable, str(SEAM_TOOL), *map(str, files)], capture_output=True, text=True,
                         check=True)
    return {Path(k).name: v for k, v in json.loads(out.stdout).items()}


def pick_pattern(entry: dict, manifest: dict, index: int) -> str | None:
    if entry.get("patterns"):
        return entry["patterns"][0]
    if entry["class"] == "leather" and manifest.get("leather_patterns"):
        pool = manifest["leather_patterns"]
        return pool[(index * 7) % len(pool)]
    return None


def contact_row(spec: str) -> tuple[str, list[Path]]:
    """``LABEL=DIR[,DIR...]`` -> (label, folders); ``ValueError`` when the form is wrong or a folder is missing."""
    label, sep, dirs = spec.partition("=")
    folders = [Path(d) for d in dirs.split(",") if d.strip()]
    if not sep or not label.strip() or not folders:
        raise ValueError(f"--contact-row {spec!r}: expected LABEL=DIR[,DIR...]")
    for f in folders:
        if not f.is_dir():
            raise ValueError(f"--contact-row {spec!r}: {f} is not a folder; pass the --out folder of an earlier run")
    return label.strip(), folders


def render_file(folders: list[Path], cls: str, name: str) -> Path | None:
    """The re-render of photo ``name`` in the first of ``folders`` that captured it, else ``None``."""
    for f in folders:
        p = f / f"{cls}_{name}" / "render.png"
        if p.is_file():
            return p
    return None


def write_contact(path: Path, todo: list, extra_rows: list, own: tuple[str, dict] | None = None) -> None:
    """The gate's contact sheet: one column per selected photo (``todo``), one row per ``(label, folders)`` of
    ``extra_rows`` and, with ``own`` = (label, {photo: capture folder}), a last row of this run's captures."""
    from tilegen_mi.sheets import contact_grid

    names = [(e["class"], Path(e["photo"]).stem, e["photo"]) for e, _ in todo]
    if not names:
        return
    grid = [(label, [render_file(dirs, c, n) for c, n, _ in names]) for label, dirs in extra_rows]
    if own is not None:
        label, folders = own
        grid.append((label, [Path(folders[p]) / "render.png" if p in folders else None for _, _, p in names]))
    contact_grid(path, grid, [n for _, n, _ in names])
    print(f"contact sheet: {path}", file=sys.stderr)


def roll_maps(G, r: int) -> None:
    """``--lattice-roll``: from now on ``G.synthesis`` returns its maps circularly rolled by ``r`` pixels in
    both directions (the maps stay exactly periodic; the lattice of the generator's constant moves by ``r``)."""
    synthesis = G.synthesis

    def rolled(*args, **kwargs):
        return torch.roll(synthesis(*args, **kwargs), (r, r), (2, 3))

    G.synthesis = rolled


def summarise(rows: list[dict], classes: list[str]) -> dict:
    """Per-class summary of capture rows (counts, tileability, means of style distance and |leakage|, ...)."""
    summary = {}
    for cls in classes:
        rs = [r for r in rows if r["class"] == cls]
        done = [r for r in rs if r.get("finished")]
        summary[cls] = {"captures": len(rs), "finished": len(done),
                        "tileable": sum(1 for r in done if r.get("tileable")),
                        "max_periodicity_error": max((r["periodicity_error"] for r in done
                                                      if r.get("periodicity_error") is not None), default=None),
                        "style_distance_mean": (sum(r["style_distance"] for r in done) / len(done)) if done else None,
                        "max_seam_tool": max((max(r["seam_tool"].values()) for r in done if r.get("seam_tool")),
                                             default=None),
                        "max_seam_ratio": max((max(r["seam_ratio"].values()) for r in done), default=None),
                        "max_boundary_band": max((r["boundary_band"] for r in done), default=None),
                        "contrast_kept": sum(1 for r in done if r.get("contrast_kept")),
                        "contrast_measured": sum(1 for r in done if "contrast_kept" in r),
                        "leakage_mean": (sum(abs(r["leakage"]) for r in done) / len(done)) if done else None}
        placed = [r["leakage_placement"] for r in done if r.get("leakage_placement") is not None]
        if placed:
            summary[cls]["leakage_placement_mean"] = sum(placed) / len(placed)
        amp = [abs(r["leakage_amplitude"]) for r in done if r.get("leakage_amplitude") is not None]
        if amp:
            summary[cls]["leakage_amplitude_abs_mean"] = sum(amp) / len(amp)
        zs = [r["leakage_z"] for r in done if r.get("leakage_z") is not None]
        if zs:
            summary[cls]["leakage_z_mean"] = sum(zs) / len(zs)
    return summary


def remeasure(result: dict, root: Path) -> dict:
    """Recompute :func:`~tilegen_mi.capture.target.leakage_measures` of every finished row of ``result`` in
    place from the maps its capture folder saved (a relative ``folder`` is taken under ``root``);
    ``ValueError`` (one line) when a folder has no saved material. Returns ``result``."""
    from tilegen_mi.capture.target import leakage_measures
    from tilegen_mi.maps.io import load_material

    size = (result.get("settings") or {}).get("size")
    if not isinstance(size, int):
        raise ValueError("--remeasure: the result records no capture size in its settings; remeasure only "
                         "results of this script")
    for r in result["rows"]:
        if not r.get("finished"):
            continue
        folder = Path(r.get("folder", ""))
        folder = folder if folder.is_absolute() else root / folder
        if not (folder / "material").is_dir():
            raise ValueError(f"--remeasure {root}: {folder / 'material'} does not exist; pass the folder the "
                             f"captures of {r['photo']} were written under (their --out)")
        r.update(leakage_measures(load_material(folder / "material").albedo, size))
    result["summary"] = summarise(result["rows"], list(result["summary"]))
    return result


def read_result(path: Path, flag: str) -> dict:
    """An earlier ``--json`` output of this script; ``ValueError`` (one line naming ``flag``) otherwise."""
    try:
        result = json.loads(Path(path).read_text())
        if not isinstance(result, dict) or not isinstance(result.get("rows"), list):
            raise ValueError("no list of rows")
    except (OSError, ValueError) as exc:
        raise ValueError(f"{flag} {path}: not a result of this script ({type(exc).__name__}); pass the file an "
                         f"earlier `capture_real.py --json` printed") from None
    return result


def merge_results(parts: list[dict]) -> dict:
    """One result from several of the same settings and generators (photos split over processes)."""
    settings = parts[0].get("settings")
    for p in parts[1:]:
        if p.get("settings") != settings:
            raise ValueError("--merge: the results differ in their settings or generators; merge only the parts "
                             "of one run")
    rows = [r for p in parts for r in p["rows"]]
    photos = [r["photo"] for r in rows]
    twice = sorted({x for x in photos if photos.count(x) > 1})
    if twice:
        raise ValueError(f"--merge: {twice[0]} is captured in more than one part; merge disjoint parts")
    classes = list(dict.fromkeys(r["class"] for r in rows))
    return {"settings": settings, "summary": summarise(rows, classes),
            "skipped": [s for p in parts for s in p.get("skipped", [])], "rows": rows,
            "merged_from": len(parts)}


def compare_to_baseline(result: dict, baseline: dict) -> dict:
    """Add the comparison with ``baseline`` (an earlier result of this script) to ``result`` in place.

    Rows match by photo; each matched row gets ``vs_baseline`` (style distance ratio, |leakage| change, the
    baseline's ``contrast_kept``), each class summary ``vs_baseline`` (matched count, ratios of the means,
    ``within_10pct`` and, with patterns, ``contrast_kept_all``). Returns ``result``."""
    base = {r["photo"]: r for r in baseline.get("rows", []) if r.get("finished")}
    for cls, summ in result["summary"].items():
        pairs = [(r, base[r["photo"]]) for r in result["rows"]
                 if r.get("class") == cls and r.get("finished") and r["photo"] in base]
        for r, b in pairs:
            ratio = r["style_distance"] / max(b["style_distance"], 1e-12)
            r["vs_baseline"] = {"style_distance_ratio": round(ratio, 4),
                                "leakage_abs_change": round(abs(r["leakage"]) - abs(b["leakage"]), 4),
                                "baseline_contrast_kept": b.get("contrast_kept")}
        if not pairs:
            summ["vs_baseline"] = {"matched": 0}
            continue
        mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
        sd = mean([r["style_distance"] for r, _ in pairs]) / max(mean([b["style_distance"] for _, b in pairs]), 1e-12)
        lk = mean([abs(r["leakage"]) for r, _ in pairs]) / max(mean([abs(b["leakage"]) for _, b in pairs]), 1e-12)
        out = {"matched": len(pairs), "style_distance_mean_ratio": round(sd, 4), "leakage_abs_mean_ratio": round(lk, 4),
               "within_10pct": bool(sd <= 1.1 and lk <= 1.1)}
        placed = [(r, b) for r, b in pairs if "leakage_placement" in r and "leakage_placement" in b]
        if placed:  # reported beside the verdict
            out["leakage_placement_mean_ratio"] = round(
                mean([r["leakage_placement"] for r, _ in placed]) / max(mean([b["leakage_placement"] for _, b in placed]),
                                                                      1e-12), 4)
        amp = [(r, b) for r, b in pairs if "leakage_amplitude" in r and "leakage_amplitude" in b]
        if amp:  # reported beside the verdict
            out["leakage_amplitude_abs_mean_ratio"] = round(
                mean([abs(r["leakage_amplitude"]) for r, _ in amp])
                / max(mean([abs(b["leakage_amplitude"]) for _, b in amp]), 1e-12), 4)
        zs = [(r, b) for r, b in pairs if "leakage_z" in r and "leakage_z" in b]
        if zs:  # reported beside the verdict: signed, so side by side rather than as a ratio
            out["leakage_z_mean"] = round(mean([r["leakage_z"] for r, _ in zs]), 3)
            out["baseline_leakage_z_mean"] = round(mean([b["leakage_z"] for _, b in zs]), 3)
        if any("contrast_kept" in r for r, _ in pairs):
            out["contrast_kept_all"] = all(r.get("contrast_kept") for r, _ in pairs)
            out["baseline_contrast_kept"] = sum(1 for _, b in pairs if b.get("contrast_kept"))
        summ["vs_baseline"] = out
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, default=PHOTOS)
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    ap.add_argument("--max-per-class", type=int, default=None)
    ap.add_argument("--only", default=None, help="comma-separated photo names (file stems) to capture")
    ap.add_argument("--refine", type=int, default=0, help="per-pixel refinement steps after the GAN stage")
    ap.add_argument("--size", type=int, default=128, help="capture resolution (default 128)")
    ap.add_argument("--steps", type=int, default=150, help="steps per capture (default 150)")
    ap.add_argument("--renderer", default="mitsuba", choices=("mitsuba", "builtin"))
    ap.add_argument("--coarse", type=float, default=None,
                    help="fraction of the steps at half resolution (default: the capture's; 0 = every step at N)")
    ap.add_argument("--spp", type=int, default=None, help="Mitsuba samples per pixel in the loop (default: the capture's)")
    ap.add_argument("--region-weight", type=float, default=None,
                    help="weight of the capture's region term (default: the capture's)")
    ap.add_argument("--init", default=None, choices=INITS, help="latent initialisation (default: the class's)")
    ap.add_argument("--init-candidates", type=int, default=None,
                    help="random latents --init best scores besides w_avg (default: the capture's)")
    ap.add_argument("--race-steps", type=int, default=None,
                    help="steps each start of --init race runs before the choice (default: the capture's)")
    ap.add_argument("--seed", type=int, default=None,
                    help="capture seed (start latent, noise, translations, render noise; default: the capture's)")
    ap.add_argument("--generator-dir", default=None, help="folder with <class>.safetensors or "
                                                          "<class>/G_ema.safetensors (default: shipped weights)")
    ap.add_argument("--generator", default=None, help="one generator file or run folder for the (single) class")
    ap.add_argument("--lattice-roll", type=int, default=0, metavar="PX",
                    help="diagnostic, unconditional classes: roll the generator's maps by PX pixels (default 0)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "capture_real")
    ap.add_argument("--sheets", type=Path, default=None, help="write small report sheets here (e.g. docs)")
    ap.add_argument("--sheet-count", type=int, default=1, help="sheets per class")
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads of torch and of Dr.Jit's renders per process (default 1: every capture "
                         "bit-reproducible)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="an earlier --json output of this script to compare every capture with (the gate)")
    ap.add_argument("--contact", type=Path, default=None,
                    help="write a contact sheet of re-renders here (rows: --contact-row, then this run)")
    ap.add_argument("--contact-row", action="append", default=[], metavar="LABEL=DIR[,DIR]",
                    help="a row of the contact sheet: the --out folders of an earlier run (repeatable)")
    ap.add_argument("--no-capture", action="store_true", help="only assemble --contact from --contact-row")
    ap.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                    help="merge earlier --json outputs of the same settings (e.g. two processes of five photos each) "
                         "into one result, compared with --baseline; captures nothing")
    ap.add_argument("--remeasure", type=Path, default=None, metavar="ROOT",
                    help="with --merge: recompute the leakage measures from the captures' saved maps (relative "
                         "capture folders are under ROOT)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:  # checked before any capture
        extra_rows = [contact_row(r) for r in args.contact_row]
        if args.contact is not None and not args.contact.parent.is_dir():
            raise ValueError(f"--contact {args.contact}: folder {args.contact.parent} does not exist; create it first")
        if args.lattice_roll:
            cond = [c.strip() for c in args.classes.split(",") if c.strip() in CLASS_TABLE
                    and CLASS_TABLE[c.strip()].conditional]
            if cond:
                raise ValueError(f"--lattice-roll {args.lattice_roll}: {cond[0]} is conditional (its layout "
                                 f"follows the pattern); pass --classes stone or metal")
            if not 0 < args.lattice_roll < args.size:
                raise ValueError(f"--lattice-roll {args.lattice_roll}: pass a shift in 1..{args.size - 1} pixels "
                                 f"(--size {args.size})")
        if args.remeasure is not None and not args.merge:
            raise ValueError(f"--remeasure {args.remeasure}: it re-measures merged results; pass --merge JSON too")
        if args.no_capture and (args.contact is None or not extra_rows):
            raise ValueError("--no-capture only builds a contact sheet: pass --contact FILE and --contact-row")
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    baseline = None
    if args.baseline is not None:  # read before any capture: a bad file fails in a second, not after an hour
        try:
            baseline = read_result(args.baseline, "--baseline")
        except ValueError as exc:
            print(exc, file=sys.stderr)
            return 2
    if args.merge:
        try:
            result = merge_results([read_result(f, "--merge") for f in args.merge])
            if args.remeasure is not None:
                remeasure(result, args.remeasure)
        except ValueError as exc:
            print(exc, file=sys.stderr)
            return 2
        if baseline is not None:
            compare_to_baseline(result, baseline)
            result["baseline"] = str(args.baseline)
        print(json.dumps(result, indent=1))
        return 0
    torch.set_num_threads(args.threads)

    man_path = args.photos / "manifest.json"
    if not man_path.is_file():
        print(f"photos not found at {args.photos}; nothing to capture", file=sys.stderr)
        return 0
    from tilegen_mi.capture import CaptureOptions, capture, load_inputs
    from tilegen_mi.nets import load_model
    from tilegen_mi.capture.report import write_outputs
    from tilegen_mi.sheets import labelled_row
    from tilegen_mi.maps.color import tonemap
    from tilegen_mi.maps.resample import resize
    from tilegen_mi.render import render_tiled
    from tilegen_mi.capture.target import leakage_measures
    from tilegen_mi.capture.validate import contrast_kept, pattern_contrast
    from tilegen_mi.tiling import boundary_band, seam_ratio

    manifest = json.loads(man_path.read_text())
    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    todo, skipped, per_class = [], [], {}
    for i, e in enumerate(manifest["photos"]):
        if e["class"] not in classes:
            continue
        if args.max_per_class is not None and per_class.get(e["class"], 0) >= args.max_per_class:
            continue
        if args.only and Path(e["photo"]).stem not in args.only.split(","):
            continue
        pat = pick_pattern(e, manifest, i) if e["class"] in ("tile", "leather") else None
        if e["class"] in ("tile", "leather") and pat is None:
            skipped.append({"photo": e["photo"], "reason": "no pattern for a conditional class"})
            continue
        per_class[e["class"]] = per_class.get(e["class"], 0) + 1
        todo.append((e, pat))
    if args.no_capture:
        write_contact(args.contact, todo, extra_rows)
        return 0
    gens, rows, sheets = {}, [], {}
    for e, pat in progress(todo, desc="real captures", disable=False):
        cls = e["class"]
        if cls not in gens:
            gens[cls] = load_model(cls, args.generator or args.generator_dir)[0]
            if args.lattice_roll:
                roll_maps(gens[cls], args.lattice_roll)
        name = Path(e["photo"]).stem
        photo, pattern, info = load_inputs(args.photos / e["photo"], cls,
                                           None if pat is None else args.photos / pat, size=args.size,
                                           notice=lambda m: print(m, file=sys.stderr))
        given = {k: v for k, v in (("coarse", args.coarse), ("spp", args.spp), ("region_weight", args.region_weight),
                                   ("init", args.init), ("init_candidates", args.init_candidates),
                                   ("race_steps", args.race_steps),
                                   ("seed", args.seed)) if v is not None}
        opts = CaptureOptions(steps=args.steps, size=args.size, renderer=args.renderer, progress=False,
                              refine=args.refine, threads=args.threads, **given)
        t0 = time.perf_counter()
        row = {"class": cls, "photo": e["photo"], "pattern": pat}
        try:
            res = capture(photo, cls, pattern=pattern, generator=gens[cls], options=opts)
        except Exception as exc:  # reported, the run goes on
            row.update(finished=False, error=f"{type(exc).__name__}: {exc}")
            rows.append(row)
            continue
        out = args.out / f"{cls}_{name}"
        write_outputs(res, out, inputs=info)
        m = res.material
        maps = {"albedo": m.albedo, "height": m.height, "roughness": m.roughness}
        if m.metallic is not None:
            maps["metallic"] = m.metallic
        ext = seam_scores([out / "material" / f"{k}.png" for k in maps])
        row.update(finished=bool(torch.isfinite(m.albedo).all()), seconds=round(time.perf_counter() - t0, 1),
                   style_distance=res.final["style_distance"], final=res.final, height_scale=res.height_scale,
                   light_scale=res.light_scale, seam_tool=ext,
                   seam_ratio={k: round(seam_ratio(v), 3) for k, v in maps.items()},
                   boundary_band=round(boundary_band(m.albedo), 4), camera_field=res.final.get("camera_field"),
                   periodicity_error=res.final.get("periodicity_error"),
                   tileable=bool(res.final.get("periodicity_error", 1.0) < 1e-4), folder=str(out),
                   events=res.events)
        if pattern is not None:  # the prior's gate: does the re-render keep the photo's pattern contrast?
            cp = pattern_contrast(photo, pattern[..., :args.size, :args.size])
            cr = pattern_contrast(tonemap(res.render), pattern[..., :args.size, :args.size])
            row.update(contrast_photo=round(cp["contrast"], 4), contrast_render=round(cr["contrast"], 4),
                       contrast_kept=contrast_kept(cp["contrast"], cr["contrast"]))
        row.update(leakage_measures(m.albedo, args.size))
        rows.append(row)
        if args.sheets and sheets.get(cls, 0) < args.sheet_count:
            sheets[cls] = sheets.get(cls, 0) + 1
            with torch.no_grad():
                tiled = tonemap(render_tiled(m, n=2, res=2 * args.size, spp=16, light_scale=res.light_scale))
            imgs = [tonemap(res.render), tiled, m.albedo ** (1 / 2.2), m.height, m.roughness, m.normal() * 0.5 + 0.5]
            labels = ["re-render", "2x2 tiled", "albedo", "height", "roughness", "normal"]
            if m.metallic is not None:
                imgs.insert(5, m.metallic)
                labels.insert(5, "metallic")
            path = args.sheets / f"capture_{cls}_{name}.png"
            labelled_row([resize(i, 128) for i in imgs], labels, path, cell=128,
                          title=f"{cls} / {name}: style distance {res.final['style_distance']:.4g}, "
                                f"{args.steps} steps at {args.size} px (photo not shown)")
            row["sheet"] = str(path)
    if args.contact is not None:  # this run's row: only the captures that finished now, never an older folder
        label = ", ".join(f"{Path(g.source['path']).name} ({g.source.get('kimg')} kimg)" for g in gens.values())
        write_contact(args.contact, todo, extra_rows,
                      (f"this run:\n{label}", {r["photo"]: r["folder"] for r in rows if r.get("folder")}))
    summary = summarise(rows, classes)
    d = CaptureOptions()
    result = {"settings": {"size": args.size, "steps": args.steps, "refine": args.refine, "renderer": args.renderer,
                           "coarse": d.coarse if args.coarse is None else args.coarse,
                           "spp": d.spp if args.spp is None else args.spp,
                           "region_weight": (args.region_weight if args.region_weight is not None else
                                             {c: CLASS_REGION_WEIGHT[c] for c in classes}),
                           "init": args.init or {c: CLASS_INIT[c] for c in classes},
                           "init_candidates": d.init_candidates if args.init_candidates is None else args.init_candidates,
                           "race_steps": d.race_steps if args.race_steps is None else args.race_steps,
                           "seed": d.seed if args.seed is None else args.seed, "threads": args.threads,
                           "generators": {c: g.source["path"] for c, g in gens.items()}},
              "summary": summary, "skipped": skipped, "rows": rows}
    if args.lattice_roll:
        result["settings"]["lattice_roll"] = args.lattice_roll
    if baseline is not None:
        compare_to_baseline(result, baseline)
        result["baseline"] = str(args.baseline)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for cls, s in summary.items():
            print(f"{cls:8s} {s}")
        for s in skipped:
            print(f"skipped {s['photo']}: {s['reason']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
