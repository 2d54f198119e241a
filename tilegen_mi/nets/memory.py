"""The memory model of synthesis: peak bytes of an untiled or a tiled run, and the tile for a budget.

:func:`estimate_synthesis_bytes` (one untiled run) and :func:`estimate_tiled_bytes` (tiled synthesis,
:func:`~tilegen_mi.nets.tiled.synthesize_tiled`): the peak of a no-grad synthesis is dominated by the last
(full-resolution) block, where the input of the upsampling conv, its upsampled and style-scaled copies, the
padded copy and the output are alive together; the estimate walks the layers in the order the code runs them
and sums the tensors alive at each step. :func:`choose_tile` picks the largest tile whose estimate fits a
budget (by default a fraction of :func:`~tilegen_mi.system.memory.available_memory_bytes`).
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch

from ..errors import InputError
from ..system.memory import available_memory_bytes
from .tiled import default_margin, tile_quantum

__all__ = ["estimate_synthesis_bytes", "estimate_tiled_bytes", "choose_tile"]


def _hw(size) -> tuple[int, int]:
    return (int(size), int(size)) if isinstance(size, int) else (int(size[0]), int(size[1]))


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
    """Estimated peak bytes of :func:`~tilegen_mi.nets.tiled.synthesize_tiled` with noise drawn inside and a
    new output buffer of ``dtype``: full-size noise and output, plus one crop of ``tile + 2 margin`` through
    the network.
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


def choose_tile(G, size: int | Sequence[int], budget_bytes: Optional[int] = None, batch: int = 1,
                fraction: float = 0.5, margin: Optional[int] = None, dtype: torch.dtype = torch.float32) -> int:
    """Largest tile edge whose :func:`estimate_tiled_bytes` fits ``budget_bytes``.

    Args:
        G: the generator.
        size: output size, int or (H, W).
        budget_bytes: memory budget; default ``fraction`` of :func:`~tilegen_mi.system.memory.available_memory_bytes`.
        batch, margin, dtype: as for :func:`~tilegen_mi.nets.tiled.synthesize_tiled`.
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
