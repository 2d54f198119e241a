"""What a capture optimises: the generator's W+ and noise (GAN method) or the maps themselves (per-pixel
baseline and the refinement stage), and the camera's smooth gain field (:class:`CameraField`).

The material parametrisations expose ``tensors()`` (the variables of the optimiser) and ``maps()`` (the
(1, C, M, M) map channels in [0, 1] that :meth:`~tilegen_mi.maps.material.Material.from_channels` reads).
"""
from __future__ import annotations

import math
from typing import Optional

import torch

from ..classes import get_class
from ..errors import InputError

__all__ = ["prepare_generator", "GanParams", "PixelParams", "CoarseToFine", "CameraField", "PRECISIONS",
           "torus_upsample"]

#: Precisions of the generator's forward pass during a capture (the renderer and the losses stay float32).
PRECISIONS = ("bf16", "fp32")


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
        precision: ``"bf16"`` runs the generator under bfloat16 autocast inside the optimisation
            (:meth:`maps`); ``"fp32"`` does not. The final maps are always computed in float32
            (:meth:`maps` with ``full=True``).
    """

    def __init__(self, G, pattern: Optional[torch.Tensor], m: int, ws: torch.Tensor, gen: torch.Generator,
                 precision: str = "fp32"):
        if precision not in PRECISIONS:
            raise InputError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.G, self.pattern, self.m = G, pattern, m
        self.precision = precision
        self.ws = ws.detach().clone().requires_grad_(True)
        self.noise = [n.detach().clone().requires_grad_(True) for n in G.make_noise(1, m, generator=gen)]
        # phase-aligned generators: fix the pattern's phase once, so that optimising the noise (which breaks
        # ties of symmetric patterns) can never switch it mid-capture
        self.phase = G.pattern_phase(pattern, self.noise[0]) if G.phase_aligned else None
        # the pattern and its phase are fixed, so the encoder's output is too: computed once, not every step
        self.start = None
        if G.cfg.conditional:
            with torch.no_grad():
                self.start = G.encode(pattern, self.phase)

    def tensors(self) -> list[torch.Tensor]:
        return [self.ws, *self.noise]

    def maps(self, full: bool = False) -> torch.Tensor:
        """(1, C, m, m) float32 maps; ``full=True`` forces a float32 forward pass."""
        fast = self.precision == "bf16" and not full
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=fast):
            x = self.G.synthesis(self.ws, self.pattern, self.noise, size=self.m, phase=self.phase,
                                 start=None if full else self.start)
        return x.float()

    def latent(self) -> dict:
        """Detached copy: ``{"ws", "noise", "phase"}`` (see ``CaptureResult.latent``)."""
        return {"ws": self.ws.detach().clone(), "noise": [t.detach().clone() for t in self.noise],
                "phase": self.phase}


class PixelParams:
    """Sigmoid logits of every map of class ``cls`` at ``m`` x ``m`` (flat ``init_value`` start).

    The maps live on the torus (every loss evaluation rolls them circularly), so they tile exactly by
    construction. :meth:`from_maps` starts from given maps instead (the refinement stage).
    """

    def __init__(self, cls: str, m: int, init_value: float = 0.5):
        c = get_class(cls).channels
        logit = math.log(init_value / (1 - init_value))
        self.logits = torch.full((1, c, m, m), logit, requires_grad=True)

    @classmethod
    def from_maps(cls, maps: torch.Tensor, eps: float = 1e-3) -> "PixelParams":
        """Per-pixel parameters whose :meth:`maps` equal ``maps`` (1, C, M, M) in [0, 1] (clamped to
        [eps, 1 - eps], where the logit is finite)."""
        self = cls.__new__(cls)
        p = maps.detach().float().clamp(eps, 1 - eps)
        self.logits = torch.log(p / (1 - p)).requires_grad_(True)
        return self

    def tensors(self) -> list[torch.Tensor]:
        return [self.logits]

    def maps(self, full: bool = False) -> torch.Tensor:
        return torch.sigmoid(self.logits)

    def latent(self) -> None:
        return None


def torus_upsample(x: torch.Tensor, factor: int) -> torch.Tensor:
    """Bilinear ``factor`` x upsampling of (B, C, r, r) maps on the torus (wrap-around neighbours), so that
    periodic maps stay periodic."""
    if factor == 1:
        return x
    up = torch.nn.functional.interpolate(torch.nn.functional.pad(x, (1, 1, 1, 1), mode="circular"),
                                         scale_factor=factor, mode="bilinear", align_corners=False)
    return up[..., factor:-factor, factor:-factor]


class CoarseToFine:
    """Per-pixel maps optimised coarse to fine (the refinement stage): sigmoid logits ``base + up(delta)``
    with a residual ``delta`` at a coarse side r, bilinearly upsampled on the torus to the maps' side m.

    :meth:`level` folds the current residual into ``base`` and starts a new zero residual at side ``r``, so a
    refinement first moves whole regions (a few variables, each seen by many pixels of every photo) and then
    finer detail; at ``r = m`` it is :class:`PixelParams`.

    Args:
        maps: (1, C, m, m) starting maps in [0, 1] (the GAN stage's), clamped to [eps, 1 - eps].
    """

    def __init__(self, maps: torch.Tensor, eps: float = 1e-3):
        p = maps.detach().float().clamp(eps, 1 - eps)
        self.base = torch.log(p / (1 - p))
        self.m = int(p.shape[-1])
        self.delta = torch.zeros(1, p.shape[1], self.m, self.m, requires_grad=True)

    def level(self, r: int) -> None:
        with torch.no_grad():
            self.base = self.base + torus_upsample(self.delta, self.m // self.delta.shape[-1])
        self.delta = torch.zeros(1, self.base.shape[1], int(r), int(r), requires_grad=True)

    def tensors(self) -> list[torch.Tensor]:
        return [self.delta]

    def maps(self, full: bool = False) -> torch.Tensor:
        return torch.sigmoid(self.base + torus_upsample(self.delta, self.m // self.delta.shape[-1]))

    def latent(self) -> None:
        return None


class CameraField:
    """The photo's smooth exposure field: a low-order polynomial in log gain, fixed in image space.

    A phone flash photo is darker towards its corners (vignetting), brighter towards wherever the flash
    points (falloff that the co-located point light does not model) and exposed by an unknown gain. The
    light scale models the gain; this field models the rest as ``exp(sum_k c_k x^i y^j)`` over the monomials
    of degree 1..``degree`` of the image coordinates x, y in [-1, 1] (degree 2: x, y, x^2, xy, y^2). It
    multiplies the linear render before the tone map, in the photo's frame: the material is rolled
    under it, so an image-fixed brightness change cannot be explained by the material (which moves) and
    ends up here instead of in the albedo.

    The log gain is soft-limited to ``±limit`` (``limit * tanh(poly / limit)``): vignetting and flash
    falloff stay within about a factor 2 across a photo, while an unlimited quadratic would also fit the
    specular highlight of a glossy sample (a highlight is nearly a Gaussian, i.e. quadratic in log) and
    take it away from the roughness.

    Args:
        res: render side N.
        degree: highest total degree (0 = no field: :meth:`__call__` returns 1).
        limit: bound of the log gain (None = unlimited).
    """

    def __init__(self, res: int, degree: int = 2, limit: float | None = 0.7):
        self.degree = int(degree)
        self.limit = None if limit is None else float(limit)
        t = torch.linspace(-1.0, 1.0, int(res))
        yy, xx = torch.meshgrid(t, t, indexing="ij")
        terms = [(i, d - i) for d in range(1, self.degree + 1) for i in range(d + 1)]
        self.terms = terms
        self.basis = torch.stack([xx ** i * yy ** j for i, j in terms]) if terms else torch.zeros(0, res, res)
        self.coef = torch.zeros(len(terms), requires_grad=bool(terms))

    def tensors(self) -> list[torch.Tensor]:
        return [self.coef] if self.terms else []

    def resized(self, res: int) -> "CameraField":
        """The same field sampled at side ``res`` (its coefficients shared, not copied: optimising either
        moves both)."""
        other = CameraField(res, self.degree, self.limit)
        other.coef = self.coef
        return other

    def __call__(self) -> torch.Tensor:
        """(1, 1, N, N) gain (1 everywhere for degree 0)."""
        if not self.terms:
            return torch.ones(1, 1, *self.basis.shape[-2:])
        lg = torch.einsum("k,khw->hw", self.coef, self.basis)
        if self.limit is not None:
            lg = self.limit * torch.tanh(lg / self.limit)
        return torch.exp(lg)[None, None]

    def record(self) -> dict:
        """``{"x^i y^j": coefficient}`` and the field's min/max gain, for ``run.json``."""
        g = self().detach()
        return {"coefficients": {f"x^{i} y^{j}": round(float(c), 5) for (i, j), c in zip(self.terms, self.coef.detach())},
                "min_gain": round(float(g.min()), 4), "max_gain": round(float(g.max()), 4)}
