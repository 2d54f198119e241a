"""What a capture optimises, as a material: the generator's W+ and noise (GAN method) or the maps
themselves (per-pixel baseline).

Both parametrisations expose ``tensors()`` (the variables of the optimiser) and ``maps()`` (the
(1, C, M, M) map channels in [0, 1] that :meth:`~tilegen_mi.maps.material.Material.from_channels` reads).
"""
from __future__ import annotations

import math
from typing import Optional

import torch

from ..classes import get_class
from ..errors import InputError

__all__ = ["prepare_generator", "GanParams", "PixelParams"]


def prepare_generator(G, cls: str, m: int) -> None:
    """Freeze ``G`` (eval mode, no parameter gradients) and check that it can draw an ``m`` x ``m`` material.

    Raises:
        InputError: ``m`` does not fit the generator's architecture.
    """
    G.requires_grad_(False).eval()
    try:
        G.check_size(m)
    except ValueError as e:
        raise InputError(f"material size {m} does not fit the {cls} generator: {e}") from None


class GanParams:
    """W+N latent of a generator -> maps.

    Args:
        G: the (frozen, see :func:`prepare_generator`) generator.
        pattern: (1, 1, m, m) condition pattern, or None for unconditional generators.
        m: material side.
        ws: (1, num_ws, w_dim) initial W+ (copied).
        gen: torch generator that draws the initial N(0, 1) noise maps.
    """

    def __init__(self, G, pattern: Optional[torch.Tensor], m: int, ws: torch.Tensor, gen: torch.Generator):
        self.G, self.pattern, self.m = G, pattern, m
        self.ws = ws.detach().clone().requires_grad_(True)
        self.noise = [n.detach().clone().requires_grad_(True) for n in G.make_noise(1, m, generator=gen)]
        # phase-aligned generators: fix the pattern's phase once, so that optimising the noise (which breaks
        # ties of symmetric patterns) can never switch it mid-capture
        self.phase = G.pattern_phase(pattern, self.noise[0]) if G.phase_aligned else None

    def tensors(self) -> list[torch.Tensor]:
        return [self.ws, *self.noise]

    def maps(self) -> torch.Tensor:
        return self.G.synthesis(self.ws, self.pattern, self.noise, size=self.m, phase=self.phase)

    def latent(self) -> dict:
        """Detached copy: ``{"ws", "noise", "phase"}`` (see ``CaptureResult.latent``)."""
        return {"ws": self.ws.detach().clone(), "noise": [t.detach().clone() for t in self.noise],
                "phase": self.phase}


class PixelParams:
    """Sigmoid logits of every map of class ``cls`` at ``m`` x ``m`` (flat ``init_value`` start)."""

    def __init__(self, cls: str, m: int, init_value: float = 0.5):
        c = get_class(cls).channels
        logit = math.log(init_value / (1 - init_value))
        self.logits = torch.full((1, c, m, m), logit, requires_grad=True)

    def tensors(self) -> list[torch.Tensor]:
        return [self.logits]

    def maps(self) -> torch.Tensor:
        return torch.sigmoid(self.logits)

    def latent(self) -> None:
        return None
