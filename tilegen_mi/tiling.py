"""Tiling checks: how much a wrap-around (or tile-boundary) seam stands out from the interior.

All take (B, C, H, W) tensors in any range; about 1 means the seam looks like any other pixel pair, clearly
more means a visible seam. The exact (algebraic) check of a generator is ``max |G(tiled) - tiled(G)|``;
these measure what the eye sees.
"""
from __future__ import annotations

import torch

from .maps.color import luminance
from .shapes import check_shape

__all__ = ["seam_ratio", "channel_seam_ratios", "block_seam_ratios", "seam_score", "band_amplitudes",
           "boundary_band", "period_correlation"]


def seam_ratio(x: torch.Tensor) -> float:
    """Tileability check of (B, C, H, W) maps: mean |jump| across the wrap-around seams divided by the
    mean |difference| of neighbouring interior pixels. About 1 for a periodic map (the seam looks like
    any other pixel pair); much larger when the opposite edges do not match."""
    x = x.detach().float()
    seam = torch.cat([(x[..., :, 0] - x[..., :, -1]).abs().flatten(), (x[..., 0, :] - x[..., -1, :]).abs().flatten()])
    inner = torch.cat([(x[..., :, 1:] - x[..., :, :-1]).abs().flatten(), (x[..., 1:, :] - x[..., :-1, :]).abs().flatten()])
    return float(seam.mean() / inner.mean().clamp_min(1e-12))


def band_amplitudes(x: torch.Tensor) -> torch.Tensor:
    """Relative amplitudes of the lowest spatial frequency of a periodic map, differentiable.

    For (B, 3, H, W) maps (luminance, Rec. 709 weights) or (B, 1, H, W): the amplitude of the Fourier
    component of one period per tile along x and along y, ``2 |F(k)| / (H W)``, divided by the mean.

    Returns:
        (B, 2) tensor: (along x, along y).
    """
    lum = luminance(x)[:, 0] if x.shape[1] == 3 else x.mean(1)
    h, w = lum.shape[-2:]
    ang_x = 2 * torch.pi * torch.arange(w, dtype=lum.dtype, device=lum.device) / w
    ang_y = 2 * torch.pi * torch.arange(h, dtype=lum.dtype, device=lum.device) / h
    px, py = lum.mean(1), lum.mean(2)  # (B, W) column means, (B, H) row means
    ax = torch.sqrt((px * ang_x.cos()).mean(1) ** 2 + (px * ang_x.sin()).mean(1) ** 2 + 1e-12) * 2
    ay = torch.sqrt((py * ang_y.cos()).mean(1) ** 2 + (py * ang_y.sin()).mean(1) ** 2 + 1e-12) * 2
    return torch.stack([ax, ay], 1) / lum.mean((1, 2)).abs().clamp_min(1e-6).unsqueeze(1)


def boundary_band(x: torch.Tensor) -> float:
    """How strongly a tiled map shows a band at the tile boundaries: the larger of the lowest-frequency
    relative amplitudes of :func:`band_amplitudes` (one period per tile along x, along y), max over the
    batch. A brightness gradient across a photo baked into a periodic albedo becomes exactly this
    component (dark on one side, bright on the other, so a step at every tile boundary); 0.03 (3 % of the
    mean) is hardly visible."""
    return float(band_amplitudes(x.detach().float()).max())


def channel_seam_ratios(x: torch.Tensor) -> torch.Tensor:
    """Per channel: mean |wrap-around neighbour difference| / mean |interior neighbour difference|.

    Averaged over the batch and both axes; about 1 for a periodic map, much larger for a non-periodic one.
    """
    out = []
    for ax in (2, 3):
        n = x.shape[ax]
        seam = (x.narrow(ax, 0, 1) - x.narrow(ax, n - 1, 1)).abs().mean(dim=(0, 2, 3))
        inner = (x.narrow(ax, 1, n - 1) - x.narrow(ax, 0, n - 1)).abs().mean(dim=(0, 2, 3))
        out.append(seam / (inner + 1e-6))
    return torch.stack(out).amax(0)


def block_seam_ratios(x: torch.Tensor, period: int) -> dict:
    """Neighbour-difference ratios: wrap seam and internal period boundaries vs interior (1 = seamless)."""
    dx = (x - torch.roll(x, 1, 3)).abs().mean(dim=(0, 1, 2))  # dx[j] = |x[j] - x[j-1]|, j=0 is the seam
    dy = (x - torch.roll(x, 1, 2)).abs().mean(dim=(0, 1, 3))
    w, h = dx.shape[0], dy.shape[0]
    inner_x = torch.tensor([j for j in range(1, w) if j % period])
    inner_y = torch.tensor([i for i in range(1, h) if i % period])
    interior = float(torch.cat([dx[inner_x], dy[inner_y]]).mean())
    seam = float(torch.stack([dx[0], dy[0]]).mean())
    bounds = float(torch.cat([dx[period::period], dy[period::period]]).mean())
    return {"wrap_seam_ratio": round(seam / interior, 4), "block_boundary_ratio": round(bounds / interior, 4),
            "interior_mean_abs_diff": round(interior, 5)}


def seam_score(img: torch.Tensor, n: int, near: int = 2, far: int = 10) -> float:
    """Discontinuity across the internal tile boundaries of an ``n x n`` tiled image (about 1 = no seam).

    A seam is a jump between two neighbouring pixel lines. Per line pair the *jump excess*
    ``|(x[i+1] - x[i]) - ((x[i] - x[i-1]) + (x[i+2] - x[i+1])) / 2|`` (the first difference minus the
    average of its two neighbours, which cancels smooth shading such as the flash hot spot and the light
    falloff) is averaged over the line. The score is the excess at each tile boundary divided by the mean
    excess of the line pairs ``near..far`` lines away on both sides; the maximum over all boundaries
    (columns and rows) is returned. Render noise and texture detail give about 1; a seam gives several.

    Args:
        img: (B, C, H, W) image (display values recommended), H and W divisible by n.
        n: tiles per side (>= 2).
        near, far: distance range (in line pairs) of the local reference.
    """
    if n < 2:
        raise ValueError("seam_score needs n >= 2")
    B, C, H, W = img.shape
    if H % n or W % n or min(H, W) // n <= 2 * far + 2:
        raise ValueError(f"image size {(H, W)} must be divisible by n={n} with tiles wider than {2 * far + 2} px")
    scores = []
    for x in (img, img.transpose(2, 3)):
        size = x.shape[-1]
        d = x[..., 1:] - x[..., :-1]                                             # pair i = (i, i + 1)
        e = (d[..., 1:-1] - 0.5 * (d[..., :-2] + d[..., 2:])).abs().mean(dim=(0, 1, 2))  # e[j] -> pair j + 1
        for k in range(1, n):
            b = k * size // n - 2                                                 # pair (k*size/n - 1, k*size/n)
            ref = torch.cat([e[b - far:b - near + 1], e[b + near:b + far + 1]]).mean()
            scores.append(float(e[b] / ref.clamp_min(1e-12)))
    return max(scores)


def period_correlation(x: torch.Tensor, period: int, cell: int = 8) -> torch.Tensor:
    """How much the layout of periodic maps repeats with ``period`` pixels, differentiable.

    The maps are averaged over ``cell`` x ``cell`` blocks (the layout, not the grain), each channel of each
    map is standardised, and correlated with itself circularly shifted by ``period`` along x and along y; the
    result is the mean over channels, both axes and the batch. About 0 for a layout that does not repeat, 1
    for one that repeats exactly (a generator's tiled start grid drawn larger than its training size).

    Args:
        x: (B, C, H, W) maps, any range; H and W multiples of ``cell`` and larger than ``period``.
        period: shift in pixels, a multiple of ``cell``.
        cell: block size in pixels.

    Returns:
        A 0-dim tensor in [-1, 1].
    """
    check_shape(x, "B,C,H,W", "period_correlation maps")
    if cell < 1 or period % cell or x.shape[-1] % cell or x.shape[-2] % cell or period >= min(x.shape[-2:]):
        raise ValueError(f"period_correlation: period {period} and sides {tuple(x.shape[-2:])} must be multiples "
                         f"of cell {cell}, the period smaller than the sides")
    y = torch.nn.functional.avg_pool2d(x.float(), cell)
    y = (y - y.mean((2, 3), keepdim=True)) / y.std(dim=(2, 3), keepdim=True, unbiased=False).clamp_min(1e-6)
    k = period // cell
    return torch.stack([(y * torch.roll(y, k, d)).mean((2, 3)) for d in (2, 3)]).mean()
