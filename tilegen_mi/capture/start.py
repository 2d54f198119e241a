"""The starting latent of a GAN capture (``CaptureOptions.init``).

* ``mean``: the generator's ``w_avg`` broadcast to every layer;
* ``random``: one mapped random z;
* ``embed``: W fitted so that the generator draws a flat neutral material (:func:`embed_neutral`);
* ``best``: the lowest capture loss of ``w_avg`` and ``init_candidates`` mapped random z (:func:`select_start`),
  each scored by the capture's first-stage objective at the exposure that matches the photo;
* ``race``: ``embed`` and ``best`` each run the capture's first ``race_steps`` steps, and the one with the lower
  loss goes on (:func:`race_starts`). A start's loss before any step does not rank how far a start gets: on
  metal photos the embedding's start scores about twice the best random latent's and can still end lower.

:func:`initial_ws` gives the first three (and ``w_avg`` for ``best``); :func:`select_start` and
:func:`race_starts` run once the capture's objective exists.
"""
from __future__ import annotations

import math
from typing import Callable, Optional

import torch
import torch.nn.functional as F

from ..classes import get_class
from ..errors import InputError
from ..maps.color import luminance
from ..maps.resample import resize
from .options import CaptureOptions
from .params import GanParams
from .stage import Objective, Stage

__all__ = ["embed_neutral", "initial_ws", "select_start", "race_starts", "RACE_STARTS"]

#: the starts ``init="race"`` runs side by side
RACE_STARTS = ("embed", "best")
#: the last steps of each start whose mean loss decides the race
RACE_WINDOW = 20


def embed_neutral(G, cls: str, pattern: Optional[torch.Tensor], steps: int = 300, lr: float = 0.02,
                  seed: int = 0, precision: str = "fp32") -> torch.Tensor:
    """Fit W (one w broadcast to all layers, then W+) so that G renders a flat neutral material.

    Works at the generator's training resolution (the top-left training-size window of the pattern for
    conditional models) with fixed noise. Target: the class's ``embed_target`` (albedo 0.5, roughness 0.5;
    metal: 0.3 and metallic 0.9) and a flat normal (height gradients 0). ``precision="bf16"`` runs the
    generator under bfloat16 autocast (the loss stays float32). Returns (1, num_ws, w_dim), detached.
    """
    res = G.cfg.res
    pat = None
    if G.cfg.conditional:
        if pattern is None:
            raise InputError("embed initialisation of a conditional generator needs the pattern")
        pat = pattern[..., :res, :res] if pattern.shape[-1] >= res else resize(pattern, res, "bilinear")
    gen = torch.Generator().manual_seed(int(seed) + 7)
    noise = G.make_noise(1, res, generator=gen)
    w0 = G.w_avg.detach().clone()
    if float(w0.abs().sum()) == 0.0:
        w0 = G.mean_w(n=2048, seed=seed)
    ws = w0.view(1, 1, -1).repeat(1, G.num_ws, 1).requires_grad_(True)
    tgt = get_class(cls).embed_target
    opt = torch.optim.Adam([ws], lr=lr)
    for _ in range(int(steps)):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            x = G.synthesis(ws, pat, noise, size=res)
        x = x.float()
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


def initial_ws(G, cls: str, pattern: Optional[torch.Tensor], init: str, gen: torch.Generator,
               options: CaptureOptions, events: list) -> torch.Tensor:
    """The starting W+ (1, num_ws, w_dim) for ``init``: ``mean`` (``w_avg``), ``random`` (one mapped z drawn
    from ``gen``) or ``embed`` (:func:`embed_neutral`); ``best`` starts from ``w_avg`` here and
    :func:`select_start` then picks among it and random latents (``race`` is :func:`race_starts`)."""
    if init == "race":
        raise ValueError("init='race' starts through race_starts, not initial_ws")
    if init in ("mean", "best"):
        w = G.w_avg.detach().clone()
        if float(w.abs().sum()) == 0.0:  # an untrained / freshly built model has no running mean
            w = G.mean_w(n=2048, seed=options.seed)
            events.append("w_avg is zero (untrained model): using the mean of 2048 mapped z")
        return w.view(1, 1, -1).repeat(1, G.num_ws, 1)
    if init == "random":
        z = torch.randn(1, G.z_dim, generator=gen).to(G.w_avg.device)
        with torch.no_grad():
            return G.mapping_forward(z, update_w_avg=False)
    return embed_neutral(G, cls, pattern, steps=options.embed_steps, lr=options.lr, seed=options.seed,
                         precision=options.precision)


def select_start(params: GanParams, objective: Objective, target: torch.Tensor, candidates: int, seed: int) -> dict:
    """``init="best"``: the W+ start with the lowest capture loss among ``params``' current one (``w_avg``)
    and ``candidates`` mapped random z, each broadcast to every layer. ``target``: the (V, 3, N, N) display
    photos the objective scores against (their mean linear luminance sets each candidate's light scale).

    Each candidate's maps (the noise as initialised) are rendered unshifted by ``objective`` (the capture's
    first stage: at N/2 under the coarse-to-fine schedule), its exposure matched to the photo's (the light
    scale that equals the mean linear luminance), and scored with the objective's total loss at that light
    scale. A prior draws both layouts of a pattern (light bricks in dark grout and the other way round);
    ``w_avg`` is one of them, and a local optimiser started there keeps it. ``params.ws`` and
    ``objective.log_l`` are set to the winner's. ``seed`` draws the candidates (independently of the noise).

    Returns:
        ``{"candidates", "chosen" (0 = w_avg), "losses", "light_scales"}``.
    """
    G = params.G
    gen = torch.Generator().manual_seed(int(seed) + 1)
    starts = [params.ws.detach().clone()]
    with torch.no_grad():
        for _ in range(int(candidates)):
            z = torch.randn(1, G.z_dim, generator=gen).to(params.ws.device)
            starts.append(G.mapping_forward(z, update_w_avg=False))
        photo_lum = float(luminance(target.float().clamp(0, 1) ** 2.2).mean())
        losses, gains = [], []
        for w in starts:
            params.ws.data.copy_(w)
            x = params.maps(full=True)
            objective.log_l.data.zero_()
            _, img = objective(x, seed)
            gain = photo_lum / max(float(luminance(img.clamp(0, 1)).mean()), 1e-6)
            objective.log_l.data.fill_(math.log(gain))
            losses.append(float(objective(x, seed)[0]["total"].sum()))
            gains.append(gain)
    k = min(range(len(losses)), key=losses.__getitem__)
    params.ws.data.copy_(starts[k])
    objective.log_l.data.fill_(math.log(gains[k]))
    return {"candidates": len(starts), "chosen": k, "losses": [round(v, 5) for v in losses],
            "light_scales": [round(v, 4) for v in gains]}


def race_starts(G, cls: str, pattern: Optional[torch.Tensor], m: int, options: CaptureOptions, events: list,
                make_stage: Callable[[], Stage], objective: Objective, coarse: Optional[tuple[int, Objective]],
                target: torch.Tensor, shared: list) -> tuple[GanParams, Stage, torch.optim.Adam, dict]:
    """``init="race"``: each of :data:`RACE_STARTS` runs the capture's first ``k = min(race_steps, steps)``
    steps; the one whose mean total loss over its last :data:`RACE_WINDOW` steps is lower goes on.

    Both starts draw the same noise (``options.seed``), and each runs in its own :class:`~.stage.Stage` from
    ``make_stage()``, so both see the same translations and render seeds: the comparison is paired. ``shared``
    are the variables besides the latent that every start optimises in place (the height and light scales,
    the camera field, the per-photo exposures): each start begins from their values on entry, and the
    winner's values are restored at the end. ``objective`` / ``coarse``: the capture's objective and its
    coarse-to-fine schedule (``best`` scores its candidates with the first stage's objective, as in
    :func:`select_start`). With ``steps = 0`` each start is scored by one unshifted evaluation.

    Returns:
        ``(params, stage, adam, record)``: the winner's parametrisation, its stage (history of its first
        ``k`` steps), its Adam (to continue from step ``k``) and ``{"starts", "steps", "losses", "chosen",
        "init_selection"}`` (``init_selection``: the ``best`` start's :func:`select_start` record).
    """
    k = min(int(options.race_steps), int(options.steps))
    first = coarse[1] if coarse else objective
    entry = [t.detach().clone() for t in shared]
    legs = []
    for name in RACE_STARTS:
        with torch.no_grad():
            for t, v in zip(shared, entry):
                t.copy_(v)
        gen = torch.Generator().manual_seed(int(options.seed))
        params = GanParams(G, pattern, m, initial_ws(G, cls, pattern, name, gen, options, events), gen,
                           precision=options.precision)
        selection = select_start(params, first, target, options.init_candidates, options.seed) if name == "best" \
            else None
        stage = make_stage()
        adam = stage.run(f"{options.method}, start {name}", k, params.maps, params.tensors() + shared, options.lr,
                         coarse=coarse)
        if k:
            loss = sum(r["total"] for r in stage.history[-RACE_WINDOW:]) / len(stage.history[-RACE_WINDOW:])
        else:
            with torch.no_grad():
                loss = float(first(params.maps(full=True), stage.step_seed(0))[0]["total"].sum())
        legs.append({"name": name, "params": params, "stage": stage, "adam": adam, "loss": loss,
                     "selection": selection, "values": [t.detach().clone() for t in shared]})
    win = min(legs, key=lambda leg: leg["loss"])
    with torch.no_grad():
        for t, v in zip(shared, win["values"]):
            t.copy_(v)
    record = {"starts": list(RACE_STARTS), "steps": k, "losses": [round(leg["loss"], 5) for leg in legs],
              "chosen": win["name"], "init_selection": legs[RACE_STARTS.index("best")]["selection"]}
    return win["params"], win["stage"], win["adam"], record
