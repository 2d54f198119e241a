#!/usr/bin/env python
"""Evaluate trained tileable generators (shipped models by default).

Metrics (per class; all maps in [0, 1], generator at its training resolution unless stated):

* ``pattern_iou`` (tile): IoU between the thresholded generated height (Otsu threshold per map, no pattern
  knowledge) and the brick-face mask (pattern > 0.5), on held-out procedural patterns (data seeds disjoint
  from training: ``item_seed(10**6 + i)``); ``iou_face`` is brick faces, ``iou_mean`` the mean over faces
  and grout. The same on the real tile patterns in ``../shared/data/photos/patterns/tile`` (skipped when
  absent), resized so bricks have training-like pixel sizes.
* ``crease_corr`` (leather): Pearson correlation of generated height with the crease pattern, next to the
  same correlation measured on the procedural training data (the reference value).
* ``l_shift``: mean |roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r))| over random integer shifts r
  (not restricted to multiples of the stride), noise shifted consistently, for the generator as shipped
  (phase-aligned: exact by construction, float rounding only) and, as ``l_shift_network_only``, for its
  network without phase alignment (what the shift loss alone achieves; low-resolution noise shifted
  bilinearly). ``l_shift_stride_maxabs`` is the max error at multiples of the total stride (architecturally 0).
* ``diversity``: mean pairwise L1 between maps generated from different z with the pattern fixed
  (unconditional: different z and noise), also per map; ``diversity_data`` is the procedural data's mean
  pairwise L1 across different materials (patterns differ there, so it is an upper reference).
* ``kid_*``: kernel inception distance (unbiased MMD² with the cubic polynomial kernel) between generated
  and procedural samples, on two documented feature sets:
    - ``filterbank``: ``tilegen_mi.features.get_extractor('filterbank')`` applied to the flash
      render and to each map shown as a display image; every feature map is pooled to its spatial mean and
      standard deviation;
    - ``mapstats``: per-channel mean, std, 5/50/95 % quantiles, mean gradient magnitude and a 6-bin radial
      power spectrum of every map.
  Features are standardised with the reference set's mean and std (std floored at 5 % of the median
  std so that near-constant features cannot dominate) and clipped to +-10, so that a single feature far
  outside the data's range (e.g. contrast-normalised filter energies of an almost black image) cannot
  dominate the cubic kernel. ``kid_*_floor`` is procedural vs
  procedural (two disjoint seed sets): the value a perfect generator would reach at this sample size.
* ``kinds`` (classes whose procedural items have a kind: stone, metal): each sample's kind is that of its
  nearest reference item in the standardised features of both sets; the samples' shares per kind next to
  the data's, their total variation, and the same for the floor set (:func:`kind_coverage`); and per kind the
  recall, the share of the kind's reference items that the samples reach (improved recall, k = 3), next to
  the floor set's. A prior that drops or over-draws a kind shows here even when its KID is low.
* ``repetition`` (unconditional; with ``--kid-only`` only under ``--repetition``): how much 4x-size samples
  repeat their training-size layout (:func:`tilegen_mi.tiling.period_correlation` of 8x8-block means at a
  shift of one training size: 0 none, 1 exact), next to held-out procedural items of that size; the learned
  constant is tiled, so only the spatial latent field varies the layout.
* ``leakage`` (unconditional; only under ``--leakage``): the placement-averaged highlight leakage
  (:func:`tilegen_mi.capture.target.placement_leakage`) of samples at the capture size (256²), next to held-out
  procedural items of that size at the same feature scale (:func:`leakage_levels`): how much a material with
  nothing of the flash in it correlates with the flash falloff through its own large-scale variation, the
  level that the capture gate's leakage item compares.
* ``real_contrast`` (tile; with ``--kid-only`` only under ``--real-contrast``): for each real tile photo with
  a pattern, the fraction of 16 random draws with that pattern at 256² whose flash render keeps the photo's
  brick/grout contrast as gate item (2) counts it (:func:`real_contrast_coverage`); a capture starts from
  one of the prior's draws.
* ``big`` (tile): a 1024² material from a 16x16-tiled held-out pattern, with a seam check: the mean
  |difference| across the wrap-around seam and across every 64-px internal boundary divided by the mean
  interior neighbour difference, next to the same ratios of the procedural material drawn for that
  pattern (``data_*``: procedural layouts put grout on the tile border, so the layout itself raises the
  ratio); ``seam_excess`` = generated / data ratio (<= 1: no seam beyond what the layout implies); plus
  the exact-periodicity error of a 2x2-tiled output (0 = exactly periodic).

Usage::

    python scripts/eval_generator.py --json                 # all shipped models
    python scripts/eval_generator.py --class tile --json
    python scripts/eval_generator.py --class stone --model runs/stone --sheet docs/samples_stone.png
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from tilegen_mi.data import item_seed, sample_material
from tilegen_mi.errors import InputError
from tilegen_mi.maps.color import tonemap
from tilegen_mi.tiling import block_seam_ratios, period_correlation
from tilegen_mi.nets import load_generator

ROOT = Path(__file__).resolve().parents[1]

HELD_OUT = 10 ** 6
CLIP = 10.0  # standardised features are clipped to +-CLIP before KID
SHARED_PATTERNS = ROOT.parent / "shared" / "data" / "photos" / "patterns"


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def gen_maps(G, z_seed: int, pattern=None, size=None, noise_seed=None):
    g = torch.Generator().manual_seed(z_seed)
    z = torch.randn(1 if pattern is None else pattern.shape[0], G.z_dim, generator=g)
    b = z.shape[0]
    size = size or (tuple(pattern.shape[-2:]) if pattern is not None else G.cfg.res)
    gn = torch.Generator().manual_seed(noise_seed if noise_seed is not None else z_seed + 7)
    noise = [torch.randn(b, *s, generator=gn) for s in G.noise_shapes(size)]
    with torch.no_grad():
        return G(z, pattern, noise=noise, size=size), z, noise


@contextlib.contextmanager
def phase_alignment(G, on: bool):
    """Temporarily switch a conditional generator's phase alignment (to measure the network alone)."""
    old = G.cfg.phase_align
    G.cfg.phase_align = on
    try:
        yield G
    finally:
        G.cfg.phase_align = old


def shift_errors(G, pats: torch.Tensor, seed: int) -> dict:
    """L_shift = mean |roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r))| over random integer shifts r
    (one per pattern), and the max abs error at random multiples of the total stride."""
    res = pats.shape[-1]
    g = torch.Generator().manual_seed(seed + 99)
    errs, errs_s = [], []
    s = G.cfg.total_stride
    for i in range(pats.shape[0]):
        p = pats[i:i + 1]
        x, z, noise = gen_maps(G, 1000 + i, p)
        dy, dx = (int(v) for v in torch.randint(1, res, (2,), generator=g))
        with torch.no_grad():
            y = G(z, torch.roll(p, (dy, dx), (2, 3)), noise=G.shift_noise(noise, dy, dx, res))
        errs.append(float((torch.roll(x, (dy, dx), (2, 3)) - y).abs().mean()))
        ky, kx = s * int(torch.randint(1, res // s, (1,), generator=g)), s * int(
            torch.randint(0, res // s, (1,), generator=g))
        with torch.no_grad():
            y = G(z, torch.roll(p, (ky, kx), (2, 3)), noise=G.shift_noise(noise, ky, kx, res))
        errs_s.append(float((torch.roll(x, (ky, kx), (2, 3)) - y).abs().max()))
    return {"l_shift": float(f"{sum(errs) / len(errs):.3g}"), "l_shift_max": float(f"{max(errs):.3g}"),
            "l_shift_stride_maxabs": float(f"{max(errs_s):.3g}")}


def real_contrast_coverage(G, n_z: int = 16, size: int = 256) -> dict:
    """How often the tile prior draws each real photo's brick/grout contrast by itself.

    For every tile photo of ``../shared/data/photos/manifest.json`` with a pattern (its first), ``n_z`` random
    latents are generated with that pattern at ``size`` px, rendered under the flash (built-in renderer) and
    checked like gate item (2): the mean luminance inside / outside the pattern (aligned by the strongest
    |correlation|) on the same side of 1 as the photo's and within x1.5 (:func:`contrast_kept`). A capture
    starts from one of the prior's draws, so a prior that rarely draws the photo's layout the right way round
    (light bricks in dark grout where the photo has dark bricks in light mortar) leaves the capture little to
    start from. ``coverage`` is the mean kept fraction over the photos, ``below_one`` the fraction of all
    draws with bricks darker than grout. Returns ``{"skipped": reason}`` without the photos."""
    from tilegen_mi.capture.validate import contrast_kept, pattern_contrast
    from tilegen_mi.maps.images import load_pattern, load_photo
    from tilegen_mi.render.builtin import render_flash

    photos = ROOT.parent / "shared" / "data" / "photos"
    if not (photos / "manifest.json").is_file():
        return {"skipped": "../shared/data/photos absent"}
    entries = [e for e in json.loads((photos / "manifest.json").read_text())["photos"]
               if e["class"] == "tile" and e.get("patterns")]
    per_photo, draws = {}, []
    for e in entries:
        photo = load_photo(photos / e["photo"], size=size)
        pat = (load_pattern(photos / e["patterns"][0], size=size) > 0.5).float()
        cp = pattern_contrast(photo, pat)["contrast"]
        cs = [pattern_contrast(tonemap(render_flash(G.to_material(gen_maps(G, 7000 + j, pat)[0]))), pat)["contrast"]
              for j in range(n_z)]
        draws += cs
        per_photo[Path(e["photo"]).stem] = {"photo": round(cp, 3), "kept": sum(contrast_kept(cp, c) for c in cs) / n_z}
    return {"coverage": round(sum(v["kept"] for v in per_photo.values()) / len(per_photo), 4),
            "below_one": round(sum(c < 1 for c in draws) / len(draws), 4), "photos": len(per_photo), "n_z": n_z,
            "size": size, "per_photo": per_photo}


def heldout_items(cls: str, res: int, n: int, base: int = HELD_OUT, feature_scale: float = 1.0):
    """n held-out procedural items: maps (n, C, R, R), pattern (n, 1, R, R) or None, and the list of their
    procedural kinds (``None`` entries for classes without kinds); no augmentation.
    ``feature_scale`` as in :func:`tilegen_mi.data.sample_material` (no per-item jitter)."""
    maps, pats, kinds = [], [], []
    for i in range(n):
        m, p = sample_material(cls, item_seed(base, i), res=res, feature_scale=feature_scale)
        maps.append(m.stack_channels())
        kinds.append(m.meta.get("kind"))
        if p is not None:
            pats.append(p.float())
    return torch.cat(maps), (torch.cat(pats) if pats else None), kinds


def kind_coverage(fg: torch.Tensor, fr: torch.Tensor, ff: torch.Tensor, ref_kinds: list, floor_kinds: list,
                  k: int = 3) -> dict:
    """How often the samples fall into each procedural kind, next to the data's shares.

    Every sample is given the kind of its nearest reference item (Euclidean, standardised features). The
    same 1-NN rule applied to the floor set (whose true kinds are known) gives its accuracy and the total
    variation a perfect generator would reach with this rule (``total_variation_floor``);
    ``total_variation`` = ½ Σ |share of samples − share of data| over kinds (0 = every kind in proportion,
    1 = only kinds the data never draws).

    ``recall`` per kind: the share of that kind's reference items inside the samples' manifold, the union of
    balls around every sample with the radius of its ``k``-th nearest other sample (the improved recall of
    Kynkäänniemi et al. 2019, taken per kind): a kind the samples do not reach scores near 0 however the
    nearest-item rule shares them out. ``recall_floor``: the same with the floor set in place of the samples,
    what a generator drawing like the data reaches at this sample size."""
    names = sorted(set(ref_kinds))
    nn = lambda x: [ref_kinds[i] for i in torch.cdist(x, fr).argmin(1).tolist()]
    share = lambda ks: {k: round(ks.count(k) / len(ks), 4) for k in names}
    data, gen_k, floor_k = share(ref_kinds), nn(fg), nn(ff)
    tv = lambda ks: round(0.5 * sum(abs(share(ks)[k] - data[k]) for k in names), 4)
    return {"data": data, "samples": share(gen_k), "total_variation": tv(gen_k),
            "total_variation_floor": tv(floor_k),
            "nn_accuracy_floor": round(sum(a == b for a, b in zip(floor_k, floor_kinds)) / len(floor_k), 4),
            "recall": recall_per_kind(fg, fr, ref_kinds, k), "recall_floor": recall_per_kind(ff, fr, ref_kinds, k),
            "recall_k": k}


def recall_per_kind(fs: torch.Tensor, fr: torch.Tensor, ref_kinds: list, k: int = 3) -> dict:
    """Per kind, the share of reference items ``fr`` (N, D) inside the manifold of ``fs`` (M, D): within the
    distance from some item of ``fs`` to its ``k``-th nearest other item of ``fs`` (see :func:`kind_coverage`)."""
    if fs.shape[0] <= k:
        raise ValueError(f"recall needs more than k={k} samples, got {fs.shape[0]}")
    radius = torch.cdist(fs, fs).kthvalue(k + 1, dim=1).values  # the 1st value is the item itself (0)
    inside = (torch.cdist(fr, fs) <= radius[None]).any(1).tolist()
    names = sorted(set(ref_kinds))
    return {n: round(sum(i for i, kk in zip(inside, ref_kinds) if kk == n) / ref_kinds.count(n), 4) for n in names}


def otsu(x: torch.Tensor, bins: int = 64) -> float:
    """Otsu threshold of a tensor's values."""
    v = x.flatten()
    lo, hi = float(v.min()), float(v.max())
    if hi - lo < 1e-8:
        return lo
    hist = torch.histc(v, bins=bins, min=lo, max=hi)
    p = hist / hist.sum()
    centers = torch.linspace(lo, hi, bins + 1)[:-1] + (hi - lo) / bins / 2
    w0 = torch.cumsum(p, 0)
    mu = torch.cumsum(p * centers, 0)
    mt = mu[-1]
    w1 = 1 - w0
    between = (mt * w0 - mu) ** 2 / (w0 * w1).clamp_min(1e-12)
    return float(centers[int(torch.argmax(between))] + (hi - lo) / bins / 2)


def iou_scores(height: torch.Tensor, pattern: torch.Tensor) -> dict:
    """Per-item IoU of Otsu-thresholded height vs pattern>0.5 (faces) and of the complements (grout)."""
    faces, grout = [], []
    for h, p in zip(height, pattern):
        pred = h > otsu(h)
        gt = p > 0.5
        inter = (pred & gt).sum().item()
        union = (pred | gt).sum().item()
        faces.append(inter / max(union, 1))
        inter = (~pred & ~gt).sum().item()
        union = (~pred | ~gt).sum().item()
        grout.append(inter / max(union, 1))
    f, g = sum(faces) / len(faces), sum(grout) / len(grout)
    return {"iou_face": round(f, 4), "iou_grout": round(g, 4), "iou_mean": round((f + g) / 2, 4)}


def pearson(a: torch.Tensor, b: torch.Tensor) -> float:
    a = a.flatten() - a.mean()
    b = b.flatten() - b.mean()
    return float((a * b).sum() / (a.norm() * b.norm()).clamp_min(1e-12))


def mean_pairwise_l1(x: torch.Tensor) -> float:
    vals = [float((x[i] - x[j]).abs().mean()) for i, j in itertools.combinations(range(x.shape[0]), 2)]
    return sum(vals) / max(len(vals), 1)


def kid(fx: torch.Tensor, fy: torch.Tensor) -> float:
    """Unbiased MMD² with k(a, b) = (a·b / d + 1)³ (the KID kernel)."""
    d = fx.shape[1]
    k = lambda a, b: (a @ b.T / d + 1) ** 3
    m, n = fx.shape[0], fy.shape[0]
    kxx, kyy, kxy = k(fx, fx), k(fy, fy), k(fx, fy)
    sxx = (kxx.sum() - kxx.diagonal().sum()) / (m * (m - 1))
    syy = (kyy.sum() - kyy.diagonal().sum()) / (n * (n - 1))
    return float(sxx + syy - 2 * kxy.mean())


def layout_repetition(G, cls: str, res: int, fs: float, n: int = 16, seed: int = 0, factor: int = 4) -> dict:
    """Unconditional models: :func:`period_correlation` of ``factor * res`` square samples at a shift of the
    training size (the learned constant is tiled, so only the spatial latent field keeps their layout from
    repeating), next to held-out procedural items of that size at the same feature scale."""
    size, period = factor * res, G.cfg.res
    gen = torch.cat([gen_maps(G, seed * 100000 + 50000 + i, size=size)[0] for i in range(n)])
    data = heldout_items(cls, size, n, HELD_OUT, fs)[0]
    return {"size": size, "period": period, "n": n, "samples": round(float(period_correlation(gen, period)), 4),
            "data": round(float(period_correlation(data, period)), 4)}


def leakage_levels(G, cls: str, fs: float, n: int = 48, seed: int = 0) -> dict:
    """Unconditional models: mean and median placement-averaged leakage of ``n`` albedos of the capture size
    (samples, then held-out procedural items of that size at feature scale ``fs``); see ``leakage`` above."""
    from tilegen_mi.capture import CaptureOptions
    from tilegen_mi.capture.target import flash_falloff, placement_leakage
    from tilegen_mi.maps.material import Material

    size = CaptureOptions().size
    f = flash_falloff(size)

    def levels(maps):
        v = torch.tensor([placement_leakage(Material.from_channels(x[None], material_class=cls).albedo, f, step=64)
                          for x in maps])
        return {"mean": round(float(v.mean()), 4), "median": round(float(v.median()), 4)}

    gen = torch.cat([gen_maps(G, seed * 100000 + 70000 + i, size=size)[0] for i in range(n)])
    return {"size": size, "n": n, "samples": levels(gen), "data": levels(heldout_items(cls, size, n, HELD_OUT, fs)[0])}


def kid_robust(fx: torch.Tensor, fy: torch.Tensor, trim: float = 0.1, halves: int = 8, seed: int = 0) -> dict:
    """How much a KID owes to a few samples, and how noisy it is at this n.

    ``trimmed``: KID after dropping the ``trim`` share of ``fx`` with the largest MMD witness value
    (``mean k(x, X) - mean k(x, Y)``: the samples farthest from ``fy``); scored the same way for the floor
    set, a model whose full KID is far above its trimmed one owes it to outliers. ``halves_std``: standard
    deviation of the KID over ``halves`` random half-size subsets of both sets (the sampling noise at n/2).
    """
    d = fx.shape[1]
    k = lambda a, b: (a @ b.T / d + 1) ** 3
    witness = k(fx, fx).mean(1) - k(fx, fy).mean(1)
    keep = witness.argsort()[: max(2, int(round(fx.shape[0] * (1 - trim))))]
    g = torch.Generator().manual_seed(seed)
    vals = []
    for _ in range(halves):
        i = torch.randperm(fx.shape[0], generator=g)[: fx.shape[0] // 2]
        j = torch.randperm(fy.shape[0], generator=g)[: fy.shape[0] // 2]
        vals.append(kid(fx[i], fy[j]))
    return {"trimmed": round(kid(fx[keep], fy), 5), "halves_std": round(float(torch.tensor(vals).std()), 5)}


_EXTRACTOR = {}


def filterbank_features(maps: torch.Tensor, height_scale: float) -> torch.Tensor:
    """(N, D) pooled filterbank features of the flash render and of each map shown as a display image."""
    from tilegen_mi.features import get_extractor
    from tilegen_mi.maps.material import Material
    from tilegen_mi.render import render_flash

    if "fb" not in _EXTRACTOR:
        _EXTRACTOR["fb"] = get_extractor("filterbank")
    ex = _EXTRACTOR["fb"]
    out = []
    for chunk in maps.split(32):
        mat = Material.from_channels(chunk, height_scale=height_scale)
        imgs = [tonemap(render_flash(mat)), tonemap(mat.albedo)]
        imgs += [chunk[:, c:c + 1].repeat(1, 3, 1, 1) for c in range(3, chunk.shape[1])]
        vec = []
        with torch.no_grad():
            for im in imgs:
                for f in ex(im):
                    vec += [f.mean(dim=(2, 3)), f.std(dim=(2, 3))]
        out.append(torch.cat(vec, 1))
    return torch.cat(out)


def mapstats_features(maps: torch.Tensor) -> torch.Tensor:
    """(N, D) simple statistics of every map channel (moments, quantiles, gradients, radial spectrum)."""
    n, c, h, w = maps.shape
    flat = maps.reshape(n, c, -1)
    q = torch.quantile(flat, torch.tensor([0.05, 0.5, 0.95]), dim=2).permute(1, 2, 0).reshape(n, -1)
    gx = (maps - torch.roll(maps, 1, 3)).abs().mean(dim=(2, 3))
    gy = (maps - torch.roll(maps, 1, 2)).abs().mean(dim=(2, 3))
    spec = torch.fft.fft2(maps - maps.mean(dim=(2, 3), keepdim=True)).abs() ** 2
    fy = torch.fft.fftfreq(h).abs().view(-1, 1)
    fx = torch.fft.fftfreq(w).abs().view(1, -1)
    rad = torch.sqrt(fy ** 2 + fx ** 2)
    edges = torch.tensor([0.0, 1 / 32, 1 / 16, 1 / 8, 1 / 4, 0.5, 1.0])
    bins = [spec[..., (rad >= lo) & (rad < hi)].mean(-1) for lo, hi in zip(edges[:-1], edges[1:])]
    spec_f = torch.log(torch.stack(bins, -1) + 1e-8).reshape(n, -1)
    return torch.cat([flat.mean(2), flat.std(2), q, gx, gy, spec_f], 1)


def standardise(ref: torch.Tensor, *xs: torch.Tensor):
    mu, sd = ref.mean(0), ref.std(0)
    sd = sd.clamp_min(0.05 * float(sd.median()) + 1e-8)  # near-constant features must not dominate
    return [((x - mu) / sd).clamp(-CLIP, CLIP) for x in (ref,) + xs]


# ------------------------------------------------------------------------------------------------
# evaluation of one model
# ------------------------------------------------------------------------------------------------
def real_tile_patterns(res: int):
    """Real tile patterns from ../shared (or []), resized so the median brick height ~ training-like."""
    from tilegen_mi.maps.images import load_pattern

    folder = SHARED_PATTERNS / "tile"
    if not folder.is_dir():
        return []
    out = []
    for f in sorted(folder.glob("*.png")):
        p = load_pattern(f, size=2 * res)  # 512 px patterns at 2x the training res: bricks ~5-15 px tall
        out.append((f.name, (p > 0.5).float()))
    return out


def _feature_scale(cls: str, res: int, capture_scale: bool, feature_scale: float | None) -> float:
    """The held-out data's feature scale: ``feature_scale`` when given, else the class's capture scale for
    ``res`` (``capture_scale``), else 1."""
    from tilegen_mi.classes import get_class

    if feature_scale is not None:
        return float(feature_scale)
    return get_class(cls).feature_scale_at(res) if capture_scale else 1.0


def evaluate(name: str, model: str | None, n_kid: int, n_pat: int, n_z: int, big: bool, seed: int = 0,
             res: int | None = None, capture_scale: bool = False, kid_only: bool = False,
             feature_scale: float | None = None, real_contrast: bool = False, zero_noise: tuple = (),
             field_scale: float = 1.0, repetition: bool = False, leakage: bool = False) -> dict:
    """Metrics of one model. ``res``: evaluation resolution (default the model's training resolution; the
    generators are fully convolutional). ``capture_scale``: held-out data drawn at the class's capture-scale
    feature size for ``res`` (:meth:`tilegen_mi.classes.MaterialClass.feature_scale_at`), the scale that
    matches real photos at the 256 px capture resolution; otherwise at feature scale 1. ``kid_only``: only
    the KID numbers (the cheap curve a training pilot needs). ``feature_scale``: that scale instead (e.g. the
    training scale of a 128² model, 3 for tile, for 256² maps whose features keep their size in pixels:
    1.5). ``zero_noise``: indices of synthesis convs whose learned noise strengths are set to 0 first (a
    diagnostic: which layers' noise a KID owes to; the result records them). ``field_scale``: unconditional
    models, the spatial latent field multiplied by this (its projection's weights scaled, the bias kept; a
    diagnostic: how much of a KID the field's large-scale variation carries)."""
    from tilegen_mi.classes import get_class

    t0 = time.time()
    G, meta = load_generator(model or name)
    for i in zero_noise:
        if not 0 <= i < len(G.convs):
            raise SystemExit(f"--zero-noise {i}: the model has convs 0-{len(G.convs) - 1}")
        with torch.no_grad():
            G.convs[i].noise.weight.zero_()
    if repetition and G.cfg.conditional:  # refused before any work
        raise SystemExit("--repetition: the model is conditional (its layout follows the pattern)")
    if leakage and G.cfg.conditional:
        raise SystemExit("--leakage: the model is conditional (measured on captures with their pattern instead)")
    if field_scale != 1.0:
        try:
            G.scale_field(field_scale)
        except InputError as e:
            raise SystemExit(f"--field-scale: {e}") from e
    cfg = G.cfg
    cls = cfg.material_class or name
    res = int(res or cfg.res)
    fs = _feature_scale(cls, res, capture_scale, feature_scale)
    hs = float(cfg.height_scale)
    ch = {"albedo": slice(0, 3), "height": 3, "roughness": 4}
    result = {"class": cls, "model": meta.get("path"), "kimg": meta.get("kimg"), "res": res,
              "train_res": cfg.res, "feature_scale": fs, "conditional": cfg.conditional}
    if zero_noise:
        result["zero_noise"] = list(zero_noise)
    if field_scale != 1.0:
        result["field_scale"] = field_scale
    if seed:
        result["seed"] = seed

    # held-out reference data
    ref_maps, ref_pats, ref_kinds = heldout_items(cls, res, n_kid, HELD_OUT, fs)
    floor_maps, _, floor_kinds = heldout_items(cls, res, n_kid, HELD_OUT + 1, fs)

    # generated set for KID (one z per held-out pattern, or n_kid unconditional samples)
    gen = []
    for i in range(0, n_kid, 32):
        pat = ref_pats[i:i + 32] if cfg.conditional else None
        b = pat.shape[0] if pat is not None else min(32, n_kid - i)
        if pat is None:
            xs = [gen_maps(G, seed * 100000 + i + j, size=res)[0] for j in range(b)]
            gen.append(torch.cat(xs))
        else:
            gen.append(gen_maps(G, seed * 100000 + i, pat)[0])
    gen = torch.cat(gen)
    # the held-out data's own normal intensity (as the procedural training bank sets it) for the reference and
    # floor sets, the model's for its samples: every model is scored against the same reference features
    ref_hs = get_class(cls).height_scale_at(res * fs)
    result["height_scale"] = {"model": hs, "data": ref_hs}
    feats = []
    for fname, fn in (("filterbank", filterbank_features), ("mapstats", lambda m, _h: mapstats_features(m))):
        fr, fg, ff = standardise(fn(ref_maps, ref_hs), fn(gen, hs), fn(floor_maps, ref_hs))
        feats.append((fg, fr, ff))
        result[f"kid_{fname}"] = round(kid(fg, fr), 5)
        result[f"kid_{fname}_floor"] = round(kid(ff, fr), 5)
        rob, rob_floor = kid_robust(fg, fr), kid_robust(ff, fr)
        result[f"kid_{fname}_trimmed10"] = rob["trimmed"]
        result[f"kid_{fname}_floor_trimmed10"] = rob_floor["trimmed"]
        result[f"kid_{fname}_halves_std"] = rob["halves_std"]
    if None not in ref_kinds:
        result["kinds"] = kind_coverage(*(torch.cat(f, 1) for f in zip(*feats)), ref_kinds, floor_kinds)
    if repetition or (not kid_only and not cfg.conditional):
        result["repetition"] = layout_repetition(G, cls, res, fs, seed=seed)
    if leakage:
        result["leakage"] = leakage_levels(G, cls, fs, seed=seed)
    if cls == "tile" and (real_contrast or not kid_only):
        result["real_contrast"] = real_contrast_coverage(G)
    if kid_only:
        result["eval_seconds"] = round(time.time() - t0, 1)
        return result

    if cfg.conditional:
        pats = ref_pats[:n_pat]
        # pattern adherence
        if cls == "tile":
            result["pattern_iou"] = iou_scores(gen[:n_pat, 3], pats[:, 0])
            result["pattern_iou_data"] = iou_scores(ref_maps[:n_pat, 3], pats[:, 0])
            real = real_tile_patterns(res)
            if real:
                ious = []
                for k, (fname, p) in enumerate(real):
                    x = gen_maps(G, 500 + k, p)[0]
                    ious.append(iou_scores(x[:, 3], p[:, 0]))
                result["pattern_iou_real"] = {key: round(sum(d[key] for d in ious) / len(ious), 4)
                                              for key in ious[0]}
                result["pattern_iou_real"]["count"] = len(ious)
                result["pattern_iou_real"]["size"] = int(real[0][1].shape[-1])
            else:
                result["pattern_iou_real"] = "skipped (../shared patterns absent)"
        else:
            result["crease_corr"] = round(sum(pearson(gen[i, 3], pats[i, 0]) for i in range(n_pat)) / n_pat, 4)
            result["crease_corr_data"] = round(
                sum(pearson(ref_maps[i, 3], pats[i, 0]) for i in range(n_pat)) / n_pat, 4)
        # L_shift at arbitrary integer shifts and at multiples of the stride, for the generator as shipped
        # and for its network alone (phase alignment off)
        result.update(shift_errors(G, pats[:n_pat], seed))
        if G.phase_aligned:
            with phase_alignment(G, False):
                core = shift_errors(G, pats[:n_pat], seed)
            result["l_shift_network_only"] = core["l_shift"]
            result["l_shift_network_only_stride_maxabs"] = core["l_shift_stride_maxabs"]
        # diversity across z with the pattern fixed
        groups = []
        for i in range(min(n_pat, 8)):
            p = pats[i:i + 1].expand(n_z, -1, -1, -1)
            groups.append(gen_maps(G, 2000 + i, p)[0])
    else:
        groups = [gen[j:j + n_z] for j in range(0, min(len(gen), 8 * n_z), n_z)]
    sel = lambda x, v: x[:, v] if isinstance(v, slice) else x[:, v:v + 1]
    result["diversity"] = round(sum(mean_pairwise_l1(x) for x in groups) / len(groups), 5)
    result["diversity_per_map"] = {k: round(sum(mean_pairwise_l1(sel(x, v)) for x in groups) / len(groups), 5)
                                   for k, v in ch.items()}
    result["diversity_data"] = round(mean_pairwise_l1(ref_maps[:n_z * 2]), 5)

    if big and cls == "tile":
        p64 = ref_pats[:1]
        k = 1024 // res
        p = p64.repeat(1, 1, k, k)
        t1 = time.time()
        x, z, noise = gen_maps(G, 4242, p)
        tb = time.time() - t1
        sr = block_seam_ratios(x, res)
        # the same statistics of the procedural material drawn for this pattern: procedural layouts put
        # grout on the tile border, so a ratio above 1 can come from the layout itself, not from a seam
        ref = block_seam_ratios(ref_maps[:1].repeat(1, 1, k, k), res)
        sr["data_wrap_seam_ratio"] = ref["wrap_seam_ratio"]
        sr["data_block_boundary_ratio"] = ref["block_boundary_ratio"]
        sr["seam_excess"] = round(sr["wrap_seam_ratio"] / ref["wrap_seam_ratio"], 4)
        with torch.no_grad():
            x2 = G(z, p.repeat(1, 1, 2, 2), noise=[n.repeat(1, 1, 2, 2) for n in noise])
        sr["periodicity_maxabs_2x2"] = float(f"{float((x2 - x.repeat(1, 1, 2, 2)).abs().max()):.3g}")
        sr["size"] = list(x.shape[-2:])
        sr["seconds"] = round(tb, 2)
        sr["iou"] = iou_scores(x[:, 3], p[:, 0])
        result["big"] = sr
        result["_big_maps"] = x
    result["eval_seconds"] = round(time.time() - t0, 1)
    return result


def write_sheet(path: Path, name: str, model: str | None, n_rows: int = 3, n_z: int = 3, scale: int = 2,
                res: int | None = None, capture_scale: bool = False, with_data: bool = False,
                feature_scale: float | None = None):
    """docs sample sheet: rows = [pattern,] albedo, height, roughness[, metallic], flash, 2x2 tiled flash.

    ``res`` / ``capture_scale`` / ``feature_scale`` as in :func:`evaluate`; ``with_data`` puts the held-out
    procedural material of each pattern (the data at the same scale) in the row before that pattern's samples;
    unconditional models alternate one held-out item and one sample per row pair."""
    from tilegen_mi.maps.material import Material
    from tilegen_mi.sheets import SAMPLE_COLUMNS, flash_display, material_columns
    from tilegen_mi.sheets import write_sheet as write_png_sheet

    G, meta = load_generator(model or name)
    cls = G.cfg.material_class or name
    res = int(res or G.cfg.res)
    fs = _feature_scale(cls, res, capture_scale, feature_scale)
    if not G.cfg.conditional:  # as many independent samples as a conditional sheet has rows
        n_rows, n_z = n_rows * n_z, 1
    data, pats, _ = heldout_items(cls, res, n_rows, HELD_OUT + 7, fs)
    rows = []

    def row(mat, pat):
        cols = material_columns(mat, pat, SAMPLE_COLUMNS)
        cols.append(F.interpolate(flash_display(mat.tile(2)), size=(res, res), mode="area"))
        rows.append(cols)
    for r in range(n_rows):
        if with_data:
            row(Material.from_channels(data[r:r + 1], height_scale=float(G.cfg.height_scale), material_class=cls),
                None if pats is None else pats[r:r + 1])
        for j in range(n_z):
            if pats is not None:
                x = gen_maps(G, 300 + 10 * r + j, pats[r:r + 1])[0]
                pat = pats[r:r + 1]
            else:
                x = gen_maps(G, 300 + 10 * r + j, size=res)[0]
                pat = None
            row(G.to_material(x), pat)
    columns = [torch.cat(col) for col in zip(*rows)]
    return write_png_sheet(path, columns, pad=2, scale=scale, optimize=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--class", dest="classes", action="append",
                    help="class to evaluate (repeatable; default: every shipped model)")
    ap.add_argument("--model", help="generator file or run folder (with a single --class)")
    ap.add_argument("--n-kid", type=int, default=256, help="samples per set for KID (default 256)")
    ap.add_argument("--n-pat", type=int, default=32, help="held-out patterns for IoU/L_shift (default 32)")
    ap.add_argument("--n-z", type=int, default=6, help="latents per pattern for diversity (default 6)")
    ap.add_argument("--no-big", action="store_true", help="skip the 1024² tile check")
    ap.add_argument("--sheet", help="also write a sample sheet PNG here (single class)")
    ap.add_argument("--sheets", action="store_true", help="write docs/samples_<class>.png for each class")
    ap.add_argument("--save-big", help="write the 1024² tile material folder here")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--res", type=int, help="evaluation resolution (default: each model's training resolution)")
    ap.add_argument("--capture-scale", action="store_true",
                    help="held-out data at the class's capture-scale feature size for --res (default scale 1)")
    ap.add_argument("--feature-scale", type=float, default=None,
                    help="held-out data at this feature scale (overrides --capture-scale)")
    ap.add_argument("--kid-only", action="store_true", help="only the KID numbers")
    ap.add_argument("--real-contrast", action="store_true",
                    help="tile: also with --kid-only, how often the prior draws each real photo's brick/grout "
                         "contrast (needs ../shared)")
    ap.add_argument("--sheet-with-data", action="store_true",
                    help="the sheet shows each pattern's held-out procedural material before its samples")
    ap.add_argument("--zero-noise", default="", metavar="I,J",
                    help="diagnostic: set the noise strengths of these synthesis convs to 0 before evaluating")
    ap.add_argument("--repetition", action="store_true",
                    help="unconditional models, also with --kid-only: how much 4x-size samples repeat their "
                         "training-size layout, next to the data")
    ap.add_argument("--leakage", action="store_true",
                    help="unconditional models: placement-averaged highlight leakage of capture-size samples, next "
                         "to the data")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the generated samples' latents and noise (default 0; the held-out data stay the same)")
    ap.add_argument("--field-scale", type=float, default=1.0, metavar="S",
                    help="diagnostic (unconditional models): multiply the spatial latent field by S before "
                         "evaluating")
    args = ap.parse_args(argv)
    try:
        args.zero_noise = tuple(int(i) for i in args.zero_noise.split(",") if i.strip())
    except ValueError:
        ap.error(f"--zero-noise {args.zero_noise!r}: expected comma-separated conv indices, e.g. 7 or 6,7")
    if (args.zero_noise or args.field_scale != 1.0) and (args.sheet or args.sheets or not args.kid_only):
        ap.error("--zero-noise and --field-scale are KID diagnostics: use them with --kid-only and without sheets")
    torch.set_num_threads(args.threads)
    from tilegen_mi.paths import weights_dir

    classes = args.classes or [c for c in ("tile", "leather", "stone", "metal")
                               if (weights_dir() / f"{c}.safetensors").is_file()]
    if not classes:
        print("no shipped models in tilegen_mi/weights/ and no --class given", file=sys.stderr)
        return 2
    if args.model and len(classes) != 1:
        ap.error("--model needs exactly one --class")
    results = {}
    for c in classes:
        r = evaluate(c, args.model, args.n_kid, args.n_pat, args.n_z, not args.no_big, seed=args.seed, res=args.res,
                     capture_scale=args.capture_scale, kid_only=args.kid_only, feature_scale=args.feature_scale,
                     real_contrast=args.real_contrast, zero_noise=args.zero_noise,
                     field_scale=args.field_scale, repetition=args.repetition, leakage=args.leakage)
        big = r.pop("_big_maps", None)
        if big is not None and args.save_big:
            from tilegen_mi.maps.io import save_material

            G, _ = load_generator(args.model or c)
            save_material(G.to_material(big), args.save_big)
        results[c] = r
        if args.sheet or args.sheets:
            path = Path(args.sheet) if args.sheet else ROOT / "docs" / f"samples_{c}.png"
            write_sheet(path, c, args.model, res=args.res, capture_scale=args.capture_scale,
                        with_data=args.sheet_with_data, feature_scale=args.feature_scale)
            r["sheet"] = str(path)
        if not args.json:
            print(json.dumps(r, indent=1))
    if args.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
