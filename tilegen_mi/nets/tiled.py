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

The memory this costs, and the tile for a memory budget, are modelled in :mod:`tilegen_mi.nets.memory`.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence

import torch

from ..errors import InputError

__all__ = ["synthesize_tiled", "receptive_radius", "tile_quantum", "default_margin"]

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
    ``tile + 2 margin`` pixels through the network (:func:`~tilegen_mi.nets.memory.estimate_tiled_bytes`;
    :func:`~tilegen_mi.nets.memory.choose_tile` picks ``tile`` for a memory budget).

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
