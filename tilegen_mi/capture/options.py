"""The settings of one capture (:class:`CaptureOptions`) and what a capture returns (:class:`CaptureResult`)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

import torch

from ..classes import CLASS_TABLE
from ..errors import InputError
from ..features import EXTRACTORS
from ..maps.material import Material
from .losses import L1_WEIGHT
from ..system.cpu import check_precision

__all__ = ["CaptureOptions", "CaptureResult", "METHODS", "INITS", "RENDERERS", "CLASS_INIT", "CLASS_REGION_WEIGHT", "OUTPUTS",
           "REFINE_MULTI", "REFINE_LR", "COARSE", "FINAL_SPP", "INIT_CANDIDATES", "RACE_STEPS"]

METHODS = ("gan", "pixel", "pixel-style")
INITS = ("mean", "random", "embed", "best", "race")
#: latent candidates scored by ``init="best"`` besides ``w_avg`` (see ``CaptureOptions.init_candidates``)
INIT_CANDIDATES = 16
#: steps each start of ``init="race"`` runs before the lower loss goes on (``CaptureOptions.race_steps``)
RACE_STEPS = 100
RENDERERS = ("mitsuba", "builtin")
#: what the refinement registers the maps to: ``tileable`` (the torus, exact periodicity) or ``aligned`` (the
#: sample in the photos, pixel for pixel; need not tile)
OUTPUTS = ("tileable", "aligned")
#: refinement steps of a GAN capture from several photos when ``refine`` is not given, as a fraction of
#: ``steps`` (400 for the default 500; one photo: 0)
REFINE_MULTI = 0.8
#: Adam learning rate of the refinement per output when ``refine_lr`` is not given: the aligned output's
#: pixel-aligned loss is well posed and takes twice the step of the tileable output's translated style loss
#: (docs/multiview.md: leather 8 photos, held-out style 0.0031 -> 0.0024 aligned, unchanged elsewhere)
REFINE_LR = {"tileable": 0.03, "aligned": 0.06}
#: samples per pixel of the final re-render at least (the loop's ``spp`` may be fewer: a step's gradient
#: averages over many steps, the final render is looked at)
FINAL_SPP = 4
#: fraction of the steps of a one-photo capture rendered at half resolution first (the coarse-to-fine
#: schedule, see ``CaptureOptions.coarse``)
COARSE = 0.5
#: Initialisation per class in the reference projector (from :data:`tilegen_mi.classes.CLASS_TABLE`).
CLASS_INIT = {c: m.capture_init for c, m in CLASS_TABLE.items()}
#: Region-term weight per class for one photo with a pattern (from :data:`tilegen_mi.classes.CLASS_TABLE`).
CLASS_REGION_WEIGHT = {c: m.capture_region_weight for c, m in CLASS_TABLE.items()}


@dataclass
class CaptureOptions:
    """Settings of one capture (all have the defaults of the paper / reference code unless noted).

    Attributes:
        method: ``"gan"`` (W+N latent of the class generator), ``"pixel"`` (the fair per-pixel baseline:
            maps fitted with a pixel-aligned L1 loss, no translations) or ``"pixel-style"`` (per-pixel maps
            with the GAN method's style loss and translations).
        init: ``"mean"``, ``"random"``, ``"embed"``, ``"best"`` (the best-scoring of ``w_avg`` and
            ``init_candidates`` mapped random z, see :func:`~tilegen_mi.capture.start.select_start`) or
            ``"race"`` (``embed`` and ``best`` each run the first ``race_steps`` steps; the lower loss goes
            on, see :func:`~tilegen_mi.capture.start.race_starts`); ``None`` = the class default
            (:data:`CLASS_INIT`).
        init_candidates: random latents ``init="best"`` scores besides ``w_avg`` (16).
        race_steps: steps each start of ``init="race"`` runs before the choice (100; at most ``steps``).
        steps: Adam steps (500).
        lr: Adam learning rate (0.02).
        size: capture resolution N: the photo is resized to N x N and rendered at N x N.
        scale: material side / N for unconditional classes and the pixel method (conditional classes take
            it from the pattern). ``None`` = 1.
        renderer: ``"mitsuba"`` (default) or ``"builtin"``; ignored when a renderer object is passed.
        scene: Mitsuba scene XML (``None`` = the flash scene).
        spp: Mitsuba samples per pixel of every step (1: the flash scene's only randomness is where a
            pixel is sampled, and Adam averages that over the steps); the final re-render takes at least
            :data:`FINAL_SPP` (a renderer this capture makes itself).
        coarse: the coarse-to-fine schedule of a one-photo capture: this fraction of the steps (0.5: the
            first 250 of the default 500) renders the material at half resolution, the maps 2x2-averaged
            (the height's per-pixel intensity halved, so slopes keep their size), with the photo, the camera
            field and the loss at N/2; the remaining steps and the final pass are at N. The variables and
            the Adam state carry over. 0 = every step at N. Applies to the style-loss methods (``gan``,
            ``pixel-style``) with one photo, N divisible by 4 and a renderer the capture makes itself
            (``renderer`` a name, not an object); otherwise every step is at N. ``CaptureResult.final``
            records the steps taken at N/2 (``coarse``).
        integrator: Mitsuba integrator.
        seed: seeds initial latent/noise, translations and render noise.
        extractor: style-feature extractor name (see :func:`tilegen_mi.features.get_extractor`).
        vgg_weights: torchvision VGG19 weights file (implies the ``vgg19`` extractor for ``"default"``).
        shift: random circular translations of the material on every step (style-loss methods; the
            fair ``pixel`` baseline is never shifted).
        l1_weight: weight of the 16x16 L1 term.
        embed_steps: Adam steps of the neutral-material fit for ``init="embed"``.
        height_scale: initial normal intensity (``None``: class value, see
            :func:`~tilegen_mi.capture.loop.initial_height_scale`).
        light_scale: initial light multiplier.
        optimize_scales: also optimise height and light scales (reference ``--opt_scale``).
        max_rollbacks: NaN/Inf roll-backs allowed before :class:`~tilegen_mi.errors.CaptureDiverged`.
        progress: show a progress bar (a terminal) or a progress line every ``progress_every`` seconds
            (stderr redirected to a file or a pipe).
        progress_every: seconds between progress lines when stderr is not a terminal.
        precision: the generator's forward pass inside the optimisation: ``"auto"`` (bf16 only where the
            CPU has native bf16 and it is measured faster, see :func:`tilegen_mi.system.cpu.resolve_precision`),
            ``"bf16"`` (autocast; the final maps are float32) or ``"fp32"``. The result's options hold the
            precision actually used, ``CaptureResult.precision`` the choice and its reason.
        threads: CPU threads of torch and Dr.Jit for the capture (``None``: leave both). With 1 a capture is
            bit-reproducible: the same inputs, options and seed give the same maps
            (:func:`~tilegen_mi.system.threads.set_threads`).
        camera_field: degree of the camera's smooth log-gain field (vignetting, flash falloff) estimated
            with the material; ``None``: 2 for one photo, 0 for several (each rectified photo's flash falloff is
            in its geometry, and one image-fixed field shared by all photos takes up what the material should
            explain and does not carry over to another photo) (:class:`~tilegen_mi.capture.params.CameraField`; 0 = none).
        camera_field_limit: soft bound of the field's log gain (0.7: gains within 0.5-2).
        band_weight: weight of the penalty on the albedo's lowest spatial frequency (one period per tile;
            :func:`tilegen_mi.tiling.band_amplitudes`), which is what light baked into a periodic albedo
            looks like. Style-loss methods only.
        region_weight: weight of the :class:`~tilegen_mi.capture.losses.RegionLoss` (the mean colours of the
            pattern's faces and of the rest, render against photo, the pattern aligned to the photo once); one
            photo with a pattern, style-loss methods; 0 = off; ``None`` = the class default
            (:data:`CLASS_REGION_WEIGHT`: tile 0.1, the others off).
        refine: steps of the per-pixel refinement after the GAN stage (0 = none; ``None``: :data:`REFINE_MULTI`
            x ``steps`` with several photos, 0 with one).
        refine_lr: Adam learning rate of the refinement (on the maps' logits); ``None``: :data:`REFINE_LR` of
            the output.
        refine_weight: weight of the L1 pull of the refined maps toward the GAN maps.
        refine_levels: coarse-to-fine levels of the refinement (sides m / 2^(L-1), ..., m/2, m; steps split
            evenly).
        output: ``"tileable"`` (refinement with the capture loss and translations on the torus: exact
            periodicity) or ``"aligned"`` (pixel-aligned refinement registered to the photos, never shifted).
    """

    method: str = "gan"
    init: Optional[str] = None
    init_candidates: int = INIT_CANDIDATES
    race_steps: int = RACE_STEPS
    steps: int = 500
    lr: float = 0.02
    size: int = 256
    scale: Optional[int] = None
    renderer: str = "mitsuba"
    scene: Optional[str] = None
    spp: int = 1
    coarse: float = COARSE
    integrator: str = "direct"
    seed: int = 0
    extractor: str = "default"
    vgg_weights: Optional[str] = None
    shift: bool = True
    l1_weight: float = L1_WEIGHT
    embed_steps: int = 300
    height_scale: Optional[float] = None
    light_scale: float = 1.0
    optimize_scales: bool = True
    max_rollbacks: int = 3
    progress: bool = True
    progress_every: float = 5.0
    precision: str = "auto"
    threads: Optional[int] = None
    camera_field: Optional[int] = None
    camera_field_limit: float = 0.7
    band_weight: float = 0.1
    region_weight: Optional[float] = None
    refine: Optional[int] = None
    refine_lr: Optional[float] = None
    refine_weight: float = 0.1
    refine_levels: int = 3
    output: str = "tileable"

    def validate(self) -> "CaptureOptions":
        """Check every field; returns ``self``.

        Raises:
            InputError: naming the field, the bad value and what is allowed.
        """
        if self.method not in METHODS:
            raise InputError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.init is not None and self.init not in INITS:
            raise InputError(f"init must be one of {INITS}, got {self.init!r}")
        if not (isinstance(self.init_candidates, int) and 1 <= self.init_candidates <= 256):
            raise InputError(f"init_candidates (--init-candidates) must be a whole number from 1 to 256, got "
                             f"{self.init_candidates!r}")
        if not (isinstance(self.race_steps, int) and 1 <= self.race_steps <= 100000):
            raise InputError(f"race_steps (--race-steps) must be a whole number of steps from 1 to 100000, got "
                             f"{self.race_steps!r}")
        if self.steps < 0:
            raise InputError(f"steps must be >= 0, got {self.steps}")
        if not (isinstance(self.spp, int) and 1 <= self.spp <= 65536):
            raise InputError(f"spp (--spp) must be a whole number of samples per pixel from 1 to 65536, got "
                             f"{self.spp!r}")
        if not (isinstance(self.coarse, (int, float)) and 0.0 <= self.coarse < 1.0):
            raise InputError(f"coarse (--coarse) must be a fraction of the steps from 0 (off) to below 1, got "
                             f"{self.coarse!r}")
        if not self.lr > 0:
            raise InputError(f"lr must be positive, got {self.lr}")
        if self.size < 16:
            raise InputError(f"size must be at least 16 pixels, got {self.size}")
        if self.scale is not None and self.scale < 1:
            raise InputError(f"scale must be a positive integer, got {self.scale}")
        if self.renderer not in RENDERERS:
            raise InputError(f"renderer must be 'mitsuba' or 'builtin', got {self.renderer!r}")
        if self.renderer == "builtin" and self.scene is not None:
            raise InputError("a custom scene needs the Mitsuba renderer (--renderer mitsuba)")
        if self.height_scale is not None and not self.height_scale > 0:
            raise InputError(f"height_scale must be positive, got {self.height_scale}")
        if not self.light_scale > 0:
            raise InputError(f"light_scale must be positive, got {self.light_scale}")
        if not (math.isfinite(self.l1_weight) and self.l1_weight >= 0):
            raise InputError(f"l1_weight must be a finite number >= 0, got {self.l1_weight}")
        if self.embed_steps < 0:
            raise InputError(f"embed_steps must be >= 0, got {self.embed_steps}")
        check_precision(self.precision, "precision")
        if self.threads is not None and self.threads < 1:
            raise InputError(f"threads must be >= 1, got {self.threads}")
        if self.camera_field is not None and not 0 <= self.camera_field <= 4:
            raise InputError(f"camera_field must be a degree from 0 to 4, got {self.camera_field}")
        if not self.camera_field_limit > 0:
            raise InputError(f"camera_field_limit must be positive, got {self.camera_field_limit}")
        for name in ("band_weight", "refine_weight", "region_weight"):
            v = getattr(self, name)
            if v is None and name == "region_weight":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v}")
        if self.refine is not None and self.refine < 0:
            raise InputError(f"refine must be >= 0 steps, got {self.refine}")
        if not 1 <= self.refine_levels <= 6:
            raise InputError(f"refine_levels must be from 1 to 6, got {self.refine_levels}")
        if self.output not in OUTPUTS:
            raise InputError(f"output must be one of {OUTPUTS}, got {self.output!r}")
        if self.refine and self.method != "gan":
            raise InputError(f"refine refines a GAN capture; method {self.method!r} is per-pixel already")
        if self.refine_lr is not None and not (math.isfinite(self.refine_lr) and self.refine_lr > 0):
            raise InputError(f"refine_lr (--refine-lr) must be a positive learning rate such as 0.03, got "
                             f"{self.refine_lr}")
        if self.extractor not in EXTRACTORS:
            raise InputError(f"extractor must be one of {EXTRACTORS}, got {self.extractor!r}")
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class CaptureResult:
    """What :func:`~tilegen_mi.capture.loop.capture` returns.

    Attributes:
        material: the captured (1, ...) :class:`Material`, M x M, detached; ``height_scale`` is the
            optimised intensity, ``meta['light_scale']`` the optimised light multiplier.
        render: (1, 3, N, N) LINEAR render of the final material (unshifted window) in the capture scene.
        target: (1, 3, N, N) display-encoded target.
        pattern: the (1, 1, M, M) pattern used, or None.
        history: one dict per step (``step``, ``total``, ``style``, ``l1``, ``shifted``, ``height_scale``,
            ``light_scale``, ``lr``, ``seconds``).
        final: losses of the final unshifted render (``total``, ``style``, ``l1``, ``style_distance``) and,
            for the GAN method, ``periodicity_error`` (see :func:`~tilegen_mi.capture.loop.periodicity_error`;
            ~1e-6 = exact tile).
        timings: seconds (``setup``, ``init``, ``optimise``, ``per_step``, ``final``).
        options: the :class:`CaptureOptions` used (with the resolved init).
        latent: ``{"ws": (1, num_ws, w_dim), "noise": [...], "phase": (1, 2) or None}`` for the GAN method,
            else None.
        events: notices (roll-backs, clamps) in order.
        generator: where the generator came from (its ``source`` as recorded by
            :func:`tilegen_mi.nets.load_generator`: ``path``, ``name``, ``kimg``, ``sha256``); None for the
            pixel method or a generator built in memory.
    """

    material: Material
    render: torch.Tensor
    target: torch.Tensor
    pattern: Optional[torch.Tensor]
    history: list
    final: dict
    timings: dict
    options: CaptureOptions
    latent: Optional[dict] = None
    events: list = field(default_factory=list)
    generator: Optional[dict] = None
    precision: Optional[dict] = None  # the resolved precision choice (requested, precision, reason, device)

    @property
    def light_scale(self) -> float:
        return float(self.material.meta.get("light_scale", 1.0))

    @property
    def height_scale(self) -> float:
        return float(self.material.height_scale)
