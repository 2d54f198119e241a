#!/usr/bin/env python
"""Realism check of the procedural training data against real flash photographs.

For every class c, ``--samples`` procedural materials are rendered with the built-in flash renderer
(the paper's co-located flash geometry, ``tonemap`` = gamma 2.2 display) and compared with every real photo
of every class k listed in ``../shared/data/photos/manifest.json`` under the Gram-matrix style distance of
:func:`tilegen_mi.features.style_distance` (the extractor capture uses, ``get_extractor()``).
The result is a 4x4 table ``D[c][k]`` = mean distance of class-c renders to class-k photos; the check
passes when every row is smallest on its diagonal (samples are closest to photos of their own class).

Photos are read from ``../shared`` (relative to the repository root) and never copied. The script exits
with status 0 when the check passes, 1 when it fails, and 0 with ``"skipped"`` when the photos are absent.

Usage::

    python scripts/realism_check.py --json                # table as JSON on stdout
    python scripts/realism_check.py --samples 16 --res 256
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from tilegen_mi.classes import CLASSES

ROOT = Path(__file__).resolve().parents[1]


def photo_root() -> Path:
    return ROOT.parent / "shared" / "data" / "photos"


def load_photos(root: Path, res: int) -> dict[str, list[tuple[str, torch.Tensor]]]:
    """Real photos per class as (name, (1, 3, res, res) display-encoded [0, 1])."""
    from tilegen_mi.maps import load_photo

    man = json.loads((root / "manifest.json").read_text())
    out: dict = {c: [] for c in CLASSES}
    seen = set()
    for e in man["photos"]:
        cls, rel = e["class"], e["photo"]
        if cls not in out or (cls, rel) in seen:
            continue
        seen.add((cls, rel))
        out[cls].append((rel, load_photo(root / rel, size=res)))
    return out


def render_samples(cls: str, n: int, res: int, seed: int) -> torch.Tensor:
    """(n, 3, res, res) display-encoded flash renderings of procedural samples of ``cls``."""
    from tilegen_mi.data.dataset import item_seed
    from tilegen_mi.data.sampling import sample_material
    from tilegen_mi.maps.color import tonemap
    from tilegen_mi.render import render_flash

    imgs = []
    for i in range(n):
        mat, _ = sample_material(cls, item_seed(seed, i), res)
        with torch.no_grad():
            imgs.append(tonemap(render_flash(mat)))
    return torch.cat(imgs)


def grams(imgs: torch.Tensor, extractor, batch: int = 4) -> torch.Tensor:
    from tilegen_mi.features import style_features

    out = []
    with torch.no_grad():
        for i in range(0, imgs.shape[0], batch):
            out.append(style_features(imgs[i:i + batch], extractor))
    return torch.cat(out)


def pairwise(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(Na, Nb) mean |Δ| between Gram vectors (the style distance of every pair)."""
    return torch.stack([(a[i:i + 1] - b).abs().mean(1) for i in range(a.shape[0])])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=12, help="procedural samples per class (default 12)")
    ap.add_argument("--res", type=int, default=256, help="render and photo resolution (default 256)")
    ap.add_argument("--seed", type=int, default=1000, help="base seed of the samples (default 1000)")
    ap.add_argument("--extractor", default="default", help="feature extractor name (default: capture's default)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--out", help="also write the JSON result to this file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    root = photo_root()
    if not (root / "manifest.json").exists():
        res = {"skipped": f"{root} not present"}
        print(json.dumps(res) if args.json else res["skipped"])
        return 0
    from tilegen_mi.features import get_extractor

    t0 = time.time()
    ext = get_extractor(args.extractor)
    photos = load_photos(root, args.res)
    pg = {c: grams(torch.cat([p for _, p in photos[c]]), ext) for c in CLASSES if photos[c]}
    ks = list(pg)
    nearest, mean_all, per_sample_acc = {}, {}, {}
    for c in CLASSES:
        sg = grams(render_samples(c, args.samples, args.res, args.seed), ext)
        row = {k: pairwise(sg, pg[k]) for k in ks}
        nearest[c] = {k: float(v.min(1).values.mean()) for k, v in row.items()}
        mean_all[c] = {k: float(v.mean()) for k, v in row.items()}
        # per sample: is its nearest photo of its own class?
        nn = torch.stack([row[k].min(1).values for k in ks], 1)
        per_sample_acc[c] = float((nn.argmin(1) == ks.index(c)).float().mean())
    # reference: the photos themselves, leave-one-out (a photo is not its own neighbour)
    photo_nearest, photo_mean = {}, {}
    for c in ks:
        photo_nearest[c], photo_mean[c] = {}, {}
        for k in ks:
            m = pairwise(pg[c], pg[k])
            if c == k:
                n = m.shape[0]
                photo_mean[c][k] = float((m.sum(1) / max(n - 1, 1)).mean())
                m = m + torch.eye(n) * 1e9
            else:
                photo_mean[c][k] = float(m.mean())
            photo_nearest[c][k] = float(m.min(1).values.mean())

    def verdict(t):
        closest = {c: min(t[c], key=t[c].get) for c in t}
        margin = {c: min(v for k, v in t[c].items() if k != c) / t[c][c] for c in t}
        return closest, margin, all(closest[c] == c for c in t)

    closest, margin, ok = verdict(nearest)
    closest_mean, margin_mean, ok_mean = verdict(mean_all)
    _, _, ok_photo = verdict(photo_nearest)
    _, _, ok_photo_mean = verdict(photo_mean)
    result = {
        "extractor": type(ext).__name__, "extractor_name": args.extractor, "res": args.res,
        "samples_per_class": args.samples, "photos_per_class": {c: len(photos[c]) for c in CLASSES},
        "table": nearest, "closest_class": closest, "margin_ratio": margin, "pass": ok,
        "per_sample_accuracy": per_sample_acc,
        "table_mean_over_photos": mean_all, "closest_class_mean_over_photos": closest_mean,
        "margin_ratio_mean_over_photos": margin_mean, "pass_mean_over_photos": ok_mean,
        "photo_reference": {"nearest": photo_nearest, "pass_nearest": ok_photo,
                            "mean_over_photos": photo_mean, "pass_mean_over_photos": ok_photo_mean},
        "seconds": round(time.time() - t0, 1),
        "note": ("table[c][k] = mean over class-c flash renders of the Gram style distance to the nearest "
                 "class-k photo; table_mean_over_photos averages over all class-k photos instead; "
                 "photo_reference applies both to the photos themselves (leave-one-out)"),
    }
    if args.out:
        from tilegen_mi.jsonio import write_json

        write_json(args.out, result)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for title, t, cl in (("nearest photo", nearest, closest), ("mean over photos", mean_all, closest_mean),
                             ("photos, nearest other photo", photo_nearest, None),
                             ("photos, mean over other photos", photo_mean, None)):
            print(f"-- {title}")
            print("renders \\ photos " + " ".join(f"{k:>9}" for k in ks))
            for c in t:
                tail = f"   closest: {cl[c]}" if cl else ""
                print(f"{c:>16} " + " ".join(f"{t[c][k]:9.4f}" for k in ks) + tail)
        print("per-sample accuracy (nearest photo of own class):", per_sample_acc)
        print("PASS" if ok else "FAIL", f"(nearest-photo criterion; mean-over-photos: "
              f"{'pass' if ok_mean else 'fail'}; {result['seconds']} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
