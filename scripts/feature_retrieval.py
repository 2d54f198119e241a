#!/usr/bin/env python
"""Photo-half retrieval: does the style distance recognise the other half of the same photo?

Every photo of ``../shared/data/photos`` (manifest order) is resized to ``--res`` and split into two
non-overlapping halves (left/right, and separately top/bottom). For each half, all other halves of all
photos are ranked by :func:`tilegen_mi.features.style_distance`; a hit is when the nearest one is
the other half of the same photo. Reports top-1 retrieval per extractor and split, plus the time of one
style-loss forward+backward at 256^2 (ratios measured in this run).

Usage::

    python scripts/feature_retrieval.py --json                 # all weight-free extractors
    python scripts/feature_retrieval.py --extractors filterbank --res 128
    python scripts/feature_retrieval.py --vgg-weights vgg19.pth  # adds the pretrained VGG19

Exits 0 with a notice when the photos are absent.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from tilegen_mi import features as feat
from tilegen_mi.maps.resample import center_crop, resize
from tilegen_mi.progress import progress

ROOT = Path(__file__).resolve().parents[1]

PHOTOS = ROOT.parent / "shared" / "data" / "photos"
#: Photos that show the same physical sample (visibly the same wall or sheet, shot twice). The strict
#: figure counts a neighbour from these as a miss; ``top1_same_sample`` also accepts it.
SAME_SAMPLE = (("tile/bricks10.png", "tile/bricks11.png", "tile/bricks12.png"),
               ("tile/bricks5.png", "tile/bricks7.png"),
               ("metal/IMG_4105.png", "metal/IMG_4106.png"),
               ("stone/concrete_1.jpg", "stone/concrete_2.jpg"))


def read_photo(path: Path, res: int) -> torch.Tensor:
    """(1, 3, res, res) display-encoded [0, 1] (centre square, antialiased resize)."""
    from PIL import Image

    with Image.open(path) as im:
        a = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    t = center_crop(torch.from_numpy(a).permute(2, 0, 1)[None])
    return resize(t, res, "bilinear").clamp(0, 1)


def halves(img: torch.Tensor, split: str) -> tuple[torch.Tensor, torch.Tensor]:
    h, w = img.shape[-2:]
    if split == "lr":
        return img[..., :, : w // 2], img[..., :, w // 2:]
    return img[..., : h // 2, :], img[..., h // 2:, :]


def retrieval(grams: torch.Tensor, group: list[int] | None = None) -> tuple[float, list[int], float]:
    """grams: (2N, D) with rows 2i, 2i+1 the halves of photo i; group[i]: sample id of photo i.

    Returns (strict top-1 rate, indices of strict misses, top-1 rate accepting the same sample).
    """
    n2 = grams.shape[0]
    d = torch.zeros(n2, n2)
    for i in range(n2):
        d[i] = (grams - grams[i]).abs().mean(1)
    d.fill_diagonal_(float("inf"))
    nn_idx = d.argmin(1)
    sib = torch.arange(n2) ^ 1
    hit = nn_idx == sib
    if group is None:
        group = list(range(n2 // 2))
    g = torch.tensor(group)
    same = g[nn_idx // 2] == g[torch.arange(n2) // 2]
    return float(hit.float().mean()), [int(i) for i in torch.nonzero(~hit).flatten()], float(same.float().mean())


def time_step(ex, res: int = 256, reps: int = 3) -> float:
    """Seconds of one style-loss forward + backward at res^2 against a precomputed target (best of
    ``reps`` after one untimed warm-up step)."""
    x = torch.rand(1, 3, res, res, requires_grad=True)
    with torch.no_grad():
        tg = feat.style_features(torch.rand(1, 3, res, res), ex)
    feat.style_distance_to(x, tg, ex).sum().backward()  # warm-up: allocations, kernel selection
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        feat.style_distance_to(x, tg, ex).sum().backward()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, default=PHOTOS, help="photo folder with manifest.json")
    ap.add_argument("--res", type=int, default=256, help="photo resolution before splitting (default 256)")
    ap.add_argument("--extractors", default="filterbank,filterbank-v1,random-multiscale,vgg19-random",
                    help="comma-separated extractor names")
    ap.add_argument("--vgg-weights", default=None, help="torchvision VGG19 weights: also evaluate 'vgg19'")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    man = args.photos / "manifest.json"
    if not man.exists():
        print(f"photos not found at {args.photos}; nothing to measure", file=sys.stderr)
        return 0
    entries = json.loads(man.read_text())["photos"]
    imgs = [read_photo(args.photos / e["photo"], args.res) for e in entries]
    names = [e["photo"] for e in entries]
    gid = {n: k for k, grp in enumerate(SAME_SAMPLE) for n in grp}
    group = [gid.get(n, len(SAME_SAMPLE) + i) for i, n in enumerate(names)]
    exs = [s.strip() for s in args.extractors.split(",") if s.strip()]
    if args.vgg_weights:
        exs.append("vgg19")
    result = {"photos": len(imgs), "res": args.res, "halves": 2 * len(imgs), "same_sample_groups": SAME_SAMPLE,
              "extractors": {}}
    for name in exs:
        ex = feat.get_extractor(name, weights=args.vgg_weights if name == "vgg19" else None)
        row = {}
        for split in ("lr", "tb"):
            g = []
            with torch.no_grad():
                for img in progress(imgs, desc=f"{name} {split}"):
                    a, b = halves(img, split)
                    g += [feat.style_features(a, ex)[0], feat.style_features(b, ex)[0]]
            rate, miss, rate_same = retrieval(torch.stack(g), group)
            row[f"top1_{split}"] = round(rate, 4)
            row[f"top1_same_sample_{split}"] = round(rate_same, 4)
            row[f"misses_{split}"] = sorted({names[i // 2] for i in miss})
        row["top1_mean"] = round((row["top1_lr"] + row["top1_tb"]) / 2, 4)
        row["top1_same_sample_mean"] = round((row["top1_same_sample_lr"] + row["top1_same_sample_tb"]) / 2, 4)
        row["step_s_256"] = round(time_step(ex), 3)
        result["extractors"][name] = row
        if not args.json:
            print(f"{name:18s} top1 lr {row['top1_lr']:.3f} tb {row['top1_tb']:.3f} "
                  f"(same sample {row['top1_same_sample_mean']:.3f})  "
                  f"loss fwd+bwd @256 {row['step_s_256']:.2f}s  misses {row['misses_lr']}")
    base = min(r["step_s_256"] for r in result["extractors"].values())
    for r in result["extractors"].values():
        r["step_time_ratio"] = round(r["step_s_256"] / base, 2)
    ok = [n for n, r in result["extractors"].items() if r["top1_mean"] >= 0.9]
    # best retrieval; ties (within one photo half) broken by speed
    best = sorted(result["extractors"].items(), key=lambda kv: (-round(kv[1]["top1_mean"] * result["halves"]),
                                                                kv[1]["step_s_256"]))[0][0]
    result["best"] = best
    result["meets_90pct"] = ok
    result["current_default"] = feat.DEFAULT_EXTRACTOR
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"best: {best}; default in package: {feat.DEFAULT_EXTRACTOR}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
