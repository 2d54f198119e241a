"""Phase alignment of the conditional generator: exact equivariance to every integer shift.

The generator (:mod:`tilegen_mi.nets.generator`) is shift-equivariant only for shifts that are multiples of
the encoder's total stride ``s``: its stride-2 steps see a shift by a non-multiple as a different sub-pixel
phase. Phase alignment (``GeneratorConfig.phase_align``, in the spirit of adaptive polyphase sampling)
closes that gap. A shift-covariant canonical phase in [0, s)^2 is computed from the pattern
(:func:`canonical_phase`), the pattern and the (full-resolution) noise are rolled to phase 0
(:func:`align_inputs`; a layer of stride f then reads every f-th pixel of its noise field), the network runs,
and the maps are rolled back (:func:`unalign`). Because the phase moves with the pattern,
G(roll(p, r), roll(noise, r)) == roll(G(p, noise), r) for every integer r.
"""
from __future__ import annotations

from typing import Sequence

import torch

from ..errors import InputError

__all__ = ["canonical_phase", "broadcast_phase", "roll_each", "align_inputs", "unalign"]

#: Seed of the fixed pseudo-random 5x5 filter of :func:`canonical_phase` (part of every trained model).
FILTER_SEED = 20240517


def canonical_phase(pattern: torch.Tensor, stride: int, noise: torch.Tensor | None = None) -> torch.Tensor:
    """Canonical sub-stride phase of each pattern, covariant with circular shifts.

    The pattern is filtered with a fixed pseudo-random 5x5 kernel (circularly, in float64), squared, and
    folded onto the ``s x s`` torus of the encoder stride ``s`` (sum over all pixels with the same
    coordinates mod ``s``); the phase is the arg-max of the folded map. Rolling a pattern by (dy, dx)
    rolls the folded map by the same amount, so its phase moves by (dy, dx) mod s: aligning every
    pattern to phase 0 before the encoder and rolling the maps back afterwards makes the generator
    exactly equivariant to all integer shifts (the network itself is equivariant to multiples of s).

    A pattern with a translational symmetry finer than ``s`` (a running bond whose half-brick offset is
    not a multiple of s, a constant pattern) has several maxima. Ties (within 1e-9 relative) are broken
    by the folded ``noise`` field when it is given (the generator passes its first full-resolution noise
    map), which keeps the phase covariant under a joint shift of pattern and noise; without noise the
    first maximum is taken and such patterns are exact only for multiples of s.

    Args:
        pattern: (B, 1, H, W) in [0, 1], H and W multiples of ``stride``.
        stride: the encoder's total stride ``s`` (``GeneratorConfig.total_stride``).
        noise: optional (B or 1, 1, H, W) tie-breaking field.

    Returns:
        (B, 2) int64 tensor (phase_y, phase_x) in [0, s).
    """
    s = stride
    b, _, h, w = pattern.shape

    def fold(x):
        return x.reshape(x.shape[0], h // s, s, w // s, s).sum(dim=(1, 3)).reshape(x.shape[0], s * s)

    with torch.no_grad():
        g = torch.Generator().manual_seed(FILTER_SEED)
        k = torch.randn(1, 1, 5, 5, generator=g, dtype=torch.float64).to(pattern.device)
        x = pattern.detach().to(torch.float64) * 2.0 - 1.0
        # circular 5x5 correlation as 25 rolled multiply-adds: every pixel sums the same terms in the same
        # order, so the result is exactly covariant with rolls (and ~20x faster than a float64 conv2d)
        r = torch.zeros_like(x)
        for a in range(5):
            for c in range(5):
                r += k[0, 0, a, c] * torch.roll(x, (2 - a, 2 - c), dims=(2, 3))
        score = fold(r.square())
        if noise is not None:
            top = score.max(dim=1, keepdim=True).values
            tied = score >= top - 1e-9 * top.abs().clamp_min(1e-30)
            tie_break = fold(noise.detach().to(torch.float64)[:, :1]).expand(b, -1)
            score = torch.where(tied, tie_break, torch.full_like(tie_break, -float("inf")))
        idx = score.argmax(dim=1)
    return torch.stack([idx // s, idx % s], dim=1)


def broadcast_phase(phase, batch: int) -> torch.Tensor:
    """A given phase ((B, 2) or (1, 2), any integer array-like) as a (``batch``, 2) int64 tensor.

    Raises:
        InputError: when its batch is neither 1 nor ``batch``.
    """
    phase = torch.as_tensor(phase, dtype=torch.int64).reshape(-1, 2)
    if phase.shape[0] == 1 and batch > 1:
        phase = phase.expand(batch, 2)
    if phase.shape[0] != batch:
        raise InputError(f"phase must have shape (B, 2) or (1, 2), got {tuple(phase.shape)}")
    return phase


def roll_each(x: torch.Tensor, phase: torch.Tensor, sign: int) -> torch.Tensor:
    """Roll sample i of (B, C, H, W) by ``sign * phase[i]`` (same sign convention as ``torch.roll``)."""
    if x.shape[0] == 1 and phase.shape[0] > 1:
        x = x.expand(phase.shape[0], -1, -1, -1)
    rows = [torch.roll(x[i:i + 1], (sign * int(phase[i, 0]), sign * int(phase[i, 1])), dims=(2, 3))
            for i in range(phase.shape[0])]
    return rows[0] if len(rows) == 1 else torch.cat(rows, 0)


def align_inputs(pattern: torch.Tensor, noise: list[torch.Tensor], phase: torch.Tensor,
                 strides: Sequence[int]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Roll the pattern and the full-resolution noise fields to phase 0; noise entry j is then read at every
    ``strides[j]``-th pixel, the resolution of the layer it feeds. Returns (pattern, noise)."""
    pattern = roll_each(pattern, phase, -1)
    noise = [roll_each(n, phase, -1)[..., ::f, ::f] for n, f in zip(noise, strides)]
    return pattern, noise


def unalign(maps: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
    """Roll the maps computed on aligned inputs back to the pattern's own phase."""
    return roll_each(maps, phase, 1)
