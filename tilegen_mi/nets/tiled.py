"""Tiled synthesis: generator output of any size in bounded memory, equal to the untiled maps.

The generator (:mod:`tilegen_mi.nets.generator`) is fully convolutional and every op wraps around, so an
output pixel depends only on a bounded neighbourhood of the (phase-aligned) inputs: the pattern (conditional
models) or the tiled learned constant plus the spatial latent (unconditional models), and the per-layer noise
maps. :func:`synthesize_tiled` computes each output tile from periodic crops of those inputs, grown by a
``margin`` on every side, and keeps the centre; the rest of a crop is wrong only because the crop's own wrap
around is not the image's. Crop offsets and margins are multiples of :func:`tile_quantum`, so every layer of
a crop sees the same sub-pixel phases (the same stride-2 grids of the encoder, the same start-grid cells) as
the whole-image run, and the kept centre equals :meth:`TileGenerator.synthesis` to float rounding.

**Receptive field** (:func:`receptive_radius`). Count, for a crop of the inputs, how many pixels at each
border are wrong (the crop's wrap-around reaches them), going forward through the layers, in units of the
current layer's pixels: a 3x3 conv adds 1, a 1x1 conv adds 0, periodic bilinear 2x upsampling maps d to
2d + 1, a stride-2 3x3 conv maps d to ceil((d + 1) / 2), a 2x2 average pool to ceil(d / 2), a concatenation
or sum takes the larger. The encoder's residual down blocks (3x3, stride-2 3x3 | pool + 1x1) therefore hold
d at 1-2 pixels however deep they go, and the cost is in the up path: every upsampling more than doubles d.

* shipped tile/leather (res 64, encoder 64 -> 4, U-Net 4 -> 16, two synthesis blocks 16 -> 64):
  encoder bottom 2, U-Net 2 -> 7 -> 17, out conv 18, blocks 18 -> 39 -> 81 output pixels;
  margin = 81 rounded up to the total stride 16: **96**.
* shipped stone/metal (res 64, start grid 4, four synthesis blocks): 0 -> 3 -> 9 -> 21 -> 45 output
  pixels; margin = 45 rounded up to the synthesis stride 16: **48**.

A tile of ``t`` pixels then costs a crop of ``t + 2 margin``; 512-pixel tiles spend (704/512)^2 = 1.9x
(tile model) and (608/512)^2 = 1.4x (stone) of the untiled arithmetic.

**Memory** (:func:`estimate_synthesis_bytes`, :func:`estimate_tiled_bytes`, :func:`choose_tile`): the peak
of a no-grad synthesis is dominated by the last (full-resolution) block, where the input of the upsampling
conv, its upsampled and style-scaled copies, the padded copy and the output are alive together; the estimate
walks the layers in the order the code runs them and sums the tensors alive at each step.
"""
from __future__ import annotations

import math
import os
from typing import Callable, Optional, Sequence

import torch

from ..errors import InputError

__all__ = ["synthesize_tiled", "receptive_radius", "tile_quantum", "default_margin", "estimate_synthesis_bytes",
           "estimate_tiled_bytes", "available_memory_bytes", "choose_tile"]

OUT_DTYPES = (torch.float32, torch.float16, torch.uint8)


# ------------------------------------------------------------------------------------------------
# geometry
# ------------------------------------------------------------------------------------------------
def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def receptive_radius(G) -> int:
    """Output pixels at each border of a crop that the crop's wrap-around corrupts (see the module doc).

    Args:
        G: a :class:`~tilegen_mi.nets.generator.TileGenerator` (or its ``GeneratorConfig``).

    Returns:
        The radius in output pixels: an output pixel depends only on inputs within this distance.
    """
    cfg = getattr(G, "cfg", G)

    def up(d):  # periodic bilinear 2x: out[2i] mixes x[i-1], x[i]; out[2i+1] mixes x[i], x[i+1]
        return 2 * d + 1

    def conv(d, k=3):
        return d + k // 2

    d = 0
    if cfg.conditional:
        feats = []
        for _ in range(cfg.n_down):  # ResDown: conv3x3 -> conv3x3/2 | avg-pool -> conv1x1
            feats.append(d)
            d = max(_ceil_div(conv(d) + 1, 2), _ceil_div(d, 2))
        r, k = cfg.enc_bottom, 1
        while r < cfg.start_res:  # U-Net step: upsample, conv, concatenate the encoder feature, conv
            d = conv(max(conv(up(d)), feats[-k]))
            r, k = 2 * r, k + 1
        d = conv(d)  # encoder output conv
    skip = None
    for _ in range(cfg.n_up):  # block: upsampling conv, conv, ToMaps (1x1) + upsampled skip
        d = conv(conv(up(d)))
        skip = d if skip is None else max(d, up(skip))
    return int(skip)


def tile_quantum(G) -> int:
    """Tile offsets, sizes and margins are multiples of this many output pixels: the total stride of the
    conditional encoder (``cfg.total_stride``), the synthesis stride ``2**n_up`` for unconditional models."""
    return int(G.cfg.total_stride if G.cfg.conditional else 2 ** G.cfg.n_up)


def default_margin(G) -> int:
    """:func:`receptive_radius` rounded up to a multiple of :func:`tile_quantum` (96 tile, 48 stone)."""
    q = tile_quantum(G)
    return _ceil_div(receptive_radius(G), q) * q


def _hw(size) -> tuple[int, int]:
    return (int(size), int(size)) if isinstance(size, int) else (int(size[0]), int(size[1]))


def _check_tile_margin(G, tile, margin, check_radius: bool = True) -> tuple[int, int]:
    q = tile_quantum(G)
    if isinstance(tile, bool) or not isinstance(tile, int) or tile <= 0 or tile % q:
        raise InputError(f"tile: must be a positive multiple of {q} pixels for this model, got {tile!r}; "
                         f"pass e.g. tile={max(q, (int(tile) // q) * q) if isinstance(tile, int) else 512}")
    if margin is None:
        margin = default_margin(G)
    if isinstance(margin, bool) or not isinstance(margin, int) or margin < 0 or margin % q:
        raise InputError(f"margin: must be a non-negative multiple of {q} pixels, got {margin!r}; "
                         f"leave it None for the default {default_margin(G)}")
    if check_radius and margin < receptive_radius(G):
        raise InputError(f"margin: {margin} is below the receptive radius {receptive_radius(G)} of this model, "
                         f"tiles would differ from the untiled maps; leave it None for {default_margin(G)}")
    return tile, margin


# ------------------------------------------------------------------------------------------------
# periodic crops and writes
# ------------------------------------------------------------------------------------------------
def _crop(x: torch.Tensor, y0: int, x0: int, h: int, w: int, step: int = 1) -> torch.Tensor:
    """Rows y0, y0 + step, ... (h of them) and likewise columns of the periodic (..., H, W) tensor."""
    H, W = x.shape[-2:]
    rows = (y0 + step * torch.arange(h, device=x.device)) % H
    cols = (x0 + step * torch.arange(w, device=x.device)) % W
    return x.index_select(-2, rows).index_select(-1, cols)


def _segments(start: int, n: int, size: int):
    """Split the periodic range [start, start + n) (n <= size) into (dst, src, length) pieces."""
    start %= size
    first = min(n, size - start)
    return [(start, 0, first)] + ([(0, first, n - first)] if n > first else [])


def _store(out: torch.Tensor, b: int, tile: torch.Tensor, y0: int, x0: int) -> None:
    """Write tile (C, h, w) into out[b] at the periodic position (y0, x0), converting to out's dtype."""
    if out.dtype == torch.uint8:
        tile = torch.round(tile * 255.0)
    tile = tile.to(out.dtype)
    H, W = out.shape[-2:]
    for dy, sy, ly in _segments(y0, tile.shape[-2], H):
        for dx, sx, lx in _segments(x0, tile.shape[-1], W):
            out[b, :, dy:dy + ly, dx:dx + lx] = tile[:, sy:sy + ly, sx:sx + lx]


# ------------------------------------------------------------------------------------------------
# tiled synthesis
# ------------------------------------------------------------------------------------------------
@torch.no_grad()
def synthesize_tiled(G, ws: torch.Tensor, pattern: Optional[torch.Tensor] = None,
                     noise: Optional[list] = None, size: int | Sequence[int] | None = None,
                     tile: Optional[int] = 512, margin: Optional[int] = None, phase: Optional[torch.Tensor] = None,
                     out: Optional[torch.Tensor] = None, dtype: torch.dtype = torch.float32,
                     generator: Optional[torch.Generator] = None,
                     progress: Optional[Callable[[int, int], None]] = None, _check_margin: bool = True
                     ) -> torch.Tensor:
    """``G.synthesis(ws, pattern, noise, size, phase)`` computed in overlapping tiles, in bounded memory.

    Each output tile is computed from periodic crops of the phase-aligned inputs grown by ``margin`` pixels
    on every side (the pattern, or the tiled constant and spatial latent; every noise map at its layer's
    resolution); the centre is kept. The phase of phase-aligned models is computed once, on the whole
    pattern (or taken from ``phase``). The result equals the untiled maps to float rounding (max abs
    difference ~1e-6) and is exactly periodic in the same way. Runs under ``torch.no_grad()``: no gradients
    flow through it (use :meth:`~tilegen_mi.nets.generator.TileGenerator.synthesis` for optimisation).

    Memory: the full-size inputs (pattern, noise: 1 channel per map) and the output buffer, plus one crop of
    ``tile + 2 margin`` pixels through the network (:func:`estimate_tiled_bytes`; :func:`choose_tile` picks
    ``tile`` for a memory budget).

    Args:
        G: the generator.
        ws: (B, num_ws, w_dim) or (B, w_dim) style vectors.
        pattern: (B or 1, 1, H, W) in [0, 1] for conditional models (H, W multiples of ``cfg.total_stride``).
        noise: list from ``G.make_noise(B, size)`` (or None: drawn with ``generator``, same as
            ``G.make_noise``).
        size: output size (H, W) or an int for unconditional models (multiples of ``cfg.res``); ignored for
            conditional models.
        tile: tile edge in output pixels, a multiple of :func:`tile_quantum` (16 for the shipped models);
            edge tiles are cut to the image. None, or a tile covering the image, runs ``G.synthesis`` once.
        margin: crop margin in output pixels, a multiple of :func:`tile_quantum`, at least
            :func:`receptive_radius`; default :func:`default_margin` (96 for tile/leather, 48 for stone/metal).
        phase: phase-aligned models: (B, 2) or (1, 2) integer phase; default ``G.pattern_phase``.
        out: optional preallocated (B, C, H, W) tensor (float32, float16 or uint8) to write into.
        dtype: dtype of the returned buffer when ``out`` is None: float32, float16 (values in [0, 1]) or
            uint8 (round(255 x)).
        generator: random generator for noise drawn here.
        progress: called as ``progress(done_tiles, total_tiles)`` after each tile.

    Returns:
        ``out`` (or a new tensor): (B, C, H, W) maps, albedo RGB (linear), height, roughness(, metallic),
        in [0, 1] (float) or [0, 255] (uint8).
    """
    ws, pattern, noise, size = G.check_synthesis_inputs(ws, pattern, noise, size, generator=generator)
    b, (H, W), C = ws.shape[0], size, G.cfg.out_channels
    out = _output_buffer(out, dtype, (b, C, H, W), ws.device)
    tile = max(H, W) if tile is None else tile
    tile, margin = _check_tile_margin(G, tile, margin, _check_margin)
    if tile >= H and tile >= W:
        x = G.synthesis(ws, pattern, noise, size, phase)
        for i in range(b):
            _store(out, i, x[i], 0, 0)
        return out
    aligned = G.phase_aligned
    if aligned:
        phase = G.resolve_phase(phase, pattern, noise, b)
    else:
        phase = torch.zeros(b, 2, dtype=torch.int64)
    ph = [(int(phase[i, 0]), int(phase[i, 1])) for i in range(b)]
    strides = G.layer_noise_strides()
    scales = [H // n.shape[-2] for n in noise]  # output pixels per noise pixel (1: full-resolution field)
    starts = [(y, x) for y in range(0, H, tile) for x in range(0, W, tile)]
    for done, (y0, x0) in enumerate(starts, 1):
        th, tw = min(tile, H - y0), min(tile, W - x0)
        cy, cx, ch, cw = y0 - margin, x0 - margin, th + 2 * margin, tw + 2 * margin

        def crop(t, i, scale=1, step=1):
            return _crop(t[i:i + 1], (cy + ph[i][0]) // scale, (cx + ph[i][1]) // scale, ch // scale // step,
                         cw // scale // step, step)

        pat = torch.cat([crop(pattern, i) for i in range(b)]) if pattern is not None else None
        nz = [torch.cat([crop(n, i, sc, f // sc) for i in range(b)]) for n, sc, f in zip(noise, scales, strides)]
        x = G.synthesis_network(ws, pat, nz, (ch, cw), None if G.cfg.conditional else (cy, cx))
        del pat, nz
        for i in range(b):
            _store(out, i, x[i, :, margin:margin + th, margin:margin + tw], y0 + ph[i][0], x0 + ph[i][1])
        del x
        if progress is not None:
            progress(done, len(starts))
    return out


def _output_buffer(out, dtype, shape, device) -> torch.Tensor:
    if out is None:
        if dtype not in OUT_DTYPES:
            raise InputError(f"dtype: must be torch.float32, torch.float16 or torch.uint8, got {dtype}")
        return torch.empty(shape, dtype=dtype, device=device)
    if tuple(out.shape) != tuple(shape):
        raise InputError(f"out: expected a tensor of shape {tuple(shape)}, got {tuple(out.shape)}")
    if out.dtype not in OUT_DTYPES:
        raise InputError(f"out: dtype must be float32, float16 or uint8, got {out.dtype}")
    return out


# ------------------------------------------------------------------------------------------------
# memory estimates
# ------------------------------------------------------------------------------------------------
class _Peak:
    """Largest sum of simultaneously live tensor sizes (in elements) seen over the steps of a forward."""

    def __init__(self):
        self.peak = 0

    def at(self, *sizes: int) -> None:
        self.peak = max(self.peak, sum(sizes))

    def conv(self, kept: int, cin: int, cout: int, h: int, w: int, k: int = 3, stride: int = 1,
             act: bool = True) -> int:
        """Circular conv of an input (cin, h, w) (counted in ``kept``): padded copy + output, then the bias
        and activation temporaries. Returns the output size."""
        p = k // 2
        y = cout * (h // stride) * (w // stride)
        self.at(kept, cin * (h + 2 * p) * (w + 2 * p), y)
        self.at(kept, (4 if act else 2) * y)
        return y

    def styled(self, kept: int, cin: int, cout: int, h: int, w: int, up: bool) -> int:
        """Modulated 3x3 conv (+ noise, bias, activation) producing (cout, h, w); with ``up`` the input is
        (cin, h/2, w/2) and is upsampled first (padded input -> interpolated copy -> style-scaled copy)."""
        s, y = cin * h * w, cout * h * w
        if up:
            u = cin * (h + 4) * (w + 4)
            self.at(kept, cin * (h // 2 + 2) * (w // 2 + 2), u)
            self.at(kept, u, s)
        self.at(kept, s, cin * (h + 2) * w, cin * (h + 2) * (w + 2))  # style-scaled, row-padded, padded
        self.at(kept, s, cin * (h + 2) * (w + 2), y)                  # conv output
        self.at(kept, s, 2 * y)                                       # demodulated copy
        self.at(kept, 4 * y)                                          # noise, bias, activation
        return y

    def to_maps(self, kept: int, cin: int, cout: int, h: int, w: int, skip: int) -> int:
        """ToMaps 1x1 of (cin, h, w) plus the upsampled skip (cout, h/2, w/2) (both counted in ``kept``)."""
        s, y = cin * h * w, cout * h * w
        self.at(kept, s, y)
        self.at(kept, y, cout * (h // 2 + 2) * (w // 2 + 2), cout * (h + 4) * (w + 4)) if skip else None
        self.at(kept, 3 * y)
        return y


def _network_peak(G, h: int, w: int, kept: int) -> int:
    """Peak live elements (one sample) of ``G.synthesis_network`` on an (h, w) output crop, ``kept``
    elements (inputs held by the caller) live throughout. Follows the allocation order of the code."""
    cfg, pk = G.cfg, _Peak()
    lv = lambda r: (h * r // cfg.res, w * r // cfg.res)  # noqa: E731  feature size at training size r
    if cfg.conditional:
        r = cfg.res
        fh, fw = lv(r)
        pk.at(kept, 2 * fh * fw)  # pattern * 2 - 1
        x = pk.conv(kept + fh * fw, 1, cfg.channels(r), fh, fw, k=1)
        feats = []
        for _ in range(cfg.n_down):  # ResDown: conv3x3, conv3x3/2 | pool, 1x1; feats stay alive
            feats.append(x)
            fh, fw = lv(r)
            cin, cout = cfg.channels(r), cfg.channels(r // 2)
            y1 = pk.conv(kept + sum(feats), cin, cin, fh, fw)
            y2 = pk.conv(kept + sum(feats) + y1, cin, cout, fh, fw, stride=2)
            pk.at(kept + sum(feats), 2 * y2 + cin * fh * fw // 4, 2 * y2)
            x, r = y2, r // 2
        k = 1
        while r < cfg.start_res:  # U-Net step
            fh, fw = lv(2 * r)
            u = cfg.channels(r) * fh * fw
            pk.at(kept + sum(feats) + x, cfg.channels(r) * (fh // 2 + 2) * (fw // 2 + 2), u)
            y = pk.conv(kept + sum(feats) + x + u, cfg.channels(r), cfg.channels(2 * r), fh, fw)
            pk.at(kept + sum(feats), y, 2 * y)  # concatenation
            x = pk.conv(kept + sum(feats) + 2 * y, 2 * cfg.channels(2 * r), cfg.channels(2 * r), fh, fw)
            r, k = 2 * r, k + 1
        fh, fw = lv(r)
        x = pk.conv(kept + x, cfg.channels(r), cfg.channels(r), fh, fw)
    else:
        r = cfg.start_res
        fh, fw = lv(r)
        x = cfg.channels(r) * fh * fw
        pk.at(kept, 3 * x)  # constant crop, latent projection, sum
    skip = 0
    for _ in range(cfg.n_up):
        cin, cout = cfg.channels(r), cfg.channels(2 * r)
        r *= 2
        fh, fw = lv(r)
        y = pk.styled(kept + x + skip, cin, cout, fh, fw, up=True)
        x = pk.styled(kept + y + skip, cout, cout, fh, fw, up=False)
        skip = pk.to_maps(kept + x + skip, cout, cfg.out_channels, fh, fw, skip)
    pk.at(kept, x, 3 * skip)  # output activation (tanh, scale, shift, clamp)
    return pk.peak


def _noise_elems(G, size) -> int:
    return sum(c * h * w for c, h, w in G.noise_shapes(size))


def estimate_synthesis_bytes(G, size: int | Sequence[int], batch: int = 1) -> int:
    """Estimated peak bytes of one untiled no-grad ``G.synthesis(ws, pattern, size=size)`` (noise drawn
    inside, output included, the caller's pattern not): the largest set of simultaneously live float32
    activations, walking the layers in the order they run (4096^2: 6.9 GiB tile, 6.8 GiB stone;
    measured peak RSS growth is ~1.15x the estimate at 1024^2-2048^2).

    Args:
        G: the generator.
        size: output size, int or (H, W).
        batch: batch size B.

    Returns:
        Bytes (int).
    """
    h, w = _hw(size)
    nz = _noise_elems(G, (h, w))
    if G.phase_aligned:
        # phase: float64 filtered copies of the pattern; then rolled pattern and noise stay alive
        start = nz + 8 * h * w
        kept = nz + h * w
    else:
        start, kept = 0, nz
    c = G.cfg.out_channels * h * w
    end = kept + 2 * c + (c if G.phase_aligned else 0)
    return 4 * batch * max(start, _network_peak(G, h, w, kept), end)


def estimate_tiled_bytes(G, size: int | Sequence[int], tile: int, batch: int = 1, margin: Optional[int] = None,
                         dtype: torch.dtype = torch.float32) -> int:
    """Estimated peak bytes of :func:`synthesize_tiled` with noise drawn inside and a new output buffer of
    ``dtype``: full-size noise and output, plus one crop of ``tile + 2 margin`` through the network.
    Equals :func:`estimate_synthesis_bytes` when ``tile`` covers the image (one untiled run)."""
    h, w = _hw(size)
    if tile >= h and tile >= w:
        return estimate_synthesis_bytes(G, size, batch) + batch * G.cfg.out_channels * h * w * _itemsize(dtype)
    margin = default_margin(G) if margin is None else margin
    ch, cw = min(tile, h) + 2 * margin, min(tile, w) + 2 * margin
    nz = _noise_elems(G, (h, w))
    # crops: the pattern, every noise entry at the resolution of the layer it feeds
    crop_in = (ch * cw if G.cfg.conditional else 0) + sum(
        c * (ch // f) * (cw // f) for (c, _, _), f in zip(G.noise_shapes((h, w)), G.layer_noise_strides()))
    start = nz + (8 * h * w if G.phase_aligned else 0)
    c = G.cfg.out_channels
    net = _network_peak(G, ch, cw, nz + crop_in) + 2 * c * ch * cw
    out = batch * c * h * w * _itemsize(dtype)
    return out + 4 * batch * max(start, net)


def _itemsize(dtype: torch.dtype) -> int:
    return torch.empty((), dtype=dtype).element_size()


def _read_int(path: str) -> Optional[int]:
    try:
        with open(path) as f:
            txt = f.read().strip()
        return int(txt) if txt.isdigit() else None
    except OSError:
        return None


def available_memory_bytes() -> int:
    """Bytes this process can still allocate: the least of ``MemAvailable`` (/proc/meminfo, else
    ``os.sysconf`` free pages), the cgroup v2 limit minus its usage, and the address-space limit
    (``ulimit -v``) minus the current virtual size."""
    avail = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail.append(int(line.split()[1]) * 1024)
    except OSError:
        pass
    if not avail:
        try:
            avail.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            avail.append(8 << 30)
    limit, used = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if limit is not None and used is not None:
        avail.append(max(0, limit - used))
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY:
            with open("/proc/self/statm") as f:
                vsize = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            avail.append(max(0, soft - vsize))
    except (ImportError, OSError, ValueError):
        pass
    return int(min(avail))


def choose_tile(G, size: int | Sequence[int], budget_bytes: Optional[int] = None, batch: int = 1,
                fraction: float = 0.5, margin: Optional[int] = None, dtype: torch.dtype = torch.float32) -> int:
    """Largest tile edge whose :func:`estimate_tiled_bytes` fits ``budget_bytes``.

    Args:
        G: the generator.
        size: output size, int or (H, W).
        budget_bytes: memory budget; default ``fraction`` of :func:`available_memory_bytes`.
        batch, margin, dtype: as for :func:`synthesize_tiled`.
        fraction: share of the available memory used when ``budget_bytes`` is None, in (0, 1].

    Returns:
        ``max(H, W)`` (one untiled run) when the untiled synthesis fits, else a multiple of
        :func:`tile_quantum` no smaller than it.

    Raises:
        InputError: when not even the smallest tile fits (the full-size noise and output alone exceed it).
    """
    h, w = _hw(size)
    G.check_size((h, w))
    if budget_bytes is None:
        if not 0 < fraction <= 1:
            raise InputError(f"fraction: must be in (0, 1], got {fraction}")
        budget_bytes = int(fraction * available_memory_bytes())
    if budget_bytes <= 0:
        raise InputError(f"budget_bytes: must be positive, got {budget_bytes}")
    full = max(h, w)
    if estimate_tiled_bytes(G, (h, w), full, batch, margin, dtype) <= budget_bytes:
        return full
    q = tile_quantum(G)
    for t in range((full - 1) // q * q, 0, -q):
        if estimate_tiled_bytes(G, (h, w), t, batch, margin, dtype) <= budget_bytes:
            return t
    need = estimate_tiled_bytes(G, (h, w), q, batch, margin, dtype)
    raise InputError(f"budget_bytes: {budget_bytes / 2**30:.2f} GiB is too small for a {h}x{w} output (needs at "
                     f"least {need / 2**30:.2f} GiB); raise the budget or use a smaller size")
