"""Exactly periodic noise primitives on the unit torus (torch, CPU-friendly).

Every function here returns maps that are periodic with period ``res`` pixels in both x and y: spectral
noise is built in the Fourier domain from integer frequencies, cellular noise uses a jittered lattice with
an integer number of cells whose indices wrap, and distances to strokes are measured with wrapped
differences. Sampling such a periodic field at the pixel centres ``(i + 0.5) / res`` therefore gives a map
whose wrap-around neighbours are as smooth as its interior neighbours.

All randomness comes from an explicit :class:`torch.Generator`; nothing touches the global RNG.
Shapes are ``(H, W)`` = ``(res, res)`` unless stated; values are float32.
"""
from __future__ import annotations

import contextlib
import contextvars
import math
from functools import lru_cache

import torch

__all__ = [
    "freq_grid", "spectral_noise", "fbm", "bandpass_noise", "directional_noise", "normalize01", "smoothstep",
    "worley", "draw_strokes", "polyline_segments", "pixel_coords", "wrap_delta", "rand", "randn", "uniform", "choice", "randint",
    "lerp", "feature_scale", "use_feature_scale", "scaled_count",
]

# -- feature scale --------------------------------------------------------------------------------------
_FEATURE_SCALE = contextvars.ContextVar("tilegen_feature_scale", default=1.0)


def feature_scale() -> float:
    """The feature scale in effect (1 = the class generators' native sizes; 2 = features twice as large in
    pixels, i.e. a tile that covers half the material extent along each axis)."""
    return _FEATURE_SCALE.get()


@contextlib.contextmanager
def use_feature_scale(scale: float):
    """Within this context every frequency (cycles per tile) of the spectral and cellular noise is divided by
    ``scale`` and the class generators divide their feature counts by it, so features come out ``scale``
    times larger in pixels while staying exactly periodic. Pixel-level detail (up to Nyquist) is kept."""
    tok = _FEATURE_SCALE.set(float(scale))
    try:
        yield
    finally:
        _FEATURE_SCALE.reset(tok)


def scaled_count(n: float, minimum: int = 1, power: int = 1) -> int:
    """A per-tile feature count under the feature scale: ``round(n / scale**power)``, at least ``minimum``
    (``power=2`` for counts per tile area, such as strokes scattered over the tile)."""
    s = feature_scale()
    if s == 1.0:
        return int(n)
    return max(int(minimum), int(round(n / s ** power)))


# -- scalar helpers on a generator ----------------------------------------------------------------
def rand(g: torch.Generator, *shape) -> torch.Tensor:
    """Uniform [0, 1) floats of ``shape`` from generator ``g``."""
    return torch.rand(shape if shape else (1,), generator=g)


def randn(g: torch.Generator, *shape) -> torch.Tensor:
    """Standard normal floats of ``shape`` from generator ``g``."""
    return torch.randn(shape if shape else (1,), generator=g)


def uniform(g: torch.Generator, lo: float, hi: float) -> float:
    """One uniform float in [lo, hi)."""
    return float(lo + (hi - lo) * torch.rand(1, generator=g).item())


def randint(g: torch.Generator, lo: int, hi: int) -> int:
    """One integer in [lo, hi] (inclusive)."""
    return int(torch.randint(lo, hi + 1, (1,), generator=g).item())


def choice(g: torch.Generator, options, weights=None):
    """One element of ``options`` (optionally weighted)."""
    if weights is None:
        i = int(torch.randint(0, len(options), (1,), generator=g).item())
    else:
        w = torch.as_tensor(weights, dtype=torch.float64)
        i = int(torch.multinomial(w / w.sum(), 1, generator=g).item())
    return options[i]


def lerp(a, b, t):
    """``a + (b - a) * t`` (broadcasting)."""
    return a + (b - a) * t


def smoothstep(e0: float, e1: float, x: torch.Tensor) -> torch.Tensor:
    """Hermite step from 0 at ``e0`` to 1 at ``e1`` (any order of e0/e1)."""
    t = ((x - e0) / (e1 - e0 + 1e-12)).clamp(0, 1)
    return t * t * (3 - 2 * t)


def normalize01(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Min-max normalise over the last two dims to [0, 1]."""
    lo = x.amin(dim=(-2, -1), keepdim=True)
    hi = x.amax(dim=(-2, -1), keepdim=True)
    return (x - lo) / (hi - lo + eps)


# -- coordinates ------------------------------------------------------------------------------------
@lru_cache(maxsize=16)
def pixel_coords(res: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel-centre coordinates (y, x) in pixel units, each (res, res): ``x[i, j] = j + 0.5``."""
    c = torch.arange(res, dtype=torch.float32) + 0.5
    y, x = torch.meshgrid(c, c, indexing="ij")
    return y, x


def wrap_delta(d: torch.Tensor, period: float) -> torch.Tensor:
    """Wrap a coordinate difference into [-period/2, period/2)."""
    return d - period * torch.floor(d / period + 0.5)


@lru_cache(maxsize=16)
def freq_grid(res: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integer frequencies (cycles per tile) of an ``rfft2`` of a res x res map.

    Returns:
        (fy, fx, f): each (res, res // 2 + 1) float32; ``f`` is the radial frequency.
    """
    fy = torch.fft.fftfreq(res, d=1.0 / res).float()
    fx = torch.fft.rfftfreq(res, d=1.0 / res).float()
    fy, fx = torch.meshgrid(fy, fx, indexing="ij")
    return fy, fx, torch.sqrt(fy * fy + fx * fx)


def _shape_spectrum(g: torch.Generator, res: int, amp: torch.Tensor, batch: int) -> torch.Tensor:
    white = torch.randn(batch, res, res, generator=g)
    spec = torch.fft.rfft2(white) * amp
    out = torch.fft.irfft2(spec, s=(res, res))
    out = out - out.mean(dim=(-2, -1), keepdim=True)
    return out / (out.std(dim=(-2, -1), keepdim=True) + 1e-8)


def spectral_noise(g: torch.Generator, res: int, amp_fn, batch: int = 1) -> torch.Tensor:
    """White noise filtered in the Fourier domain by ``amp_fn(fy, fx, f) -> amplitude``.

    Returns:
        (batch, res, res) zero-mean, unit-std periodic noise.
    """
    fy, fx, f = freq_grid(res)
    amp = amp_fn(fy, fx, f)
    amp = torch.as_tensor(amp, dtype=torch.float32).clone()
    amp[0, 0] = 0.0
    return _shape_spectrum(g, res, amp, batch)


def fbm(g: torch.Generator, res: int, beta: float = 2.0, fmin: float = 1.0, fmax: float | None = None,
        batch: int = 1, scale: float = 1.0) -> torch.Tensor:
    """Fractal (power-law) noise: amplitude ∝ f^-beta for ``fmin <= f <= fmax`` cycles per tile.

    ``scale`` > 1 stretches the features (divides frequencies). Returns (batch, res, res), zero mean, unit std.
    """
    fs_ctx = feature_scale()
    fmin = fmin / fs_ctx
    fmax = fmax / fs_ctx if fmax is not None else res / 2
    scale = scale * fs_ctx

    def amp(fy, fx, f):
        fs = f * scale
        a = (fs.clamp(min=1e-3)) ** (-beta)
        return a * (f >= fmin) * (f <= fmax)

    return spectral_noise(g, res, amp, batch)


def bandpass_noise(g: torch.Generator, res: int, f0: float, rel_width: float = 0.3, batch: int = 1) -> torch.Tensor:
    """Noise concentrated around radial frequency ``f0`` cycles per tile (log-Gaussian band)."""
    f0 = max(float(f0) / feature_scale(), 1.0)

    def amp(fy, fx, f):
        lf = torch.log(f.clamp(min=1e-3) / f0)
        return torch.exp(-0.5 * (lf / rel_width) ** 2)

    return spectral_noise(g, res, amp, batch)


def directional_noise(g: torch.Generator, res: int, angle: float, along: float, across: float,
                      beta: float = 1.0, batch: int = 1) -> torch.Tensor:
    """Streaky anisotropic noise (brushing, grain, cleavage) with streaks running at ``angle`` radians.

    ``along`` / ``across`` are the Gaussian frequency widths (cycles per tile) along and across the streak
    direction: a small ``along`` and a large ``across`` give long thin streaks. Periodic for any angle.
    """
    c, s = math.cos(angle), math.sin(angle)
    along, across = along / feature_scale(), across / feature_scale()

    def amp(fy, fx, f):
        fa = fx * c + fy * s          # frequency component along the streak direction
        fc = -fx * s + fy * c         # across
        a = torch.exp(-0.5 * (fa / along) ** 2 - 0.5 * (fc / across) ** 2)
        return a * (f.clamp(min=1.0) ** (-beta))

    return spectral_noise(g, res, amp, batch)


# -- cellular noise -----------------------------------------------------------------------------------
def worley(g: torch.Generator, res: int, cells_y: int, cells_x: int | None = None, jitter: float = 0.9,
           warp: tuple[torch.Tensor, torch.Tensor] | None = None):
    """Periodic Worley / Voronoi noise on a jittered ``cells_y x cells_x`` lattice (indices wrap).

    Args:
        g: generator.
        res: map size in pixels.
        cells_y, cells_x: integer lattice counts per tile (exact periodicity).
        jitter: feature-point jitter in [0, 1] of a cell.
        warp: optional periodic (dy, dx) displacement fields in pixels, each (res, res).

    Returns:
        dict with ``f1``, ``f2`` (res, res) distances to the nearest / second-nearest feature point in units of
        one cell, ``id`` (res, res) long index of the nearest cell in ``[0, cells_y*cells_x)``, ``n`` the cell count.
    """
    cells_x = cells_y if cells_x is None else cells_x
    cells_y, cells_x = scaled_count(cells_y), scaled_count(cells_x)
    y, x = pixel_coords(res)
    if warp is not None:
        y, x = y + warp[0], x + warp[1]
    u = x * (cells_x / res)
    v = y * (cells_y / res)
    ci, cj = torch.floor(u), torch.floor(v)
    jit = (torch.rand(2, cells_y, cells_x, generator=g) - 0.5) * jitter + 0.5
    off = torch.tensor([-1.0, 0.0, 1.0])
    ni = (ci[None, None] + off[None, :, None, None]).expand(3, 3, *u.shape)   # [dj, di, H, W]
    nj = (cj[None, None] + off[:, None, None, None]).expand(3, 3, *u.shape)
    mi = torch.remainder(ni, cells_x).long()
    mj = torch.remainder(nj, cells_y).long()
    idx = (mj * cells_x + mi).reshape(9, *u.shape)
    jf = jit.reshape(2, -1)
    px = ni.reshape(9, *u.shape) + jf[0][idx]
    py = nj.reshape(9, *u.shape) + jf[1][idx]
    d2 = (u[None] - px) ** 2 + (v[None] - py) ** 2
    m1, arg = d2.min(0)
    d2.scatter_(0, arg[None], float("inf"))
    m2 = d2.min(0).values
    f1, f2 = m1.sqrt(), m2.sqrt()
    best = idx.gather(0, arg[None])[0]
    return {"f1": f1, "f2": f2, "id": best, "n": cells_x * cells_y}


# -- strokes (creases, scratches, veins) ----------------------------------------------------------------
def draw_strokes(res: int, start: torch.Tensor, end: torch.Tensor, width: torch.Tensor, depth: torch.Tensor,
                 taper_pow: float = 0.7, width_taper: float = 0.6, sum_weight: float = 0.0,
                 warp: tuple[torch.Tensor, torch.Tensor] | None = None, max_elems: int = 1 << 22,
                 t_range: torch.Tensor | None = None) -> torch.Tensor:
    """Rasterise K straight strokes with Gaussian cross-sections onto the torus.

    Each stroke ``k`` contributes ``depth[k] * taper(t) * exp(-(d / w(t))**2)`` where ``d`` is the pixel's
    distance to the segment, ``t`` in [0, 1] its position along it, ``taper(t) = (4t(1-t))**taper_pow`` and
    ``w(t) = width[k] * (1 - width_taper + width_taper * taper)``. Contributions combine as the maximum over
    strokes plus ``sum_weight`` times their sum (crossings get darker). Only a window around the strokes is
    evaluated (vectorised over strokes), with wrapped pixel indices, so strokes cross the tile border
    seamlessly.

    Args:
        res: map size in pixels.
        start, end: (K, 2) end points (y, x) in pixels (any real values; positions wrap). A stroke's extent
            plus margin should stay below the tile size (longer ones are clipped to one tile period).
        width, depth: (K,) Gaussian width in pixels and peak value.
        warp: optional periodic (dy, dx) displacement fields in pixels, (res, res) each, bending the strokes;
            their magnitude is added to the window margin.
        max_elems: memory bound of one vectorised chunk (strokes x window pixels).
        t_range: optional (K, 2) range of the taper parameter covered by each segment (default [0, 1]), so
            a polyline can be drawn as K segments sharing one taper (see :func:`polyline_segments`).

    Returns:
        (res, res) accumulated stroke field (>= 0).
    """
    K = start.shape[0]
    flat_max = torch.zeros(res * res)
    flat_sum = torch.zeros(res * res)
    if K == 0:
        return flat_max.view(res, res)
    wmax = 0.0
    if warp is not None:
        wmax = float(max(warp[0].abs().max(), warp[1].abs().max()))
        wy, wx = warp[0].reshape(-1), warp[1].reshape(-1)
    margin = 3.0 * width + wmax + 1.0
    lo = torch.minimum(start, end) - margin[:, None]
    hi = torch.maximum(start, end) + margin[:, None]
    o = torch.floor(lo).long()                                         # (K, 2) window origin
    size = (torch.ceil(hi).long() - o).clamp(max=res)                  # (K, 2)
    d = end - start
    length = torch.sqrt((d * d).sum(-1)).clamp(min=1e-6)
    tdir = d / length[:, None]
    order = torch.argsort(size[:, 0] * size[:, 1])
    i = 0
    while i < K:
        # chunk of strokes with similar window sizes, bounded in memory
        sy, sx = size[order[min(i + 63, K - 1)]].tolist()
        j = min(K, i + max(1, min(64, max_elems // max(1, sy * sx))))
        idx_k = order[i:j]
        sy, sx = size[idx_k].amax(0).tolist()
        ay, ax = torch.arange(sy), torch.arange(sx)
        gy = o[idx_k, 0:1] + ay[None]                                   # (k, sy) unwrapped rows
        gx = o[idx_k, 1:2] + ax[None]
        flat = (torch.remainder(gy, res)[:, :, None] * res + torch.remainder(gx, res)[:, None, :])
        py = (gy.float() + 0.5)[:, :, None] - start[idx_k, 0, None, None]
        px = (gx.float() + 0.5)[:, None, :] - start[idx_k, 1, None, None]
        if warp is not None:
            py = py + wy[flat]
            px = px + wx[flat]
        ty, tx = tdir[idx_k, 0, None, None], tdir[idx_k, 1, None, None]
        L = length[idx_k, None, None]
        along = py * ty + px * tx
        across = -py * tx + px * ty
        t = (along / L).clamp(0, 1)
        over = along - t * L
        if t_range is not None:
            t0, t1 = t_range[idx_k, 0, None, None], t_range[idx_k, 1, None, None]
            t = t0 + t * (t1 - t0)
        taper = (4 * t * (1 - t)).clamp(min=0) ** taper_pow
        ww = width[idx_k, None, None] * (1 - width_taper + width_taper * taper)
        prof = depth[idx_k, None, None] * taper * torch.exp(-(across * across + over * over) / (ww * ww + 1e-12))
        # windows larger than a stroke's own extent can wrap onto themselves only when clipped to res,
        # in which case each pixel still appears once per stroke (size <= res)
        flat_max.scatter_reduce_(0, flat.reshape(-1), prof.reshape(-1), "amax", include_self=True)
        if sum_weight:
            flat_sum.index_add_(0, flat.reshape(-1), prof.reshape(-1))
        i = j
    return (flat_max + sum_weight * flat_sum).view(res, res)


def polyline_segments(res: int, start: torch.Tensor, end: torch.Tensor, warp: tuple[torch.Tensor, torch.Tensor],
                      nseg: int = 4):
    """Bend K straight strokes into polylines of ``nseg`` segments displaced by a periodic warp field.

    Args:
        res: map size.
        start, end: (K, 2) end points (y, x) in pixels.
        warp: periodic (dy, dx) displacement fields (res, res), sampled (nearest pixel, wrapped) at the
            polyline vertices.
        nseg: segments per stroke.

    Returns:
        (seg_start, seg_end, t_range, owner): (K*nseg, 2) segment end points, (K*nseg, 2) taper parameter
        range of each segment and (K*nseg,) index of the stroke it belongs to.
    """
    K = start.shape[0]
    ts = torch.linspace(0, 1, nseg + 1)
    pts = start[:, None, :] + (end - start)[:, None, :] * ts[None, :, None]         # (K, nseg+1, 2)
    iy = torch.remainder(torch.floor(pts[..., 0]).long(), res)
    ix = torch.remainder(torch.floor(pts[..., 1]).long(), res)
    pts = pts - torch.stack([warp[0][iy, ix], warp[1][iy, ix]], -1)
    seg_start = pts[:, :-1].reshape(-1, 2)
    seg_end = pts[:, 1:].reshape(-1, 2)
    t_range = torch.stack([ts[:-1], ts[1:]], -1)[None].expand(K, nseg, 2).reshape(-1, 2)
    owner = torch.arange(K)[:, None].expand(K, nseg).reshape(-1)
    return seg_start, seg_end, t_range, owner
