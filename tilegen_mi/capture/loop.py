"""Inverse rendering from one flash photo (paper section 4): optimise the generator's W+N latent (or, for the
baseline, the maps themselves) so that the rendered material matches the photo.

Variables (GAN method, ``method="gan"``):

* ``ws`` (1, num_ws, w_dim): the W+ style vectors, initialised by ``init``:
  ``mean`` (the generator's ``w_avg``), ``random`` (one mapped random z), ``embed`` (W fitted to a flat
  neutral material: albedo 0.5, roughness 0.5 — metal: roughness 0.3, metallic 0.9 — and a flat normal),
  ``best`` (the lowest loss of ``w_avg`` and several random latents) or ``race`` (``embed`` and ``best`` each
  run the first ``race_steps`` steps, the lower loss goes on), see :mod:`.start`;
* every noise map of the generator (N(0, 1) initialisation);
* ``log(height_scale)``: the height-to-normal intensity, initialised at the class value;
* ``log(light_scale)``: the flash intensity multiplier, initialised at 1;
* the camera's smooth exposure field (:class:`~tilegen_mi.capture.params.CameraField`: a low-order
  polynomial in log gain, fixed in the photo's frame), which takes the vignetting and the flash falloff
  that the co-located point light does not model.

The per-pixel methods optimise sigmoid logits of every map instead (flat grey start), with the same scales
and field: ``pixel`` (the fair baseline) with a pixel-aligned L1 loss on the full-resolution render and no
translations, ``pixel-style`` with the GAN method's loss and translations.

Loss (GAN, ``pixel-style``): :class:`~tilegen_mi.capture.losses.CaptureLoss` on ``tonemap(render * field)``
plus ``band_weight`` times the albedo's lowest-frequency amplitude (:func:`tilegen_mi.tiling.band_amplitudes`).
On every step the maps are rolled by a random circular translation before rendering (the photo and the
field are not moved), so the loss sees every part of the material, its wrap-around border included, and
cannot explain image-fixed light by the material; the final pass is unshifted. One Adam (lr 0.02, 500
steps by default) over all variables.

Coarse to fine (``coarse``, one photo, style-loss methods): the first ``coarse`` x ``steps`` steps render
the 2x2-averaged maps at N/2 against the photo at N/2 (render, style features and L1 at a quarter of the
pixels; the generator still draws the full maps); the rest and the final pass are at N, with the same
variables and the same Adam.

Several photos (``views``): the loss is summed over the photos; the ``pixel`` method's is pixel-aligned per
photo (full-resolution L1, as for one photo), and the camera field is off by default (each rectified photo's
flash falloff is in its geometry; one image-fixed field for all photos would take up what the material should
explain and would not carry over to another photo).

Refinement (``refine > 0``, GAN method; by default :data:`~.options.REFINE_MULTI` x ``steps`` steps with
several photos):
the final GAN maps become per-pixel logits, optimised coarse to fine (``refine_levels`` residual levels,
:class:`~.params.CoarseToFine`) plus ``refine_weight`` times their mean absolute difference from the GAN maps
(the prior keeps them plausible, the photos add what they see). ``output="tileable"`` (default): the capture
loss with translations; per-pixel maps on the torus tile exactly by construction. ``output="aligned"``: the
pixel-aligned loss of every photo, never shifted: maps registered to the sample in the photos. The result's
``final["refinement"]`` (and run.json) records it; the latent stays the GAN stage's.

Larger output: the material is ``M x M`` with ``M = k * N`` (``N`` = capture resolution; a pattern k times
larger than the photo, or ``scale=k`` for unconditional classes). Every loss evaluation renders an
``N x N`` window of it (the top-left window of the rolled maps) in the photo's scene, so the
material keeps the photo's feature scale (rendering the whole ``M x M`` material on the photo's plane would
shrink every feature k times, and downsampling would change the texture statistics). The random
translations move every part of the material through the window.

Non-finite values: when the loss, a gradient or an updated variable becomes NaN/Inf, the step is undone
(variables and Adam state restored to the last finite state) and the learning rate is halved; after
``max_rollbacks`` such events the capture stops with :class:`~tilegen_mi.errors.CaptureDiverged`.

The options and the result are in :mod:`.options`, the two parametrisations in :mod:`.params`, the input
checks in :mod:`.inputs`.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Optional

import torch

from ..classes import CONDITIONAL_CLASSES, get_class
from ..errors import CaptureDiverged, InputError
from ..features import get_extractor, style_distance_to
from ..maps.color import tonemap
from ..maps.material import Material
from ..maps.resample import resize
from ..system.threads import drjit_threads
from ..nets import load_model
from ..system.cpu import resolve_precision
from ..tiling import boundary_band
from .inputs import check_inputs
from .losses import CaptureLoss, RegionLoss, pixel_loss
from .options import FINAL_SPP, CLASS_INIT, CLASS_REGION_WEIGHT, REFINE_LR, REFINE_MULTI, CaptureOptions, CaptureResult
from .params import CameraField, CoarseToFine, GanParams, PixelParams, prepare_generator
from .stage import Objective, Stage
from .start import initial_ws, race_starts, select_start

__all__ = ["capture", "initial_height_scale", "make_renderer",
           "periodicity_error"]


def initial_height_scale(cls: str, material_res: int, generator=None) -> float:
    """Initial normal intensity for a capture at ``material_res`` pixels per tile.

    GAN method: the generator's training intensity times the class's ``height_init_ratio`` (the generator's
    maps keep their per-pixel slope statistics at any output size). Pixel method (``generator=None``): the
    class intensity at this resolution (``I_512 * res / 512``) times the same ratio.
    """
    mc = get_class(cls)
    if generator is not None:
        return float(generator.cfg.height_scale) * mc.height_init_ratio
    return mc.height_scale_at(material_res) * mc.height_init_ratio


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


def _check_generator(G, cls: str, conditional: bool) -> None:
    gcls = getattr(G.cfg, "material_class", None)
    if gcls is not None and gcls != cls:
        raise InputError(f"the generator is a {gcls!r} model, but the capture class is {cls!r}")
    if bool(G.cfg.conditional) != conditional:
        raise InputError(f"the generator is {'conditional' if G.cfg.conditional else 'unconditional'}, "
                         f"which does not match class {cls!r}")


# ------------------------------------------------------------------------------------------------
# the capture
# ------------------------------------------------------------------------------------------------
def capture(photo: torch.Tensor, cls: str, pattern: Optional[torch.Tensor] = None, generator=None,
            options: CaptureOptions | None = None, renderer=None,
            callback: Callable[[int, dict], Any] | None = None, views=None, **overrides) -> CaptureResult:
    """Capture a tileable material from one display-encoded flash photo.

    Args:
        photo: (1, 3, H, W) display-encoded target in [0, 1] (square; resized to ``options.size``).
        cls: material class (one of ``tile``, ``leather``, ``stone``, ``metal``).
        pattern: (1, 1, M, M) condition pattern in [0, 1] for conditional classes (GAN method). ``M`` is
            the material side: ``M = N`` for a pattern of the photo's extent, ``M = k N`` for a k times
            larger material (see the module docstring and :func:`~tilegen_mi.capture.inputs.pattern_multiple`).
        generator: a :class:`~tilegen_mi.nets.TileGenerator` (GAN method); ``None`` loads the shipped
            ``cls`` model (:func:`tilegen_mi.nets.load_model`).
        options: :class:`CaptureOptions`; keyword ``overrides`` replace single fields.
        renderer: a renderer object ``r(material, seed=None, light_scale=1.0) -> (B, 3, H, W)`` (linear)
            used instead of ``options.renderer`` (a string here sets ``options.renderer``).
        callback: called as ``callback(step, record)`` after every step (e.g. for logging; an exception
            raised there, such as KeyboardInterrupt, aborts the capture).
        views: several photos of one material (:class:`~tilegen_mi.capture.multi.PhotoViews`): its
            ``renderer`` (one image per photo), ``loss(extractor, l1_weight)`` (summed over the photos) and
            ``variables()`` (per-photo exposure) replace the one-photo renderer and loss.

    Returns:
        A :class:`CaptureResult`; ``generator`` is the generator's recorded ``source`` (if it has one).

    Raises:
        InputError: bad options or inputs (missing/unneeded pattern, sizes that do not fit, a generator of
            another class, non-finite photo).
        CaptureDiverged: NaN/Inf persisted after ``options.max_rollbacks`` roll-backs.
    """
    t_start = time.perf_counter()
    if isinstance(renderer, str):  # a renderer name is an option, not an object
        overrides["renderer"], renderer = renderer, None
    options = dataclasses.replace(options or CaptureOptions(), **overrides).validate()
    with drjit_threads(options.threads):  # the renders' pool too (one thread: bit-reproducible)
        return _capture(photo, cls, pattern, generator, options, renderer, callback, views, t_start)


def _capture(photo, cls, pattern, generator, options: CaptureOptions, renderer, callback, views,
             t_start: float) -> CaptureResult:
    """:func:`capture` with validated ``options``, inside its Dr.Jit thread block."""
    target, pattern, m, events = check_inputs(photo, cls, pattern, options.method, options.size, options.scale)
    n = int(options.size)

    # ---- model, renderer, loss -------------------------------------------------------------------
    init = options.init or CLASS_INIT[cls]
    several = views is not None and len(views.views) > 1
    refine = options.refine if options.refine is not None else (round(REFINE_MULTI * options.steps) if several
                                                                 else 0)
    region_given = options.region_weight is not None  # a class default is applied where it can be, silently
    region_weight = options.region_weight if region_given else CLASS_REGION_WEIGHT[cls]
    options = dataclasses.replace(options, init=init if options.method == "gan" else None,
                                  region_weight=region_weight,
                                  refine=refine if options.method == "gan" else 0,
                                  refine_lr=options.refine_lr if options.refine_lr is not None else
                                  REFINE_LR[options.output],
                                  camera_field=options.camera_field if options.camera_field is not None else
                                  (0 if several else 2))
    if options.threads:
        torch.set_num_threads(int(options.threads))
    choice = resolve_precision(options.precision, threads=options.threads)
    options = dataclasses.replace(options, precision=choice.precision)
    if choice.notice:
        events.append(choice.notice)
    G = None
    if options.method == "gan":
        G = load_model(cls)[0] if generator is None else generator
        _check_generator(G, cls, cls in CONDITIONAL_CLASSES)
    source = getattr(G, "source", None)
    own_renderer = renderer is None and views is None  # a renderer this capture makes (so also at N/2)
    if views is not None:
        renderer = views.renderer
    if renderer is None:
        renderer = make_renderer(options, n)
    extractor = get_extractor(options.extractor, weights=options.vgg_weights)
    aligned = options.method == "pixel"  # the fair baseline: pixel-aligned loss, never shifted
    if views is not None:
        loss_fn = views.loss(extractor, options.l1_weight, aligned=aligned)
    else:
        loss_fn = pixel_loss(target, extractor) if aligned else CaptureLoss(target, extractor,
                                                                          l1_weight=options.l1_weight)
    h0 = options.height_scale or initial_height_scale(cls, m, G)
    log_h = torch.tensor(math.log(h0), requires_grad=options.optimize_scales)
    log_l = torch.tensor(math.log(options.light_scale), requires_grad=options.optimize_scales)
    field = CameraField(n, options.camera_field, options.camera_field_limit)
    t_setup = time.perf_counter()

    if G is not None:
        prepare_generator(G, cls, m)
        if init != "race":  # the race builds one parametrisation per start (race_starts)
            gen = torch.Generator().manual_seed(int(options.seed))
            params = GanParams(G, pattern, m, initial_ws(G, cls, pattern, init, gen, options, events), gen,
                               precision=options.precision)
    else:
        params = PixelParams(cls, m)
    t_init = time.perf_counter()
    scales = [log_h, log_l] if options.optimize_scales else []
    if views is not None:  # per-photo exposure scales of a multi-photo capture
        scales = scales + views.variables()
    band_weight = 0.0 if aligned else options.band_weight
    region = None
    if options.region_weight and pattern is not None and views is None and not aligned:
        region = RegionLoss(target, pattern, options.region_weight)
        events.append(f"region term: the pattern aligned to the photo at shift {region.shift} (correlation "
                      f"{region.correlation:+.2f})")
    elif options.region_weight and region_given:
        events.append("region_weight ignored: the region term needs one photo and a pattern, and a style-loss "
                      "method")
    objective = Objective(cls, n, renderer, loss_fn, field, log_h, log_l, band_weight, region=region)
    def make_stage():
        return Stage(objective, options, m, aligned=aligned, events=events, callback=callback)

    stage = make_stage()
    coarse = _coarse_schedule(options, objective, target, extractor, own_renderer)
    selection = race = adam = None
    done = 0  # steps already run (by the race's winner)
    if G is not None and init == "race":
        params, stage, adam, race = race_starts(G, cls, pattern, m, options, events, make_stage, objective, coarse,
                                                views.targets if views is not None else target,
                                                scales + field.tensors())
        selection, done = race["init_selection"], race["steps"]
        events.append(f"init race: {race['chosen']} goes on (mean loss of the last steps of {race['steps']}: "
                      + ", ".join(f"{s} {v:.4f}" for s, v in zip(race["starts"], race["losses"])) + ")")
        t_init = time.perf_counter()
    elif G is not None and init == "best":
        selection = select_start(params, coarse[1] if coarse else objective,
                                 views.targets if views is not None else target, options.init_candidates,
                                 options.seed)
        events.append(f"init best: candidate {selection['chosen']} of {selection['candidates']} (0 = w_avg), "
                      f"loss {selection['losses'][selection['chosen']]:.4f} against {selection['losses'][0]:.4f} "
                      f"for w_avg")
        t_init = time.perf_counter()

    # ---- optimisation ------------------------------------------------------------------------------
    if coarse and done:
        coarse = (coarse[0] - done, coarse[1]) if coarse[0] > done else None
    stage.run(options.method, options.steps - done, params.maps, params.tensors() + scales + field.tensors(),
              options.lr, offset=done, coarse=coarse, opt=adam)
    latent = params.latent()
    refinement = None
    if options.refine:
        with torch.no_grad():
            anchor = params.maps(full=True).detach()
        params, refinement, objective = _refine(options, objective, stage, anchor, target, extractor, views,
                                                scales + field.tensors())
    t_opt = time.perf_counter()

    # ---- final unshifted pass -----------------------------------------------------------------------
    final_spp = options.spp
    if own_renderer and hasattr(objective.renderer, "with_spp") and options.spp < FINAL_SPP:
        final_spp = FINAL_SPP
        objective = dataclasses.replace(objective, renderer=objective.renderer.with_spp(final_spp))
    with torch.no_grad():
        x = params.maps(full=True).detach()
        mat_full = Material.from_channels(x, height_scale=float(log_h.detach().exp()), material_class=cls)
        losses, img = objective(x, stage.step_seed(options.steps + options.refine))
        final = {k: float(v.sum()) for k, v in losses.items()}
        final["style_distance"] = float(style_distance_to(tonemap(img), loss_fn.target_grams, extractor).sum())
    if not math.isfinite(final["total"]):
        raise CaptureDiverged("capture produced a non-finite final render; try a smaller --lr")
    final["coarse"] = {"steps": coarse[0] if coarse else 0, "render_size": coarse[1].n if coarse else n}
    if selection is not None:
        final["init_selection"] = selection
    if race is not None:
        final["init_race"] = {k: v for k, v in race.items() if k != "init_selection"}
    if stage.restorations:
        final["restored"] = stage.restorations
    if region is not None:
        final["region_term"] = {"weight": region.weight, "photo_shift": region.shift,
                                "correlation": round(region.correlation, 4),
                                "photo_faces": [round(float(v), 4) for v in region.photo_in],
                                "photo_rest": [round(float(v), 4) for v in region.photo_out]}
    if hasattr(objective.renderer, "with_spp"):
        final["spp"] = {"steps": options.spp, "final": final_spp}
    final["camera_field"] = field.record()
    final["boundary_band"] = boundary_band(x[:, :3])
    meta = {"source": "capture", "method": options.method, "init": options.init, "light_scale": float(log_l.detach().exp()),
            "capture_size": n, "steps": options.steps, "refine": options.refine, "seed": options.seed}
    if source is not None:
        meta["generator"] = source.get("path")
    material = mat_full.replace(meta=meta)
    if refinement is not None:
        with torch.no_grad():
            refinement["mean_change"] = {k: round(float(v), 5) for k, v in zip(
                _channel_names(cls), (x - anchor).abs().mean((0, 2, 3)))}
        final["refinement"] = refinement
        meta["refinement"] = refinement
    if latent is not None:
        # the generator's exact tileability; refined maps are per-pixel maps on the torus (periodic by
        # construction), this checks the GAN stage they started from
        final["periodicity_error"] = periodicity_error(G, latent, pattern)
    t_end = time.perf_counter()
    timings = {"setup": t_setup - t_start, "init": t_init - t_setup, "optimise": t_opt - t_init,
               **stage.timings(), "final": t_end - t_opt, "total": t_end - t_start}
    return CaptureResult(material=material, render=img.detach(), target=target, pattern=pattern,
                         history=stage.history, final=final, timings=timings, options=options, latent=latent,
                         events=events, generator=source, precision=choice.to_json())


def _coarse_schedule(options: CaptureOptions, objective: Objective, target: torch.Tensor, extractor,
                     own_renderer: bool) -> Optional[tuple[int, Objective]]:
    """``(k, objective at N/2)`` for the first ``k = round(coarse x steps)`` steps of a one-photo style-loss
    capture (``CaptureOptions.coarse``), or None where the schedule does not apply: the pixel-aligned
    baseline, several photos or a renderer passed in (``own_renderer`` False), N not divisible by 4, or
    ``coarse`` 0. The coarse objective renders the 2x2-averaged maps at N/2 with its own renderer and camera
    field sample (the field's coefficients shared) and scores them against the photo resized to N/2."""
    n = objective.n
    k = round(options.coarse * options.steps)
    if not k or not own_renderer or options.method == "pixel" or n % 4:
        return None
    half = n // 2
    loss = CaptureLoss(resize(target, half, "area"), extractor, l1_weight=options.l1_weight)
    return k, dataclasses.replace(objective, n=half, renderer=make_renderer(options, half), loss_fn=loss,
                                  field=objective.field.resized(half), pool=2)


def _channel_names(cls: str) -> list:
    return ["albedo_r", "albedo_g", "albedo_b", "height", "roughness"] + (["metallic"] if get_class(cls).metallic
                                                                           else [])


def _refine(options: CaptureOptions, objective: Objective, stage: Stage, anchor: torch.Tensor, target, extractor,
            views, variables: list):
    """The per-pixel refinement after the GAN stage (module docstring): coarse to fine from the GAN maps
    ``anchor``, ``refine_weight`` x mean |maps - anchor| added. ``output="tileable"``: the capture loss with
    translations (the maps stay on the torus); ``"aligned"``: the pixel-aligned loss of every photo, never
    shifted. Returns (the refined parametrisation, the record of the refinement for run.json, the objective
    of the refinement)."""
    aligned = options.output == "aligned"
    if aligned:
        loss_fn = views.loss(extractor, options.l1_weight, aligned=True) if views is not None else \
            pixel_loss(target, extractor)
        objective = dataclasses.replace(objective, loss_fn=loss_fn, band_weight=0.0)
    stage = dataclasses.replace(stage, objective=objective, aligned=aligned or stage.aligned)
    m = anchor.shape[-1]
    sides = [max(1, m >> k) for k in range(options.refine_levels - 1, -1, -1)]
    sides = [r for r in sides if m % r == 0]
    params = CoarseToFine(anchor)
    done = 0
    for i, r in enumerate(sides):
        n_steps = options.refine // len(sides) + (options.refine % len(sides) if i == len(sides) - 1 else 0)
        params.level(r)
        stage.run("refine", n_steps, params.maps, params.tensors() + variables, options.refine_lr,
                  offset=options.steps + done,
                  extra=lambda x: {"prior": options.refine_weight * (x - anchor).abs().mean().reshape(1)})
        done += n_steps
    record = {"steps": options.refine, "output": options.output, "levels": sides, "lr": options.refine_lr,
              "prior_weight": options.refine_weight, "tileable": not aligned,
              "starts_from": "the GAN stage's maps (latent.safetensors)"}
    return params, record, objective
