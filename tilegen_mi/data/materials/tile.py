"""Tile / brick: row, herringbone and basket layouts with grout, bevels, chips and a binary brick pattern."""
from __future__ import annotations

import math

import torch

from .. import noise as N
from ..noise import choice, feature_scale, randint, scaled_count, smoothstep, uniform
from .common import fine_noise, jitter_color, noise_fields

__all__ = ["tile"]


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
        n = 2 * L * scaled_count(randint(g, 2 if L == 2 else 1, 4 if L == 2 else 3))
        n = min(n, 2 * L * max(1, res // (16 * L)))  # units at least 8 px
        params.update(units=n, brick_len=L)
        rect = _herringbone(res, n, L)
        row_h = res / n
    elif layout == "basket":
        s = randint(g, 2, 3)
        n = 2 * scaled_count(randint(g, 2, 4))
        n = min(n, 2 * max(1, res // (16 * s)))  # strips at least 8 px
        params.update(cells=n, strips=s)
        rect = _basket(res, n, s)
        row_h = res / n / s
    else:
        n_rows = scaled_count(randint(g, 4, 10) if style == "brick" else randint(g, 3, 9), minimum=2)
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
    nf = noise_fields(g, res, 2, beta=1.0, fmin=4)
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
    base = jitter_color(g, choice(g, palette), 0.05, 0.15)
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
    speck = fine_noise(g, res, 48)
    mot_amt = uniform(g, 0.04, 0.15) if style == "brick" else uniform(g, 0.0, 0.03)
    brick_rgb = brick_rgb * (1 + mot_amt * mott + 0.25 * mot_amt * speck)
    # whitewash / efflorescence on some bricks
    if style == "brick" and uniform(g, 0, 1) < 0.4:
        wash_bricks = torch.rand(nb, generator=g) < uniform(g, 0.1, 0.5)
        wn = N.fbm(g, res, beta=1.3, fmin=3)[0]
        wm = smoothstep(0.2, 0.9, wn) * wash_bricks[bid]
        wash_col = torch.tensor(jitter_color(g, (0.85, 0.82, 0.76), 0.04, 0.08)).view(3, 1, 1)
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
    gcol = torch.tensor(jitter_color(g, choice(g, _GROUT_COLORS), 0.03, 0.15)).view(3, 1, 1)
    grout_rgb = gcol * (1 + 0.1 * gnoise - 0.05 * fine_noise(g, res, 48))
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
    params.update(feature_scale=feature_scale(), style=style, grout_px=gw, bevel_px=bevel, chips=chip_amt, brick_color=base, shift=[sy, sx])
    return {"albedo": rl(albedo), "height": rl(height[None]), "roughness": rl(roughness[None]), "metallic": None,
            "pattern": rl(pattern[None]), "color_pattern": rl(color_pattern), "params": params}
