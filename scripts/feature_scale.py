#!/usr/bin/env python
"""Feature sizes in pixels: real flash photos at the capture resolution vs procedural training data.

A generator only knows the feature sizes it was trained on. This measures them on both sides so that the
training data can be drawn at the scale a capture sees:

* tile: brick height and width (median vertical / horizontal run length of brick pixels in the binary
  pattern; runs touching the image border are dropped for photos);
* every class: the *grain size*, the lag (px) at which the radially averaged autocorrelation of the
  high-passed luminance falls to 1/2 (photos: luminance of the photo; data: luminance of a flash render);
  and the *structure size*, the median wavelength (px) of the luminance power spectrum between 2 and 64 px
  (the same pixel band for photos and data, so flash shading at larger scales does not count).

Photos are centre-cropped and resized to ``--photo-res`` (the capture default, 256); procedural samples are
drawn at ``--data-res`` with the given ``--feature-scale`` values.

Usage::

    python scripts/feature_scale.py --json
    python scripts/feature_scale.py --data-res 128 --feature-scale 1 2 3 --json
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch
import torch.nn.functional as F

from tilegen_mi.classes import CLASSES
from tilegen_mi.maps import load_pattern, load_photo
from tilegen_mi.maps.color import luminance
from tilegen_mi.render import render_flash

PHOTOS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "photos"


def run_lengths(mask: torch.Tensor, periodic: bool) -> tuple[list[int], list[int]]:
    """Vertical and horizontal run lengths of ``mask`` (H, W) bool (brick pixels)."""
    out = []
    for m in (mask.T, mask):  # columns -> vertical runs, rows -> horizontal runs
        runs = []
        for line in m:
            v = line.to(torch.int8).tolist()
            n = len(v)
            if periodic and 0 in v:
                k = v.index(0)
                v = v[k:] + v[:k]  # start at a gap, so wrapped runs are whole
            i = 0
            while i < n:
                if v[i]:
                    j = i
                    while j < n and v[j]:
                        j += 1
                    if periodic or (i > 0 and j < n):
                        runs.append(j - i)
                    i = j
                else:
                    i += 1
        out.append(runs)
    return out[0], out[1]


def brick_size(pattern: torch.Tensor, periodic: bool) -> dict:
    """Median brick height/width in px of a (1, 1, H, W) pattern (1 = brick)."""
    mask = pattern[0, 0] > 0.5
    v, h = run_lengths(mask, periodic)
    v = [r for r in v if r >= 2]
    h = [r for r in h if r >= 2]
    return {"brick_h": statistics.median(v) if v else None, "brick_w": statistics.median(h) if h else None}


def _blur(x: torch.Tensor, s: float) -> torch.Tensor:
    r = max(1, int(3 * s))
    t = torch.arange(-r, r + 1, dtype=x.dtype)
    k = torch.exp(-t ** 2 / (2 * s * s))
    k = (k / k.sum())
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="reflect"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="reflect"), k.view(1, 1, -1, 1))


def correlation_length(x: torch.Tensor, level: float) -> float:
    """Lag (px) where the radially averaged autocorrelation of (1, 1, H, W) ``x`` falls to ``level``."""
    x = x - x.mean()
    f = torch.fft.rfft2(x[0, 0])
    ac = torch.fft.irfft2(f * f.conj(), s=x.shape[-2:])
    ac = ac / ac[0, 0].clamp_min(1e-12)
    h, w = ac.shape
    yy = torch.minimum(torch.arange(h), h - torch.arange(h))[:, None].float()
    xx = torch.minimum(torch.arange(w), w - torch.arange(w))[None, :].float()
    r = torch.sqrt(yy ** 2 + xx ** 2).round().long()
    prof = torch.zeros(int(r.max()) + 1).index_add_(0, r.flatten(), ac.flatten())
    cnt = torch.zeros_like(prof).index_add_(0, r.flatten(), torch.ones(r.numel()))
    prof = prof / cnt.clamp_min(1)
    for k in range(1, min(h, w) // 2):
        if prof[k] <= level:
            a, b = float(prof[k - 1]), float(prof[k])
            return round(k - 1 + (a - level) / max(a - b, 1e-9), 2)
    return float(min(h, w) // 2)


def median_wavelength(lum: torch.Tensor, lo: float = 2.0, hi: float = 64.0) -> float:
    """Median wavelength (px) of the luminance power spectrum between ``lo`` and ``hi`` px: half the
    (Hann-windowed, mean-free) power lies at longer, half at shorter wavelengths within that band."""
    x = lum[0, 0] - lum.mean()
    h, w = x.shape
    win = torch.hann_window(h, periodic=False)[:, None] * torch.hann_window(w, periodic=False)[None, :]
    p = torch.fft.rfft2(x * win).abs().square()
    fy = torch.fft.fftfreq(h)[:, None]
    fx = torch.fft.rfftfreq(w)[None, :]
    f = torch.sqrt(fy ** 2 + fx ** 2)
    band = (f >= 1.0 / hi) & (f <= 1.0 / lo)
    fv, pv = f[band], p[band]
    order = torch.argsort(fv)
    cum = torch.cumsum(pv[order], 0)
    k = int(torch.searchsorted(cum, cum[-1] * 0.5))
    return round(1.0 / float(fv[order][min(k, len(fv) - 1)]), 2)


def texture_sizes(lum: torch.Tensor) -> dict:
    """Grain (high-pass correlation length at 1/2) and structure (median wavelength in 2-64 px) in px."""
    hp = lum - _blur(lum, 2.0)
    return {"grain_px": correlation_length(hp, 0.5), "structure_px": median_wavelength(lum)}


def measure_photos(res: int) -> dict:
    man = json.loads((PHOTOS / "manifest.json").read_text())
    out = {}
    for e in man["photos"]:
        cls = e["class"]
        photo = load_photo(PHOTOS / e["photo"], size=res)
        rec = {"name": Path(e["photo"]).stem, **texture_sizes(luminance(photo))}
        if cls == "tile" and e.get("patterns"):
            rec.update(brick_size(load_pattern(PHOTOS / e["patterns"][0], size=res, resample="area"), False))
        out.setdefault(cls, []).append(rec)
    return out


def measure_data(cls: str, res: int, scale: float, count: int) -> list:
    from tilegen_mi.data import sample_material

    recs = []
    for seed in range(count):
        kw = {"feature_scale": scale} if scale != 1.0 else {}
        mat, pat = sample_material(cls, 10_000 + seed, res=res, **kw)
        rec = texture_sizes(luminance(render_flash(mat)))
        if cls == "tile" and pat is not None:
            rec.update(brick_size(pat, True))
        recs.append(rec)
    return recs


def summarise(recs: list) -> dict:
    keys = [k for k in recs[0] if k != "name"]
    s = {}
    for k in keys:
        vals = [r[k] for r in recs if r.get(k) is not None]
        if vals:
            s[k] = {"median": round(statistics.median(vals), 2), "min": round(min(vals), 2),
                    "max": round(max(vals), 2)}
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo-res", type=int, default=256)
    ap.add_argument("--data-res", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--feature-scale", type=float, nargs="+", default=[1.0])
    ap.add_argument("--count", type=int, default=12, help="procedural samples per class and setting")
    ap.add_argument("--classes", nargs="+", default=list(CLASSES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    result = {"photo_res": args.photo_res, "photos": {}, "data": {}}
    if (PHOTOS / "manifest.json").is_file():
        ph = measure_photos(args.photo_res)
        result["photos"] = {c: {"summary": summarise(v), "per_photo": v} for c, v in ph.items()
                            if c in args.classes}
    else:
        result["photos_missing"] = str(PHOTOS)
    for cls in args.classes:
        for res in args.data_res:
            for sc in args.feature_scale:
                result["data"][f"{cls}@{res}x{sc:g}"] = summarise(measure_data(cls, res, sc, args.count))
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for c, v in result["photos"].items():
            print(c, "photos", v["summary"])
        for k, v in result["data"].items():
            print(k, v)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
