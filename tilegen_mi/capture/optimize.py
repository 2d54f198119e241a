"""Inverse rendering from one flash photo (paper section 4): optimise the generator's W+N latent (or, for the
baseline, the maps themselves) so that the rendered material matches the photo.

Variables (GAN method, ``method="gan"``):

* ``ws`` (1, num_ws, w_dim): the W+ style vectors, initialised by ``init``:
  ``mean`` (the generator's ``w_avg``), ``random`` (one mapped random z) or ``embed`` (W fitted to a flat
  neutral material: albedo 0.5, roughness 0.5 — metal: roughness 0.3, metallic 0.9 — and a flat normal);
* every noise map of the generator (N(0, 1) initialisation);
* ``log(height_scale)``: the height-to-normal intensity, initialised at the class value;
* ``log(light_scale)``: the flash intensity multiplier, initialised at 1.

The per-pixel baseline (``method="pixel"``) optimises sigmoid logits of every map instead (flat grey start),
with the same two scales and the same loss.

Loss: :class:`~tilegen_mi.capture.losses.CaptureLoss` on ``tonemap(render)``. On odd steps the maps are
rolled by a random circular translation before rendering (the target is not moved); even steps and the
final pass are unshifted. One Adam (lr 0.02, 500 steps by default) over all variables.

Larger output: the material is ``M x M`` with ``M = k * N`` (``N`` = capture resolution; a pattern k times
larger than the photo, or ``scale=k`` for unconditional classes). Every loss evaluation renders an
``N x N`` window of it (the top-left window of the rolled maps) in the photo's scene, so the
material keeps the photo's feature scale (rendering the whole ``M x M`` material on the photo's plane would
shrink every feature k times, and downsampling would change the texture statistics). The random
translations move every part of the material through the window.

Non-finite values: when the loss, a gradient or an updated variable becomes NaN/Inf, the step is undone
(variables and Adam state restored to the last finite state) and the learning rate is halved; after
``max_rollbacks`` such events the capture stops with :class:`CaptureDiverged`.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import torch
import torch.nn.functional as F

from ..maps.color import tonemap
from ..classes import CLASS_TABLE, CLASSES, CONDITIONAL_CLASSES, get_class
from ..errors import CaptureDiverged
from ..maps.material import Material
from .features import get_extractor, style_distance_to
from .losses import CaptureLoss

METHODS = ("gan", "pixel")
INITS = ("mean", "random", "embed")
#: Initialisation per class in the reference projector (from :data:`tilegen_mi.classes.CLASS_TABLE`).
CLASS_INIT = {c: m.capture_init for c, m in CLASS_TABLE.items()}


@dataclass
class CaptureOptions:
    """Settings of one capture (all have the defaults of the paper / reference code unless noted).

    Attributes:
        method: ``"gan"`` (W+N latent of the class generator) or ``"pixel"`` (per-pixel maps baseline).
        init: ``"mean"``, ``"random"`` or ``"embed"``; ``None`` = the class default (:data:`CLASS_INIT`).
        steps: Adam steps (500).
        lr: Adam learning rate (0.02).
        size: capture resolution N: the photo is resized to N x N and rendered at N x N.
        scale: material side / N for unconditional classes and the pixel method (conditional classes take
            it from the pattern size). ``None`` = 1.
        renderer: ``"mitsuba"`` (default) or ``"builtin"``; ignored when a renderer object is passed.
        scene: Mitsuba scene XML (``None`` = the flash scene).
        spp: Mitsuba samples per pixel.
        integrator: Mitsuba integrator.
        seed: seeds initial latent/noise, translations and render noise.
        extractor: style-feature extractor name (see :func:`~tilegen_mi.capture.features.get_extractor`).
        vgg_weights: torchvision VGG19 weights file (implies the ``vgg19`` extractor for ``"default"``).
        shift: random circular translations on odd steps.
        l1_weight: weight of the 16x16 L1 term.
        embed_steps: Adam steps of the neutral-material fit for ``init="embed"``.
        height_scale: initial normal intensity (``None``: class value, see :func:`initial_height_scale`).
        light_scale: initial light multiplier.
        optimize_scales: also optimise height and light scales (reference ``--opt_scale``).
        max_rollbacks: NaN/Inf roll-backs allowed before :class:`CaptureDiverged`.
        progress: show a progress bar.
    """

    method: str = "gan"
    init: Optional[str] = None
    steps: int = 500
    lr: float = 0.02
    size: int = 256
    scale: Optional[int] = None
    renderer: str = "mitsuba"
    scene: Optional[str] = None
    spp: int = 4
    integrator: str = "direct"
    seed: int = 0
    extractor: str = "default"
    vgg_weights: Optional[str] = None
    shift: bool = True
    l1_weight: float = 0.1
    embed_steps: int = 300
    height_scale: Optional[float] = None
    light_scale: float = 1.0
    optimize_scales: bool = True
    max_rollbacks: int = 3
    progress: bool = True

    def validate(self) -> "CaptureOptions":
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.init is not None and self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.size < 16:
            raise ValueError(f"size must be at least 16 pixels, got {self.size}")
        if self.scale is not None and self.scale < 1:
            raise ValueError(f"scale must be a positive integer, got {self.scale}")
        if self.renderer not in ("mitsuba", "builtin"):
            raise ValueError(f"renderer must be 'mitsuba' or 'builtin', got {self.renderer!r}")
        if self.renderer == "builtin" and self.scene is not None:
            raise ValueError("a custom scene needs the Mitsuba renderer (--renderer mitsuba)")
        if self.height_scale is not None and not self.height_scale > 0:
            raise ValueError(f"height_scale must be positive, got {self.height_scale}")
        if not self.light_scale > 0:
            raise ValueError(f"light_scale must be positive, got {self.light_scale}")
        if not (math.isfinite(self.l1_weight) and self.l1_weight >= 0):
            raise ValueError(f"l1_weight must be a finite number >= 0, got {self.l1_weight}")
        if self.embed_steps < 0:
            raise ValueError(f"embed_steps must be >= 0, got {self.embed_steps}")
        from .features import EXTRACTORS

        if self.extractor not in EXTRACTORS:
            raise ValueError(f"extractor must be one of {EXTRACTORS}, got {self.extractor!r}")
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class CaptureResult:
    """What :func:`capture` returns.

    Attributes:
        material: the captured (1, ...) :class:`Material`, M x M, detached; ``height_scale`` is the
            optimised intensity, ``meta['light_scale']`` the optimised light multiplier.
        render: (1, 3, N, N) LINEAR render of the final material (unshifted window) in the capture scene.
        target: (1, 3, N, N) display-encoded target.
        pattern: the (1, 1, M, M) pattern used, or None.
        history: one dict per step (``step``, ``total``, ``style``, ``l1``, ``shifted``, ``height_scale``,
            ``light_scale``, ``lr``, ``seconds``).
        final: losses of the final unshifted render (``total``, ``style``, ``l1``, ``style_distance``) and,
            for the GAN method, ``periodicity_error`` (see :func:`periodicity_error`; ~1e-6 = exact tile).
        timings: seconds (``setup``, ``init``, ``optimise``, ``per_step``, ``final``).
        options: the :class:`CaptureOptions` used (with the resolved init).
        latent: ``{"ws": (1, num_ws, w_dim), "noise": [...], "phase": (1, 2) or None}`` for the GAN method,
            else None.
        events: notices (roll-backs, clamps) in order.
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
    generator_meta: Optional[dict] = None

    @property
    def light_scale(self) -> float:
        return float(self.material.meta.get("light_scale", 1.0))

    @property
    def height_scale(self) -> float:
        return float(self.material.height_scale)


# ------------------------------------------------------------------------------------------------
# utilities
# ------------------------------------------------------------------------------------------------
def initial_height_scale(cls: str, material_res: int, generator=None) -> float:
    """Initial normal intensity for a capture at ``material_res`` pixels per tile.

    GAN method: the generator's training intensity times :data:`HEIGHT_INIT_RATIO` (the generator's maps
    keep their per-pixel slope statistics at any output size). Pixel method (``generator=None``): the
    class intensity at this resolution (``I_512 * res / 512``) times the same ratio.
    """
    mc = get_class(cls)
    if generator is not None:
        return float(generator.cfg.height_scale) * mc.height_init_ratio
    return mc.height_scale_at(material_res) * mc.height_init_ratio


def resize_image(img: torch.Tensor, size: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, size, size), antialiased bilinear when shrinking, bilinear when growing."""
    if tuple(img.shape[-2:]) == (size, size):
        return img
    shrink = size < img.shape[-1]
    return F.interpolate(img, size=(size, size), mode="bilinear", align_corners=False, antialias=shrink)


def make_renderer(options: CaptureOptions, res: int):
    """The renderer of the capture loop for ``options`` (Mitsuba flash/user scene or built-in)."""
    from ..render import get_renderer

    if options.renderer == "builtin":
        return get_renderer("builtin")
    return get_renderer("mitsuba", scene=options.scene, res=res, spp=options.spp,
                        integrator=options.integrator, seed=options.seed)


def periodicity_error(G, latent: dict, pattern: Optional[torch.Tensor] = None) -> float:
    """Exact tileability check of a GAN capture: max |G(2x2-tiled inputs) - tile_2x2(G(inputs))|.

    The generator is built from wrap-around operations, so feeding it the pattern and noise maps tiled
    2 x 2 must give the captured maps tiled 2 x 2 (up to float rounding) exactly when the maps are
    periodic; a seam anywhere would make the two differ.

    Args:
        G: the generator used for the capture.
        latent: ``CaptureResult.latent`` (``ws``, ``noise`` and, for phase-aligned models, ``phase``).
        pattern: the (1, 1, M, M) pattern of a conditional capture.

    Returns:
        The maximum absolute difference over all map channels (about 1e-6 for an exact tile).
    """
    ws, noise, phase = latent["ws"], latent["noise"], latent.get("phase")
    with torch.no_grad():
        m = noise[-1].shape[-1]
        x = G.synthesis(ws, pattern, noise, size=m, phase=phase)
        tiled_in = [n.repeat(1, 1, 2, 2) for n in noise]
        pat2 = None if pattern is None else pattern.repeat(1, 1, 2, 2)
        x2 = G.synthesis(ws, pat2, tiled_in, size=2 * m, phase=phase)
    return float((x2 - x.repeat(1, 1, 2, 2)).abs().max())


def _window(mat: Material, n: int) -> Material:
    if mat.size == (n, n):
        return mat
    return mat.map_tensors(lambda t: t[..., :n, :n])


def _finite(tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


# ------------------------------------------------------------------------------------------------
# parametrisations
# ------------------------------------------------------------------------------------------------
class _GanParams:
    """W+N latent of a generator -> Material."""

    def __init__(self, G, cls: str, pattern: Optional[torch.Tensor], m: int, init: str, seed: int,
                 embed_steps: int, lr: float, events: list):
        self.G, self.cls, self.pattern, self.m = G, cls, pattern, m
        G.requires_grad_(False).eval()
        try:
            G.check_size(m)
        except ValueError as e:
            raise ValueError(f"material size {m} does not fit the {cls} generator: {e}") from None
        gen = torch.Generator().manual_seed(int(seed))
        dev = G.w_avg.device
        if init == "mean":
            w = G.w_avg.detach().clone()
            if float(w.abs().sum()) == 0.0:  # an untrained / freshly built model has no running mean
                w = G.mean_w(n=2048, seed=seed)
                events.append("w_avg is zero (untrained model): using the mean of 2048 mapped z")
            ws = w.view(1, 1, -1).repeat(1, G.num_ws, 1)
        elif init == "random":
            z = torch.randn(1, G.z_dim, generator=gen).to(dev)
            with torch.no_grad():
                ws = G.mapping_forward(z, update_w_avg=False)
        else:
            ws = embed_neutral(G, cls, pattern, steps=embed_steps, lr=lr, seed=seed)
        self.ws = ws.detach().clone().requires_grad_(True)
        self.noise = [n.detach().clone().requires_grad_(True) for n in G.make_noise(1, m, generator=gen)]
        # phase-aligned generators: fix the pattern's phase once, so that optimising the noise (which breaks
        # ties of symmetric patterns) can never switch it mid-capture
        self.phase = G.pattern_phase(pattern, self.noise[0]) if G.phase_aligned else None

    def tensors(self) -> list[torch.Tensor]:
        return [self.ws, *self.noise]

    def maps(self) -> torch.Tensor:
        return self.G.synthesis(self.ws, self.pattern, self.noise, size=self.m, phase=self.phase)


class _PixelParams:
    """Sigmoid logits of every map (flat grey start)."""

    def __init__(self, cls: str, m: int, init_value: float = 0.5):
        c = get_class(cls).channels
        logit = math.log(init_value / (1 - init_value))
        self.logits = torch.full((1, c, m, m), logit, requires_grad=True)

    def tensors(self) -> list[torch.Tensor]:
        return [self.logits]

    def maps(self) -> torch.Tensor:
        return torch.sigmoid(self.logits)


def embed_neutral(G, cls: str, pattern: Optional[torch.Tensor], steps: int = 300, lr: float = 0.02,
                  seed: int = 0) -> torch.Tensor:
    """Fit W (one w broadcast to all layers, then W+) so that G renders a flat neutral material.

    Works at the generator's training resolution (the top-left training-size window of the pattern for
    conditional models) with fixed noise. Target: albedo 0.5, roughness 0.5 (metal: 0.3 and metallic 0.9)
    and a flat normal (height gradients 0). Returns (1, num_ws, w_dim), detached.
    """
    res = G.cfg.res
    pat = None
    if G.cfg.conditional:
        if pattern is None:
            raise ValueError("embed initialisation of a conditional generator needs the pattern")
        pat = pattern[..., :res, :res] if pattern.shape[-1] >= res else resize_image(pattern, res)
    gen = torch.Generator().manual_seed(int(seed) + 7)
    noise = G.make_noise(1, res, generator=gen)
    w0 = G.w_avg.detach().clone()
    if float(w0.abs().sum()) == 0.0:
        w0 = G.mean_w(n=2048, seed=seed)
    ws = w0.view(1, 1, -1).repeat(1, G.num_ws, 1).requires_grad_(True)
    tgt = get_class(cls).embed_target
    opt = torch.optim.Adam([ws], lr=lr)
    for _ in range(int(steps)):
        x = G.synthesis(ws, pat, noise, size=res)
        loss = F.mse_loss(x[:, :3], torch.full_like(x[:, :3], tgt["albedo"]))
        loss = loss + F.mse_loss(x[:, 4:5], torch.full_like(x[:, 4:5], tgt["roughness"]))
        h = x[:, 3:4]
        gx = torch.roll(h, 1, 3) - torch.roll(h, -1, 3)
        gy = torch.roll(h, 1, 2) - torch.roll(h, -1, 2)
        loss = loss + (gx ** 2 + gy ** 2).mean() * float(G.cfg.height_scale) ** 2
        if x.shape[1] > 5 and tgt["metallic"] is not None:
            loss = loss + F.mse_loss(x[:, 5:6], torch.full_like(x[:, 5:6], tgt["metallic"]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return ws.detach()


# ------------------------------------------------------------------------------------------------
# the capture
# ------------------------------------------------------------------------------------------------
def capture(photo: torch.Tensor, cls: str, pattern: Optional[torch.Tensor] = None, generator=None,
            options: CaptureOptions | None = None, renderer=None,
            callback: Callable[[int, dict], Any] | None = None, **overrides) -> CaptureResult:
    """Capture a tileable material from one display-encoded flash photo.

    Args:
        photo: (1, 3, H, W) display-encoded target in [0, 1] (square; resized to ``options.size``).
        cls: material class (one of ``tile``, ``leather``, ``stone``, ``metal``).
        pattern: (1, 1, M, M) condition pattern in [0, 1] for conditional classes (GAN method). ``M`` is
            the material side: ``M = N`` for a pattern of the photo's extent, ``M = k N`` for a k times
            larger material (see the module docstring).
        generator: a :class:`~tilegen_mi.nets.TileGenerator` (GAN method); ``None`` loads the shipped
            ``cls`` model with :func:`tilegen_mi.nets.load_generator`.
        options: :class:`CaptureOptions`; keyword ``overrides`` replace single fields.
        renderer: a renderer object ``r(material, seed=None, light_scale=1.0) -> (B, 3, H, W)`` (linear)
            used instead of ``options.renderer`` (a string here sets ``options.renderer``).
        callback: called as ``callback(step, record)`` after every step (e.g. for logging; an exception
            raised there, such as KeyboardInterrupt, aborts the capture).

    Returns:
        A :class:`CaptureResult`.

    Raises:
        ValueError: bad inputs (missing/unneeded pattern, sizes that do not fit, a generator of another
            class, non-finite photo).
        CaptureDiverged: NaN/Inf persisted after ``options.max_rollbacks`` roll-backs.
    """
    t_start = time.perf_counter()
    if isinstance(renderer, str):  # a renderer name is an option, not an object
        overrides["renderer"], renderer = renderer, None
    options = dataclasses.replace(options or CaptureOptions(), **overrides).validate()
    if cls not in CLASSES:
        raise ValueError(f"unknown material class {cls!r}; expected one of {CLASSES}")
    if not isinstance(photo, torch.Tensor) or photo.ndim != 4 or photo.shape[:2] != (1, 3):
        raise ValueError(f"photo must be a (1, 3, H, W) tensor, got "
                         f"{tuple(photo.shape) if isinstance(photo, torch.Tensor) else type(photo).__name__}")
    if photo.shape[-1] != photo.shape[-2]:
        raise ValueError(f"photo must be square, got {photo.shape[-1]}x{photo.shape[-2]}; crop it first "
                         f"(tilegen capture centre-crops automatically)")
    if not torch.isfinite(photo).all():
        raise ValueError("photo contains NaN or Inf")
    n = int(options.size)
    target = resize_image(photo.detach().float().clamp(0, 1), n).clamp(0, 1)
    events: list[str] = []
    gmeta = None

    # ---- material size and pattern -------------------------------------------------------------
    conditional = cls in CONDITIONAL_CLASSES
    if options.method == "gan" and conditional:
        if pattern is None:
            raise ValueError(f"class {cls!r} is conditional: the GAN capture needs a pattern "
                             f"(--pattern FILE: 1 = brick face, 0 = grout for tile; a crease map for leather)")
        if pattern.ndim != 4 or pattern.shape[:2] != (1, 1) or pattern.shape[-1] != pattern.shape[-2]:
            raise ValueError(f"pattern must be a square (1, 1, M, M) tensor, got {tuple(pattern.shape)}")
        m = int(pattern.shape[-1])
        if m < n:
            raise ValueError(f"pattern side {m} is smaller than the capture size {n}; the pattern must cover "
                             f"at least the photo")
        if options.scale not in (None, 1) and options.scale * n != m:
            raise ValueError(f"scale {options.scale} disagrees with the pattern ({m} px for a {n} px capture)")
        pattern = pattern.detach().float().clamp(0, 1)
    else:
        if pattern is not None:
            events.append(f"pattern ignored: {'the pixel method' if options.method == 'pixel' else cls} "
                          f"takes no pattern")
            pattern = None
        m = n * int(options.scale or 1)

    # ---- model, renderer, loss -------------------------------------------------------------------
    init = options.init or CLASS_INIT[cls]
    options = dataclasses.replace(options, init=init if options.method == "gan" else None)
    G = None
    if options.method == "gan":
        if generator is None:
            from ..nets import load_generator

            generator, gmeta = load_generator(cls)
        G = generator
        gcls = getattr(G.cfg, "material_class", None)
        if gcls is not None and gcls != cls:
            raise ValueError(f"the generator is a {gcls!r} model, but the capture class is {cls!r}")
        if bool(G.cfg.conditional) != conditional:
            raise ValueError(f"the generator is {'conditional' if G.cfg.conditional else 'unconditional'}, "
                             f"which does not match class {cls!r}")
    if renderer is None:
        renderer = make_renderer(options, n)
    extractor = get_extractor(options.extractor, weights=options.vgg_weights)
    loss_fn = CaptureLoss(target, extractor, l1_weight=options.l1_weight)
    h0 = options.height_scale or initial_height_scale(cls, m, G)
    log_h = torch.tensor(math.log(h0), requires_grad=options.optimize_scales)
    log_l = torch.tensor(math.log(options.light_scale), requires_grad=options.optimize_scales)
    t_setup = time.perf_counter()

    if G is not None:
        params = _GanParams(G, cls, pattern, m, init, options.seed, options.embed_steps, options.lr, events)
    else:
        params = _PixelParams(cls, m)
    t_init = time.perf_counter()
    variables = params.tensors() + ([log_h, log_l] if options.optimize_scales else [])
    opt = torch.optim.Adam(variables, lr=options.lr, betas=(0.9, 0.999))
    shift_gen = torch.Generator().manual_seed(int(options.seed) + 1)

    def make_material(dy: int = 0, dx: int = 0) -> Material:
        x = params.maps()
        mat = Material.from_channels(x, height_scale=log_h.exp(), material_class=cls)
        if dy or dx:
            mat = mat.roll(dy, dx)
        return _window(mat, n)

    def evaluate(mat: Material, seed: int) -> tuple[dict, torch.Tensor]:
        img = renderer(mat, seed=seed, light_scale=log_l.exp())
        return loss_fn(tonemap(img)), img

    # ---- optimisation ------------------------------------------------------------------------------
    from ..util import progress

    history: list[dict] = []
    rollbacks = 0
    lr = options.lr
    bar = progress(range(options.steps), total=options.steps, desc=f"capture {cls} ({options.method})",
                   disable=None if options.progress else True)
    step_times = []
    for step in bar:
        t0 = time.perf_counter()
        shifted = bool(options.shift and step % 2 == 1)
        dy = dx = 0
        if shifted:
            dy, dx = (int(v) for v in torch.randint(0, m, (2,), generator=shift_gen))
        snapshot = ([v.detach().clone() for v in variables], copy.deepcopy(opt.state_dict()))
        losses, _ = evaluate(make_material(dy, dx), options.seed * 100003 + step)
        total = losses["total"].sum()
        ok = bool(torch.isfinite(total))
        if ok:
            opt.zero_grad(set_to_none=True)
            total.backward()
            ok = _finite(v.grad for v in variables if v.grad is not None)
            if ok:
                opt.step()
                ok = _finite(v.detach() for v in variables)
        if not ok:
            rollbacks += 1
            with torch.no_grad():
                for v, s in zip(variables, snapshot[0]):
                    v.copy_(s)
            opt.load_state_dict(snapshot[1])
            lr *= 0.5
            for g in opt.param_groups:
                g["lr"] = lr
            events.append(f"step {step}: non-finite loss/gradient/variable; rolled back, lr -> {lr:g}")
            if rollbacks > options.max_rollbacks:
                raise CaptureDiverged(
                    f"capture diverged: NaN/Inf at step {step} after {options.max_rollbacks} roll-backs "
                    f"(lr halved each time, now {lr:g}). Try a smaller --lr, another --init or --seed, or "
                    f"check the photo and scene.")
        rec = {"step": step, "total": float(losses["total"].detach().sum()),
               "style": float(losses["style"].detach().sum()),
               "l1": float(losses["l1"].detach().sum()), "shifted": shifted, "height_scale": float(log_h.detach().exp()),
               "light_scale": float(log_l.detach().exp()), "lr": lr, "ok": ok,
               "seconds": time.perf_counter() - t0}
        step_times.append(rec["seconds"])
        history.append(rec)
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{rec['total']:.4g}", refresh=False)
        if callback is not None:
            callback(step, rec)
    t_opt = time.perf_counter()

    # ---- final unshifted pass -----------------------------------------------------------------------
    with torch.no_grad():
        x = params.maps().detach()
        mat_full = Material.from_channels(x, height_scale=float(log_h.detach().exp()), material_class=cls)
        losses, img = evaluate(_window(mat_full, n), options.seed * 100003 + options.steps)
        final = {k: float(v.sum()) for k, v in losses.items()}
        final["style_distance"] = float(style_distance_to(tonemap(img), loss_fn.target_grams, extractor).sum())
    if not math.isfinite(final["total"]):
        raise CaptureDiverged("capture produced a non-finite final render; try a smaller --lr")
    meta = {"source": "capture", "method": options.method, "init": options.init, "light_scale": float(log_l.detach().exp()),
            "capture_size": n, "steps": options.steps, "seed": options.seed}
    if gmeta is not None:
        meta["generator"] = gmeta.get("path")
    material = mat_full.replace(meta=meta)
    latent = None
    if G is not None:
        latent = {"ws": params.ws.detach().clone(), "noise": [t.detach().clone() for t in params.noise],
                  "phase": params.phase}
        final["periodicity_error"] = periodicity_error(G, latent, pattern)
    t_end = time.perf_counter()
    timings = {"setup": t_setup - t_start, "init": t_init - t_setup, "optimise": t_opt - t_init,
               "per_step": (sum(step_times) / len(step_times)) if step_times else 0.0,
               "first_step": step_times[0] if step_times else 0.0,
               "per_step_after_first": (sum(step_times[1:]) / (len(step_times) - 1)) if len(step_times) > 1 else 0.0,
               "final": t_end - t_opt, "total": t_end - t_start}
    return CaptureResult(material=material, render=img.detach(), target=target, pattern=pattern,
                         history=history, final=final, timings=timings, options=options, latent=latent,
                         events=events, generator_meta=gmeta)


# ------------------------------------------------------------------------------------------------
# files -> tensors
# ------------------------------------------------------------------------------------------------
def load_inputs(photo_path, cls: str, pattern_path=None, size: int = 256, method: str = "gan",
                scale: Optional[int] = None, notice: Callable[[str], Any] = print) -> tuple:
    """Read and check the photo (and pattern) of a capture.

    The photo is decoded (PNG/JPEG/EXR, see :func:`tilegen_mi.maps.images.load_image`); a non-square photo is
    centre-cropped with a notice. The pattern must be square (a non-square pattern is an error, since its
    aspect cannot match the square capture) and at least as large as the (cropped) photo; a pattern k times
    the photo's side gives a k times larger material (side ``k * size``). It is checked against the class
    conventions (:func:`tilegen_mi.data.patterns.validate_pattern`).

    Returns:
        (photo (1, 3, size, size) display [0, 1], pattern (1, 1, M, M) or None, info dict).

    Raises:
        FileNotFoundError, ValueError: naming the file and the fix.
    """
    from pathlib import Path

    from ..maps import center_crop, is_exr, load_image, resize

    info: dict = {"photo": str(photo_path)}
    img = load_image(photo_path, "rgb", crop="none")
    h, w = img.shape[-2:]
    info["photo_size"] = [int(w), int(h)]
    if h != w:
        s = min(h, w)
        notice(f"notice: {photo_path} is {w}x{h}, not square; using the centred {s}x{s} crop")
        img = center_crop(img)
        info["cropped"] = True
    side = img.shape[-1]
    if is_exr(Path(photo_path)):
        img = tonemap(img)
    photo = resize(img.clamp(0, 1), size, "area").clamp(0, 1) if side != size else img.clamp(0, 1)
    conditional = cls in CONDITIONAL_CLASSES and method == "gan"
    pattern = None
    if pattern_path is not None and not conditional:
        notice(f"notice: --pattern is ignored ({'pixel method' if method == 'pixel' else cls + ' is unconditional'})")
    if conditional:
        if pattern_path is None:
            raise ValueError(f"class {cls!r} is conditional: pass --pattern FILE (tile: 1 = brick face, 0 = "
                             f"grout; leather: crease map), of the photo's extent or an integer multiple of it")
        pat = load_image(pattern_path, "gray", crop="none")
        ph, pw = pat.shape[-2:]
        info["pattern"] = str(pattern_path)
        info["pattern_size"] = [int(pw), int(ph)]
        if ph != pw:
            raise ValueError(f"{pattern_path}: pattern is {pw}x{ph} but the capture is square (photo "
                             f"{side}x{side} after cropping); give a square pattern of the photo's extent")
        k = pw / side
        if k < 1 - 1e-6:
            raise ValueError(f"{pattern_path}: pattern is {pw}x{ph}, smaller than the photo ({side}x{side}); "
                             f"resize it to {side}x{side} (same extent as the photo) or to a multiple for a "
                             f"larger material")
        if abs(k - round(k)) > 1e-6:
            raise ValueError(f"{pattern_path}: pattern side {pw} is not an integer multiple of the photo side "
                             f"{side}; use {side} (same extent) or {side * max(1, round(k))} "
                             f"({max(1, round(k))}x larger material)")
        k = int(round(k))
        if scale not in (None, k):
            raise ValueError(f"--scale {scale} disagrees with the pattern, which is {k}x the photo")
        from ..data.patterns import validate_pattern

        pat = pat.clamp(0, 1)
        validate_pattern(cls, pat, str(pattern_path))
        pattern = resize(pat, size * k, "area").clamp(0, 1) if pw != size * k else pat
        info["material_scale"] = k
    return photo, pattern, info


__all__ = ["capture", "CaptureOptions", "CaptureResult", "CaptureDiverged", "load_inputs", "embed_neutral",
           "initial_height_scale", "periodicity_error", "make_renderer", "METHODS", "INITS", "CLASS_INIT"]
