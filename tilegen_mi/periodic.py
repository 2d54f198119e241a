"""Operations on the torus: wrap-around padding, translation and blur of (B, C, H, W) tensors.

Every function here treats its input as one period of an infinite periodic signal, so a periodic input
gives a periodic output; they are the building blocks of the wrap-around networks, the style features and
the procedural data.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["circular_pad", "circular_pad_any", "pad2d", "shift_periodic", "periodic_blur"]


def _wrap_cat(x: torch.Tensor, p: int) -> torch.Tensor:
    """Wrap-around padding by ``p`` into one new buffer (one full-size copy; the corners come with the rows)."""
    b, c, h, w = x.shape
    out = x.new_empty(b, c, h + 2 * p, w + 2 * p)
    out[:, :, p:h + p, p:w + p] = x
    out[:, :, p:h + p, :p] = x[..., w - p:]
    out[:, :, p:h + p, w + p:] = x[..., :p]
    out[:, :, :p] = out[:, :, h:h + p]
    out[:, :, h + p:] = out[:, :, p:2 * p]
    return out


def _wrap_fold(g: torch.Tensor, p: int) -> torch.Tensor:
    """Adjoint of :func:`_wrap_cat`: add each padded border (and corner) onto the pixels it was copied from."""
    h, w = g.shape[-2] - 2 * p, g.shape[-1] - 2 * p
    r = g[:, :, p:h + p, p:w + p].clone()
    rows, top, bottom = slice(p, h + p), slice(0, p), slice(h + p, h + 2 * p)
    left, right = slice(0, p), slice(w + p, w + 2 * p)
    r[:, :, :, w - p:] += g[:, :, rows, left]
    r[:, :, :, :p] += g[:, :, rows, right]
    r[:, :, h - p:, :] += g[:, :, top, p:w + p]
    r[:, :, :p, :] += g[:, :, bottom, p:w + p]
    r[:, :, h - p:, w - p:] += g[:, :, top, left]
    r[:, :, h - p:, :p] += g[:, :, top, right]
    r[:, :, :p, w - p:] += g[:, :, bottom, left]
    r[:, :, :p, :p] += g[:, :, bottom, right]
    return r


class _CircularPad(torch.autograd.Function):
    """Wrap-around padding whose backward folds the borders back (no full-size zero buffers, unlike the
    autograd of ``cat``); the backward is itself built from differentiable ops, so double backward (R1)
    works."""

    @staticmethod
    def forward(ctx, x, p):
        ctx.p = p
        return _wrap_cat(x, p)

    @staticmethod
    def backward(ctx, g):
        return _CircularUnpad.apply(g, ctx.p), None


class _CircularUnpad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, g, p):
        ctx.p = p
        return _wrap_fold(g, p)

    @staticmethod
    def backward(ctx, gg):
        return _CircularPad.apply(gg, ctx.p), None


def circular_pad(x: torch.Tensor, p: int) -> torch.Tensor:
    """Pad (B, C, H, W) by ``p`` pixels on every side with wrap-around values (``p`` <= H, W).

    Same values as ``F.pad(x, (p,) * 4, mode="circular")``; forward and backward are 3-5x cheaper on CPU
    (two concatenations forward, a fold of the borders backward).
    """
    if p == 0:
        return x
    if p > x.shape[-1] or p > x.shape[-2]:
        raise ValueError(f"circular_pad: pad {p} exceeds the size {tuple(x.shape[-2:])}; use circular_pad_any")
    if torch.is_grad_enabled() and x.requires_grad:
        return _CircularPad.apply(x, p)
    return _wrap_cat(x, p)


def circular_pad_any(x: torch.Tensor, ph: int, pw: int) -> torch.Tensor:
    """Circular padding by (ph, pw) that also works when the pad exceeds the image (wraps repeatedly)."""
    h, w = x.shape[-2:]
    if ph <= h and pw <= w:
        return F.pad(x, (pw, pw, ph, ph), mode="circular")
    ky, kx = -(-ph // h) * 2 + 1, -(-pw // w) * 2 + 1
    big = x.repeat(1, 1, ky, kx)
    oy, ox = (ky // 2) * h - ph, (kx // 2) * w - pw
    return big[..., oy:oy + h + 2 * ph, ox:ox + w + 2 * pw]


def pad2d(x: torch.Tensor, ph: int, pw: int, mode: str) -> torch.Tensor:
    """Pad (B, C, H, W) by (ph, pw): ``"circular"`` (periodic, any size) or ``"reflect"`` (mirror without
    repeating the edge; falls back to edge replication where the image is too small to mirror)."""
    if mode == "circular":
        return circular_pad_any(x, ph, pw)
    h, w = x.shape[-2:]
    if ph < h and pw < w:
        return F.pad(x, (pw, pw, ph, ph), mode="reflect")
    return F.pad(x, (pw, pw, ph, ph), mode="replicate")


def shift_periodic(x: torch.Tensor, dy: float, dx: float) -> torch.Tensor:
    """Circularly translate (B, C, H, W) by (dy, dx) pixels; fractional parts use periodic bilinear weights.

    ``shift_periodic(x, dy, dx)[..., i, j] == x[..., i - dy, j - dx]`` (the same sign as ``torch.roll``).
    Integer shifts are exact rolls.
    """
    out = x
    for dim, s in ((2, dy), (3, dx)):
        s = float(s)
        lo = math.floor(s)
        frac = s - lo
        rolled = torch.roll(out, lo, dims=dim)
        if frac > 1e-9:
            out = (1.0 - frac) * rolled + frac * torch.roll(out, lo + 1, dims=dim)
        else:
            out = rolled
    return out


def periodic_blur(x: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Circular Gaussian blur over the last two dims (FFT; exact on the torus)."""
    if sigma_px <= 0:
        return x
    res_y, res_x = x.shape[-2:]
    fy = torch.fft.fftfreq(res_y).float()[:, None]
    fx = torch.fft.rfftfreq(res_x).float()[None, :]
    k = torch.exp(-2 * (math.pi * sigma_px) ** 2 * (fy * fy + fx * fx))
    return torch.fft.irfft2(torch.fft.rfft2(x) * k, s=(res_y, res_x))
