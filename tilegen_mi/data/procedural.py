"""Procedural, exactly periodic SVBRDF generators for the four material classes.

Each class generator draws its parameters from one :class:`torch.Generator` and returns a dict of maps for
a single sample at ``res x res`` pixels:

* ``albedo`` (3, H, W) **linear** RGB in [0, 1] (colours are designed display-encoded and decoded with
  gamma 2.2, the project's display convention);
* ``height`` (1, H, W) in [0, 1];
* ``roughness`` (1, H, W) in [0, 1] (GGX alpha = roughness**2);
* ``metallic`` (1, H, W) in [0, 1] for ``metal``, otherwise ``None``;
* ``pattern`` (1, H, W) in [0, 1] for the conditional classes: tile = binary mask (1 = brick face,
  0 = grout), exactly the grout of the height map; leather = grey crease map (about 0.9 background, dark
  folds) that drives the wrinkles of the height map; ``None`` for stone and metal;
* ``color_pattern`` (3, H, W) for tile: the per-brick mean linear albedo on brick pixels, 0 on grout;
* ``params`` a JSON-serialisable dict of the drawn parameters.

All structure lives on the unit torus (integer brick counts, integer lattice and Fourier frequencies,
wrapped distances), so every map is exactly periodic at any resolution. Sizes are expressed as fractions
of the tile, so the same seed gives the same material at every resolution (up to sampling).
"""
from __future__ import annotations

import math

import torch

from ..classes import CLASS_TABLE, height_scale_for  # noqa: F401  (re-exported)
from . import noise as N
from .noise import choice, randint, smoothstep, uniform

__all__ = ["GENERATORS", "HEIGHT_SCALE_512", "height_scale_for", "generate"]

#: The paper's normal intensity per class at 512² (per-pixel slope multiplier).
HEIGHT_SCALE_512 = {c: m.height_scale_512 for c, m in CLASS_TABLE.items()}


def _lin(rgb) -> torch.Tensor:
    """Display-encoded colour (3,) -> linear (3, 1, 1)."""
    return torch.as_tensor(rgb, dtype=torch.float32).clamp(0, 1).pow(2.2).view(3, 1, 1)


def _jitter_color(g, rgb, amount=0.08, light=0.15):
    """Random variation of a display colour: per-channel jitter plus a common brightness factor."""
    c = torch.as_tensor(rgb, dtype=torch.float32)
    c = c + (torch.rand(3, generator=g) - 0.5) * 2 * amount
    c = c * (1 + (torch.rand(1, generator=g) - 0.5) * 2 * light)
    return c.clamp(0.01, 0.98).tolist()


def _fields(g, res, n, beta=1.5, fmin=1.0, fmax=None):
    return N.fbm(g, res, beta=beta, fmin=fmin, fmax=fmax, batch=n)


def _fine(g, res, f0=40.0, beta=1.0):
    """Fine-grain noise from ``f0`` cycles per tile upward (resolution-independent feature size)."""
    return N.fbm(g, res, beta=beta, fmin=min(f0, res / 4))[0]


# =============================================================================================================
# Tile / brick
# =============================================================================================================
def _rows_layout(res, y_cuts, x_cuts):
    """Rectangles of a row-based layout.

    Args:
        y_cuts: increasing list of row boundaries from 0 to res (pixels).
        x_cuts: per row, sorted cyclic cut positions in [0, res) (pixels).

    Returns:
        (x0, y0, x1, y1, bid): per-pixel rectangle (pixels, possibly beyond the tile) and brick index.
    """
    y, x = N.pixel_coords(res)
    yc = torch.tensor(y_cuts, dtype=torch.float32)
    r = (torch.searchsorted(yc, y.contiguous(), right=True) - 1).clamp(0, len(y_cuts) - 2)
    y0, y1 = yc[r], yc[r + 1]
    m = max(len(c) for c in x_cuts)
    table = torch.full((len(x_cuts), m + 2), float("inf"))
    offs, counts = [], []
    tot = 0
    for i, c in enumerate(x_cuts):
        c = torch.as_tensor(sorted(float(v) for v in c), dtype=torch.float32)
        ext = torch.cat([c[-1:] - res, c, c[:1] + res])
        table[i, : len(ext)] = ext
        offs.append(tot)
        counts.append(len(c))
        tot += len(c)
    tr = table[r.reshape(-1)]
    xv = x.reshape(-1, 1).contiguous()
    k = torch.searchsorted(tr, xv, right=True) - 1
    x0 = tr.gather(1, k).reshape(res, res)
    x1 = tr.gather(1, k + 1).reshape(res, res)
    offs_t = torch.tensor(offs)[r]
    cnt_t = torch.tensor(counts)[r]
    bid = offs_t + torch.remainder(k.reshape(res, res) - 1, cnt_t)
    return x0, y0, x1, y1, bid


def _herringbone(res, n, L):
    """Axis-aligned herringbone of L x 1 bricks on an n x n unit grid (n divisible by 2L)."""
    y, x = N.pixel_coords(res)
    u = res / n
    i, j = torch.floor(x / u), torch.floor(y / u)
    m = torch.remainder(i - j, 2 * L)
    hor = m < L
    k = 2 * L - 1 - m
    x0 = torch.where(hor, (i - m) * u, i * u)
    x1 = torch.where(hor, x0 + L * u, x0 + u)
    y0 = torch.where(hor, j * u, (j - k) * u)
    y1 = torch.where(hor, y0 + u, y0 + L * u)
    key = (hor.long() * n + torch.remainder(torch.round(y0 / u), n).long()) * n + torch.remainder(
        torch.round(x0 / u), n).long()
    _, bid = torch.unique(key, return_inverse=True)
    return x0, y0, x1, y1, bid


def _basket(res, n, s):
    """Basket weave: n x n cells (n even), each split into s strips alternating orientation."""
    y, x = N.pixel_coords(res)
    c = res / n
    i, j = torch.floor(x / c), torch.floor(y / c)
    hor = torch.remainder(i + j, 2) == 0
    w = c / s
    si = torch.floor((x - i * c) / w)
    sj = torch.floor((y - j * c) / w)
    x0 = torch.where(hor, i * c, i * c + si * w)
    x1 = torch.where(hor, x0 + c, x0 + w)
    y0 = torch.where(hor, j * c + sj * w, j * c)
    y1 = torch.where(hor, y0 + w, y0 + c)
    strip = torch.where(hor, sj, si)
    bid = ((j * n + i) * s + strip).long()
    return x0, y0, x1, y1, bid


def _tile_layout(g, res, style):
    """Draw a layout; returns rectangles, brick ids and the layout parameters."""
    layout = choice(g, ["running", "stack", "offset", "random", "english", "basket", "herringbone"],
                    [0.34, 0.12, 0.1, 0.18, 0.08, 0.09, 0.09])
    aspect = uniform(g, 1.8, 3.2) if style == "brick" else choice(g, [1.0, 2.0, 3.0, uniform(g, 1.0, 3.0)])
    params = {"layout": layout}
    if layout == "herringbone":
        L = 2 if style == "brick" or aspect < 2.5 else 3
        n = 2 * L * randint(g, 2 if L == 2 else 1, 4 if L == 2 else 3)
        n = min(n, 2 * L * max(1, res // (16 * L)))  # units at least 8 px
        params.update(units=n, brick_len=L)
        rect = _herringbone(res, n, L)
        row_h = res / n
    elif layout == "basket":
        s = randint(g, 2, 3)
        n = 2 * randint(g, 2, 4)
        n = min(n, 2 * max(1, res // (16 * s)))  # strips at least 8 px
        params.update(cells=n, strips=s)
        rect = _basket(res, n, s)
        row_h = res / n / s
    else:
        n_rows = randint(g, 4, 10) if style == "brick" else randint(g, 3, 9)
        n_rows = min(n_rows, max(2, res // 8))  # bricks at least 8 px high
        if layout == "offset":
            den = choice(g, [3, 4])
            n_rows = den * max(1, round(n_rows / den))
        elif layout in ("running", "english"):
            n_rows += n_rows % 2
        rh = res / n_rows
        y_cuts = [r * rh for r in range(n_rows)] + [float(res)]
        n_cols = max(1, round(n_rows / aspect))
        bw = res / n_cols
        x_cuts = []
        for r in range(n_rows):
            if layout == "stack":
                off = 0.0
            elif layout == "running":
                off = 0.5 * (r % 2)
            elif layout == "offset":
                off = (r % den) / den
            elif layout == "english":
                off = 0.25 * (r % 2)
            else:
                off = uniform(g, 0, 1)
            if layout == "random":
                k = max(1, round(n_cols * uniform(g, 0.8, 1.25)))
                widths = torch.rand(k, generator=g) * 1.2 + 0.5
                widths = widths / widths.sum() * res
                cuts = torch.remainder(torch.cumsum(widths, 0) + off * bw, res)
                x_cuts.append(cuts.tolist())
            elif layout == "english" and r % 2 == 1:
                hw = bw / 2
                x_cuts.append([(c * hw + off * bw) % res for c in range(2 * n_cols)])
            else:
                x_cuts.append([(c * bw + off * bw) % res for c in range(n_cols)])
        params.update(rows=n_rows, cols=n_cols)
        rect = _rows_layout(res, y_cuts, x_cuts)
        row_h = rh
    return rect, row_h, params


_BRICK_COLORS = [  # display-encoded base colours
    (0.55, 0.24, 0.17), (0.62, 0.30, 0.20), (0.48, 0.22, 0.18), (0.42, 0.30, 0.26), (0.80, 0.45, 0.24),
    (0.50, 0.44, 0.40), (0.66, 0.55, 0.45), (0.35, 0.17, 0.14), (0.72, 0.36, 0.22),
]
_TILE_COLORS = [
    (0.88, 0.87, 0.84), (0.80, 0.78, 0.72), (0.70, 0.70, 0.70), (0.75, 0.66, 0.55), (0.35, 0.45, 0.55),
    (0.25, 0.25, 0.27), (0.60, 0.72, 0.70), (0.90, 0.88, 0.80),
]
_GROUT_COLORS = [(0.72, 0.71, 0.68), (0.62, 0.60, 0.56), (0.80, 0.78, 0.74), (0.45, 0.44, 0.42),
                 (0.30, 0.29, 0.28), (0.68, 0.63, 0.55)]


def tile(g: torch.Generator, res: int) -> dict:
    """Brick / ceramic tile with a binary brick-vs-grout pattern (see module doc for the outputs)."""
    style = choice(g, ["brick", "tile"], [0.75, 0.25])
    (x0, y0, x1, y1, bid), row_h, params = _tile_layout(g, res, style)
    y, x = N.pixel_coords(res)
    nb = int(bid.max()) + 1
    dist = torch.minimum(torch.minimum(x - x0, x1 - x), torch.minimum(y - y0, y1 - y))  # pixels
    # grout width as a fraction of the brick height
    gw = row_h * (uniform(g, 0.05, 0.22) if style == "brick" else uniform(g, 0.03, 0.12))
    gw = max(gw, 1.0)  # at least 1 px so that every grout line is resolved
    half = gw / 2
    # ragged edges and chips (periodic noise, stronger on bricks)
    nf = _fields(g, res, 2, beta=1.0, fmin=4)
    rag = (0.12 if style == "brick" else 0.03) * gw * nf[0]
    chip_amt = uniform(g, 0.0, 1.0) * (1.0 if style == "brick" else 0.3)
    chip_f = N.fbm(g, res, beta=2.0, fmin=6, fmax=64)[0]
    # smooth blobs that bite into the brick edges only (depth limited to about one bevel width)
    chips = (chip_f - 1.0).clamp(min=0) * chip_amt * max(gw, 0.08 * row_h)
    d_eff = dist + rag - chips
    brick = d_eff > half
    pattern = brick.float()

    # -- height --------------------------------------------------------------------------------------------
    bevel = row_h * (uniform(g, 0.04, 0.18) if style == "brick" else uniform(g, 0.02, 0.08))
    prof = smoothstep(half, half + bevel, d_eff)
    per_brick_h = (torch.rand(nb, generator=g) - 0.5) * 0.08
    rough_surf = uniform(g, 0.02, 0.09) if style == "brick" else uniform(g, 0.0, 0.02)
    surf = N.fbm(g, res, beta=1.6, fmin=3)[0]
    pits = N.worley(g, res, randint(g, 12, 40))
    pit = (1 - smoothstep(0.0, 0.25, pits["f1"])) * (torch.rand(pits["n"], generator=g)[pits["id"]] < 0.3)
    brick_top = 0.5 + 0.3 * prof + per_brick_h[bid] + rough_surf * surf - uniform(g, 0, 0.12) * pit * (
        style == "brick")
    brick_top = brick_top.clamp(0.42, 1.0)
    grout_depth = uniform(g, 0.08, 0.3)
    gnoise = N.fbm(g, res, beta=0.8, fmin=8)[0]
    grout_h = (grout_depth + 0.03 * gnoise).clamp(0.0, 0.38)
    height = torch.where(brick, brick_top, grout_h)

    # -- albedo ----------------------------------------------------------------------------------------
    palette = _BRICK_COLORS if style == "brick" else _TILE_COLORS
    base = _jitter_color(g, choice(g, palette), 0.05, 0.15)
    desat = uniform(g, 0.0, 0.35)
    gray = sum(base) / 3
    base = [min(0.98, (c + (gray - c) * desat) * 1.25) for c in base]
    var_l = uniform(g, 0.08, 0.35) if style == "brick" else uniform(g, 0.0, 0.08)
    var_c = uniform(g, 0.0, 0.12) if style == "brick" else uniform(g, 0.0, 0.03)
    per_l = 1 + (torch.rand(nb, generator=g) - 0.5) * 2 * var_l
    per_c = 1 + (torch.rand(3, nb, generator=g) - 0.5) * 2 * var_c
    dark_frac = uniform(g, 0, 0.25) if style == "brick" else 0.0
    dark = (torch.rand(nb, generator=g) < dark_frac).float() * uniform(g, 0.3, 0.6)
    bcol = torch.tensor(base).view(3, 1) * per_c * (per_l * (1 - dark)).view(1, nb)
    if style == "brick":  # some bricks are greyer (fired differently)
        grey_b = (torch.rand(nb, generator=g) < uniform(g, 0.0, 0.35)).float() * uniform(g, 0.4, 0.9)
        bcol = bcol + (bcol.mean(0, keepdim=True) * 0.95 - bcol) * grey_b.view(1, nb)
    brick_rgb = bcol.clamp(0.01, 0.98)[:, bid]  # display
    # surface mottling and speckles
    mott = N.fbm(g, res, beta=1.0, fmin=2)[0]
    speck = _fine(g, res, 48)
    mot_amt = uniform(g, 0.04, 0.15) if style == "brick" else uniform(g, 0.0, 0.03)
    brick_rgb = brick_rgb * (1 + mot_amt * mott + 0.25 * mot_amt * speck)
    # whitewash / efflorescence on some bricks
    if style == "brick" and uniform(g, 0, 1) < 0.4:
        wash_bricks = torch.rand(nb, generator=g) < uniform(g, 0.1, 0.5)
        wn = N.fbm(g, res, beta=1.3, fmin=3)[0]
        wm = smoothstep(0.2, 0.9, wn) * wash_bricks[bid]
        wash_col = torch.tensor(_jitter_color(g, (0.85, 0.82, 0.76), 0.04, 0.08)).view(3, 1, 1)
        brick_rgb = brick_rgb * (1 - wm) + wash_col * wm
    else:
        wm = torch.zeros(res, res)
    # marble veins on some ceramic tiles
    if style == "tile" and uniform(g, 0, 1) < 0.35:
        t = N.fbm(g, res, beta=1.6, fmin=1)[0]
        k1, k2 = randint(g, 1, 3), randint(g, -2, 2)
        phase = 2 * math.pi * (k1 * x + k2 * y) / res + 3.0 * t
        vein = (1 - smoothstep(0.0, 0.12, torch.sin(phase).abs())) * uniform(g, 0.2, 0.5)
        brick_rgb = brick_rgb * (1 - vein)
    gcol = torch.tensor(_jitter_color(g, choice(g, _GROUT_COLORS), 0.03, 0.15)).view(3, 1, 1)
    grout_rgb = gcol * (1 + 0.1 * gnoise - 0.05 * _fine(g, res, 48))
    albedo_disp = torch.where(brick, brick_rgb, grout_rgb).clamp(0, 1)
    albedo = albedo_disp.pow(2.2)

    # -- roughness -------------------------------------------------------------------------------------
    if style == "brick":
        r_base = uniform(g, 0.6, 0.9)
    else:
        r_base = uniform(g, 0.12, 0.4)
    per_r = (torch.rand(nb, generator=g) - 0.5) * 0.12
    r_brick = r_base + per_r[bid] + 0.04 * mott + 0.15 * wm
    r_grout = uniform(g, 0.8, 1.0) + 0.03 * gnoise
    roughness = torch.where(brick, r_brick, r_grout).clamp(0.02, 1.0)

    # colour pattern: per-brick mean linear albedo on brick pixels, 0 on grout
    flat_id = bid.reshape(-1)
    bmask = brick.reshape(-1).float()
    sums = torch.zeros(3, nb).index_add_(1, flat_id, albedo.reshape(3, -1) * bmask)
    cnt = torch.zeros(nb).index_add_(0, flat_id, bmask).clamp(min=1)
    color_pattern = (sums / cnt)[:, bid] * brick

    # a random joint translation, so the tile border has no special place in the layout
    sy, sx = randint(g, 0, res - 1), randint(g, 0, res - 1)
    rl = lambda t: torch.roll(t, (sy, sx), dims=(-2, -1))  # noqa: E731
    params.update(style=style, grout_px=gw, bevel_px=bevel, chips=chip_amt, brick_color=base, shift=[sy, sx])
    return {"albedo": rl(albedo), "height": rl(height[None]), "roughness": rl(roughness[None]), "metallic": None,
            "pattern": rl(pattern[None]), "color_pattern": rl(color_pattern), "params": params}


# =============================================================================================================
# Leather
# =============================================================================================================
_LEATHER_COLORS = [(0.45, 0.25, 0.12), (0.65, 0.45, 0.28), (0.07, 0.07, 0.07), (0.20, 0.20, 0.21),
                   (0.84, 0.82, 0.77), (0.55, 0.07, 0.07), (0.50, 0.58, 0.62), (0.30, 0.17, 0.10),
                   (0.72, 0.62, 0.50), (0.35, 0.35, 0.33)]


def crease_pattern(g: torch.Generator, res: int) -> tuple[torch.Tensor, dict]:
    """A grey-scale crease map like the real leather patterns: ~0.9 background, dark folds (res, res)."""
    style = choice(g, ["directional", "crossed", "crackled", "sparse"], [0.4, 0.2, 0.25, 0.15])
    if style == "directional":
        K = randint(g, 25, 70)
    elif style == "crossed":
        K = randint(g, 30, 70)
    elif style == "crackled":
        K = randint(g, 40, 110)
    else:
        K = randint(g, 6, 18)
    theta0 = uniform(g, 0, math.pi)
    spread = {"directional": 0.25, "crossed": 0.2, "crackled": math.pi, "sparse": 0.6}[style]
    ang = theta0 + (torch.rand(K, generator=g) - 0.5) * 2 * spread
    if style == "crossed":
        ang = ang + (torch.rand(K, generator=g) < 0.5).float() * uniform(g, 0.6, 1.6)
    lmin, lmax = {"directional": (0.2, 0.6), "crossed": (0.2, 0.6), "crackled": (0.08, 0.3),
                  "sparse": (0.2, 0.55)}[style]
    length = (lmin + (lmax - lmin) * torch.rand(K, generator=g)) * res
    mid = torch.rand(K, 2, generator=g) * res
    d = torch.stack([torch.sin(ang), torch.cos(ang)], -1) * (length / 2)[:, None]
    start, end = mid - d, mid + d
    width = (0.0015 + 0.004 * torch.rand(K, generator=g) ** 2) * res
    width = width.clamp(min=0.45)
    depth = 0.25 + 0.6 * torch.rand(K, generator=g)
    wf = N.fbm(g, res, beta=2.2, fmin=1, fmax=6, batch=2) * (uniform(g, 0.01, 0.04) * res)
    ss, se, tr, own = N.polyline_segments(res, start, end, (wf[0], wf[1]), nseg=4)
    dark = N.draw_strokes(res, ss, se, width[own], depth[own], taper_pow=0.7, width_taper=0.6,
                          t_range=tr)
    fine = N.directional_noise(g, res, theta0, along=2.0, across=24.0, beta=0.5)[0]
    bg = uniform(g, 0.86, 0.92)
    pat = bg * (1 - dark.clamp(0, 0.92)) - 0.01 * fine.clamp(min=0)
    return pat.clamp(0.05, 0.95), {"crease_style": style, "creases": K, "background": bg}


def leather(g: torch.Generator, res: int) -> dict:
    """Leather: Voronoi grain plus creases driven by the crease-map pattern."""
    pat, params = crease_pattern(g, res)
    crease = ((0.9 - pat) / 0.85).clamp(0, 1)                           # 0 background, 1 deepest fold
    crease_soft = N.periodic_blur(crease, max(0.6, 0.004 * res))
    # grain: cells of 1/30 .. 1/70 of the tile, with pore-like grooves
    cells = randint(g, 36, 80)
    wf = N.fbm(g, res, beta=2.0, fmin=2, fmax=16, batch=2) * (0.3 * res / cells)
    w = N.worley(g, res, cells, jitter=0.95, warp=(wf[0], wf[1]))
    edge = (w["f2"] - w["f1"])
    grain = smoothstep(0.0, uniform(g, 0.4, 0.9), edge)                 # 0 in grooves, 1 on bumps
    cell_h = torch.rand(w["n"], generator=g)[w["id"]]
    grain = grain * (0.8 + 0.2 * cell_h)
    low = N.fbm(g, res, beta=2.0, fmin=1, fmax=8)[0]
    ga = uniform(g, 0.08, 0.25)
    ca = uniform(g, 0.35, 0.7)
    height = 0.55 + ga * (grain - 0.5) - ca * crease_soft + 0.04 * low
    height = height.clamp(0, 1)

    base = torch.tensor(_jitter_color(g, choice(g, _LEATHER_COLORS), 0.04, 0.15)).view(3, 1, 1) * 1.12
    mott = N.fbm(g, res, beta=1.6, fmin=1)[0]
    disp = base * (1 + uniform(g, 0.02, 0.07) * mott) * (1 - uniform(g, 0.0, 0.12) * (1 - grain)) * (
        1 - uniform(g, 0.05, 0.35) * crease_soft)
    albedo = disp.clamp(0, 1).pow(2.2)
    r0 = uniform(g, 0.2, 0.45)
    roughness = (r0 + 0.08 * (1 - grain) + 0.1 * crease_soft + 0.03 * mott).clamp(0.05, 1)
    params.update(grain_cells=cells)
    return {"albedo": albedo, "height": height[None], "roughness": roughness[None], "metallic": None,
            "pattern": pat[None], "params": params}


# =============================================================================================================
# Stone
# =============================================================================================================
def stone(g: torch.Generator, res: int) -> dict:
    """Stone: concrete, granite speckle, sandstone, slate, marble-like, or plaster."""
    kind = choice(g, ["concrete", "granite", "sandstone", "slate", "marble", "plaster"],
                  [0.28, 0.24, 0.16, 0.08, 0.12, 0.12])
    y, x = N.pixel_coords(res)
    n = _fields(g, res, 3, beta=1.2, fmin=1)
    if kind == "concrete":
        base = _jitter_color(g, (0.55, 0.54, 0.52), 0.03, 0.25)
        agg = N.worley(g, res, randint(g, 20, 60))
        pores = (1 - smoothstep(0.0, uniform(g, 0.08, 0.2), agg["f1"])) * (
            torch.rand(agg["n"], generator=g)[agg["id"]] < uniform(g, 0.0, 0.25))
        fine = _fine(g, res, 32)
        lum = 1 + 0.08 * n[0] + 0.05 * fine - 0.25 * pores
        disp = torch.tensor(base).view(3, 1, 1) * lum
        height = 0.6 + 0.08 * n[1] + 0.04 * fine - 0.3 * pores
        rough = uniform(g, 0.7, 0.95) + 0.04 * n[2]
    elif kind == "granite":
        cells = randint(g, 60, 140)
        w = N.worley(g, res, cells, jitter=1.0)
        pal = torch.tensor([_jitter_color(g, c, 0.03, 0.1) for c in
                            [(0.12, 0.11, 0.11), (0.75, 0.73, 0.70), (0.50, 0.45, 0.42),
                             choice(g, [(0.62, 0.45, 0.40), (0.40, 0.40, 0.42), (0.85, 0.82, 0.78)])]])
        probs = torch.rand(4, generator=g) + 0.2
        cid = torch.multinomial(probs / probs.sum(), w["n"], replacement=True, generator=g)
        cell_rgb = pal[cid].T[:, w["id"]]
        fine = _fine(g, res, 48)
        disp = cell_rgb * (1 + 0.05 * fine[None] + 0.05 * n[0])
        polished = uniform(g, 0, 1) < 0.5
        edge = smoothstep(0.0, 0.15, w["f2"] - w["f1"])
        height = 0.5 + (0.02 if polished else 0.1) * (edge + 0.5 * fine) + 0.05 * n[1]
        rough = (uniform(g, 0.3, 0.5) if polished else uniform(g, 0.55, 0.85)) + 0.05 * fine
    elif kind == "sandstone":
        base = _jitter_color(g, choice(g, [(0.72, 0.62, 0.48), (0.65, 0.52, 0.40), (0.78, 0.72, 0.60)]),
                             0.04, 0.15)
        k = randint(g, 2, 8)
        ky = randint(g, -1, 1)
        bands = torch.sin(2 * math.pi * (k * y + ky * x) / res + 2.5 * n[0])
        grains = _fine(g, res, 48)
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.08 * bands + 0.08 * grains + 0.06 * n[1])
        height = 0.55 + 0.12 * n[1] + 0.06 * grains + 0.03 * bands
        rough = uniform(g, 0.75, 1.0) + 0.03 * grains
    elif kind == "slate":
        base = _jitter_color(g, choice(g, [(0.25, 0.26, 0.28), (0.32, 0.30, 0.28), (0.22, 0.24, 0.22)]),
                             0.02, 0.2)
        ang = choice(g, [0.0, math.pi / 2]) + uniform(g, -0.3, 0.3)
        streak = N.directional_noise(g, res, ang, along=1.5, across=32.0, beta=0.6)[0]
        steps = torch.floor((n[0] * 0.6 + 0.5 * streak) * uniform(g, 2, 5)) / 4
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.1 * streak + 0.08 * n[1])
        height = 0.5 + 0.12 * steps.clamp(-2, 2) + 0.05 * streak
        rough = uniform(g, 0.45, 0.75) + 0.05 * streak
    elif kind == "marble":
        base = _jitter_color(g, choice(g, [(0.88, 0.87, 0.85), (0.80, 0.78, 0.74), (0.30, 0.30, 0.32),
                                           (0.85, 0.80, 0.75)]), 0.02, 0.08)
        vein_col = torch.tensor(_jitter_color(g, (0.35, 0.35, 0.36), 0.05, 0.3)).view(3, 1, 1)
        t = N.fbm(g, res, beta=1.5, fmin=1)[0]
        k1, k2 = randint(g, 1, 3), randint(g, -2, 2)
        phase = 2 * math.pi * (k1 * x + k2 * y) / res + uniform(g, 2, 5) * t
        vein = (1 - smoothstep(0.0, uniform(g, 0.05, 0.25), torch.sin(phase).abs())) * smoothstep(-0.5, 1.0, n[1])
        cloud = 0.04 * n[2]
        b = torch.tensor(base).view(3, 1, 1)
        disp = b * (1 + cloud) * (1 - vein) + vein_col * vein
        height = 0.5 + 0.01 * n[0]
        rough = uniform(g, 0.2, 0.45) + 0.05 * vein
    else:  # plaster / painted wall
        base = _jitter_color(g, choice(g, [(0.85, 0.33, 0.18), (0.80, 0.78, 0.72), (0.60, 0.65, 0.55),
                                           (0.75, 0.62, 0.40)]), 0.05, 0.15)
        bumps = N.bandpass_noise(g, res, uniform(g, 6, 16), 0.4)[0]
        disp = torch.tensor(base).view(3, 1, 1) * (1 + 0.04 * n[0] + 0.03 * bumps)
        height = 0.5 + uniform(g, 0.03, 0.15) * bumps + 0.05 * n[1]
        rough = uniform(g, 0.35, 0.8) + 0.03 * n[2]
    disp = torch.as_tensor(disp).expand(3, res, res)
    albedo = disp.clamp(0, 1).pow(2.2)
    return {"albedo": albedo, "height": torch.as_tensor(height).clamp(0, 1)[None],
            "roughness": torch.as_tensor(rough).clamp(0.02, 1)[None], "metallic": None, "pattern": None,
            "params": {"kind": kind}}


# =============================================================================================================
# Metal
# =============================================================================================================
_METAL_COLORS = {  # display-encoded F0 colours
    "steel": (0.78, 0.78, 0.78), "aluminium": (0.90, 0.90, 0.91), "iron": (0.70, 0.69, 0.68),
    "gold": (1.0, 0.86, 0.57), "copper": (0.97, 0.80, 0.72), "brass": (0.95, 0.86, 0.62),
    "zinc": (0.82, 0.83, 0.85),
}
_PAINT_COLORS = [(0.08, 0.08, 0.08), (0.20, 0.35, 0.25), (0.20, 0.28, 0.45), (0.75, 0.72, 0.62),
                 (0.60, 0.12, 0.10), (0.85, 0.85, 0.82), (0.35, 0.35, 0.35)]


def _scratches(g, res, K, dominant=None):
    ang = (torch.rand(K, generator=g) * math.pi) if dominant is None else (
        dominant + (torch.rand(K, generator=g) - 0.5) * 0.5)
    length = (0.05 + 0.4 * torch.rand(K, generator=g)) * res
    mid = torch.rand(K, 2, generator=g) * res
    d = torch.stack([torch.sin(ang), torch.cos(ang)], -1) * (length / 2)[:, None]
    w = (0.0008 + 0.002 * torch.rand(K, generator=g)) * res
    w = w.clamp(min=0.4)
    strength = 0.3 + 0.7 * torch.rand(K, generator=g)
    acc = N.draw_strokes(res, mid - d, mid + d, w, strength, taper_pow=0.5, width_taper=0.0)
    return acc


def metal(g: torch.Generator, res: int) -> dict:
    """Metal: brushed, scratched, hammered, galvanised, painted-and-worn or rusty; also a metallic map."""
    kind = choice(g, ["brushed", "scratched", "hammered", "galvanized", "painted", "rusty"],
                  [0.16, 0.16, 0.12, 0.12, 0.22, 0.22])
    metal_name = choice(g, list(_METAL_COLORS), [0.3, 0.2, 0.2, 0.06, 0.08, 0.06, 0.1])
    mcol = torch.tensor(_jitter_color(g, _METAL_COLORS[metal_name], 0.02, 0.08)).view(3, 1, 1) * uniform(g, 0.7, 1.0)
    n = _fields(g, res, 3, beta=1.3, fmin=1)
    one = torch.ones(res, res)
    metallic = one.clone()
    if kind == "brushed":
        ang = choice(g, [0.0, math.pi / 2, uniform(g, 0, math.pi)])
        br = N.directional_noise(g, res, ang, along=uniform(g, 0.5, 2.0), across=uniform(g, 50.0, 120.0),
                                 beta=0.3)[0]
        depth = uniform(g, 0.02, 0.08)
        disp = mcol * (1 + 0.03 * br + 0.03 * n[0])
        height = 0.5 + depth * br
        rough = uniform(g, 0.15, 0.45) + 0.02 * br + 0.03 * n[1]
    elif kind == "scratched":
        s = _scratches(g, res, randint(g, 20, 150), None if uniform(g, 0, 1) < 0.6 else uniform(g, 0, math.pi))
        disp = mcol * (1 + 0.04 * n[0]) * (1 - 0.15 * s)
        height = 0.6 - uniform(g, 0.06, 0.25) * s + 0.03 * n[1]
        rough = uniform(g, 0.15, 0.4) + 0.25 * s + 0.05 * n[1]
    elif kind == "hammered":
        w = N.worley(g, res, randint(g, 12, 64), jitter=0.9)
        dimple = w["f1"] ** 2
        disp = mcol * (1 + 0.03 * n[0])
        height = 0.4 + uniform(g, 0.1, 0.4) * dimple.clamp(0, 1) + 0.02 * n[1]
        rough = uniform(g, 0.15, 0.4) + 0.04 * n[1]
    elif kind == "galvanized":
        w = N.worley(g, res, randint(g, 6, 16), jitter=1.0)
        cell = torch.rand(w["n"], generator=g)[w["id"]]
        disp = mcol * (0.75 + 0.35 * cell) * (1 + 0.03 * n[0])
        height = 0.5 + 0.03 * cell + 0.02 * n[1]
        rough = uniform(g, 0.15, 0.3) + 0.45 * cell * uniform(g, 0.5, 1.0)
    elif kind == "painted":
        paint = torch.tensor(_jitter_color(g, choice(g, _PAINT_COLORS), 0.04, 0.15)).view(3, 1, 1)
        wear_n = N.fbm(g, res, beta=uniform(g, 1.2, 1.8), fmin=1)[0] + 0.4 * n[2]
        thr = uniform(g, 0.6, 1.8)
        bare = smoothstep(thr, thr + 0.15, wear_n)           # 1 where paint is worn off
        metallic = bare
        disp = paint * (1 + 0.04 * n[0]) * (1 - bare) + mcol * (0.85 + 0.05 * n[1]) * bare
        height = 0.6 - 0.2 * bare + 0.03 * n[1]
        rough = (uniform(g, 0.3, 0.75) + 0.04 * n[1]) * (1 - bare) + uniform(g, 0.2, 0.45) * bare
    else:  # rusty
        rust_n = N.fbm(g, res, beta=uniform(g, 1.0, 1.6), fmin=1)[0]
        thr = uniform(g, 0.0, 1.6)
        rust = smoothstep(thr - 0.3, thr + 0.3, rust_n + 0.3 * _fine(g, res, 32))
        rcol = torch.tensor(_jitter_color(g, choice(g, [(0.40, 0.24, 0.14), (0.50, 0.33, 0.20),
                                                        (0.30, 0.20, 0.13), (0.62, 0.50, 0.38)]), 0.03,
                                          0.2)).view(3, 1, 1)
        grit = _fine(g, res, 40)
        metallic = 1 - rust
        disp = mcol * (0.7 + 0.05 * n[0]) * (1 - rust) + rcol * (1 + 0.2 * grit) * rust
        height = 0.45 + 0.15 * rust + 0.08 * rust * grit + 0.02 * n[1]
        rough = (uniform(g, 0.25, 0.5) + 0.05 * n[1]) * (1 - rust) + (0.85 + 0.08 * grit) * rust
    albedo = torch.as_tensor(disp).expand(3, res, res).clamp(0, 1).pow(2.2)
    return {"albedo": albedo, "height": torch.as_tensor(height).clamp(0, 1)[None],
            "roughness": torch.as_tensor(rough).clamp(0.02, 1)[None], "metallic": metallic.clamp(0, 1)[None],
            "pattern": None, "params": {"kind": kind, "metal": metal_name}}


GENERATORS = {"tile": tile, "leather": leather, "stone": stone, "metal": metal}


def generate(cls: str, g: torch.Generator, res: int) -> dict:
    """Run the generator of ``cls`` (see module doc for the returned dict)."""
    if cls not in GENERATORS:
        raise ValueError(f"unknown material class {cls!r}; expected one of {tuple(GENERATORS)}")
    if res < 16:
        raise ValueError(f"resolution {res} is too small; use 16 or more (typically 64-512)")
    out = GENERATORS[cls](g, res)
    for k in ("albedo", "height", "roughness", "metallic", "pattern", "color_pattern"):
        if out.get(k) is not None:
            out[k] = out[k].float().contiguous()
    return out
