"""Helpers shared by the class generators: colour jitter and the common noise fields."""
from __future__ import annotations

import torch

from .. import noise as N

__all__ = ["jitter_color", "noise_fields", "fine_noise"]


def jitter_color(g, rgb, amount=0.08, light=0.15):
    """Random variation of a display colour: per-channel jitter plus a common brightness factor."""
    c = torch.as_tensor(rgb, dtype=torch.float32)
    c = c + (torch.rand(3, generator=g) - 0.5) * 2 * amount
    c = c * (1 + (torch.rand(1, generator=g) - 0.5) * 2 * light)
    return c.clamp(0.01, 0.98).tolist()


def noise_fields(g, res, n, beta=1.5, fmin=1.0, fmax=None):
    """``n`` fractal noise fields (n, res, res), zero mean and unit std."""
    return N.fbm(g, res, beta=beta, fmin=fmin, fmax=fmax, batch=n)


def fine_noise(g, res, f0=40.0, beta=1.0):
    """Fine-grain noise from ``f0`` cycles per tile upward (resolution-independent feature size)."""
    return N.fbm(g, res, beta=beta, fmin=min(f0, res / 4))[0]
