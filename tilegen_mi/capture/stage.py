"""One optimisation stage of a capture, shared by the GAN, per-pixel and refinement stages.

* :class:`Objective` — the losses of a set of maps: the (optionally rolled) maps as a material, the render of
  the photo's window times the camera field, the capture loss, and the band penalty.
* :class:`Stage` — Adam over the stage's variables, a random circular translation of the maps on every step
  (unless the loss is pixel-aligned), roll-back of a step that made the loss, a gradient or a variable
  non-finite (variables and Adam state restored, learning rate halved; after ``max_rollbacks`` the capture
  stops with :class:`~tilegen_mi.errors.CaptureDiverged`), one history record per step and progress.
  A stage that ends far worse than it was (its last :data:`KEEP_WINDOW` full-resolution steps' mean loss above
  :data:`KEEP_RATIO` times the lowest such window's) ends with the variables of that lowest window instead.
"""
from __future__ import annotations

import copy
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import torch
import torch.nn.functional as F

from ..errors import CaptureDiverged
from ..maps.color import tonemap
from ..maps.material import Material
from ..periodic import shift_periodic
from ..tiling import band_amplitudes
from .options import CaptureOptions

__all__ = ["Objective", "Stage", "window", "KEEP_WINDOW", "KEEP_RATIO"]

#: steps per window of the stage's loss record (full-resolution steps only; the translations make single
#: steps noisy)
KEEP_WINDOW = 20
#: a stage whose last window's mean loss exceeds this times its lowest window's ends with that window's
#: variables (a late run-away of the scales or the latent; the metal race captures without one end within 1.17)
KEEP_RATIO = 1.25


def window(mat: Material, n: int) -> Material:
    """The top-left ``n x n`` window of a material (the part the photo's frame shows)."""
    if mat.size == (n, n):
        return mat
    return mat.map_tensors(lambda t: t[..., :n, :n])


def _finite(tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


@dataclass
class Objective:
    """Losses of (1, C, M, M) map channels ``x``: ``objective(x, seed, dy, dx) -> (losses, linear image)``.

    The maps are rolled by (dy, dx), averaged over ``pool`` x ``pool`` cells when ``pool`` > 1 (the coarse
    steps: the height's per-pixel intensity divided by ``pool``, so that slopes keep their size), the
    ``n x n`` window is rendered with ``light_scale = exp(log_l)`` and
    multiplied by the camera field, and ``loss_fn`` scores the tonemapped image; ``band_weight`` times the
    albedo's lowest-frequency amplitude is added (0 for pixel-aligned losses), and ``region.weight`` times
    the :class:`~.losses.RegionLoss` of the window when ``region`` is set (its pattern moved and pooled with the
    maps).
    """

    cls: str
    n: int
    renderer: Callable
    loss_fn: Callable
    field: Callable
    log_h: torch.Tensor
    log_l: torch.Tensor
    band_weight: float = 0.0
    pool: int = 1
    region: Optional[Callable] = None

    def __call__(self, x: torch.Tensor, seed: int, dy: int = 0, dx: int = 0) -> tuple[dict, torch.Tensor]:
        mat = Material.from_channels(x, height_scale=self.log_h.exp(), material_class=self.cls)
        if dy or dx:
            mat = mat.roll(dy, dx)
        if self.pool > 1:
            k = self.pool
            mat = mat.map_tensors(lambda t: F.avg_pool2d(t, k)).replace(height_scale=mat.height_scale / k)
        img = self.renderer(window(mat, self.n), seed=seed, light_scale=self.log_l.exp()) * self.field()
        disp = tonemap(img)
        losses = self.loss_fn(disp)
        if self.region is not None:  # the pattern moves with the maps: the render's regions
            pat = shift_periodic(self.region.pattern, dy, dx) if dy or dx else self.region.pattern
            if self.pool > 1:
                pat = F.avg_pool2d(pat, self.pool)
            losses["region"] = self.region(disp, pat[..., :self.n, :self.n])
            losses["total"] = losses["total"] + self.region.weight * losses["region"]
        if self.band_weight:
            band = band_amplitudes(x[:, :3]).sum(1)
            losses["band"] = band
            losses["total"] = losses["total"] + self.band_weight * band
        return losses, img


@dataclass
class Stage:
    """Runs Adam stages of one capture, appending to a shared ``history`` (see the module docstring).

    Args:
        objective: the :class:`Objective`.
        options: the capture options (seed, shift, max_rollbacks, progress).
        m: material side (translations are drawn in [0, m)).
        aligned: a pixel-aligned loss (never shifted).
        events: notices list (roll-backs are appended).
        callback: called as ``callback(step, record)`` after every step.
    """

    objective: Objective
    options: CaptureOptions
    m: int
    aligned: bool = False
    events: list = field(default_factory=list)
    callback: Optional[Callable[[int, dict], Any]] = None
    history: list = field(default_factory=list)
    step_times: list = field(default_factory=list)
    restorations: list = field(default_factory=list)

    def __post_init__(self):
        self.shift_gen = torch.Generator().manual_seed(int(self.options.seed) + 1)

    def step_seed(self, step: int) -> int:
        """The renderer's sample seed of ``step`` (the final pass uses the step after the last one)."""
        return int(self.options.seed) * 100003 + step

    def run(self, name: str, steps: int, maps_fn: Callable[[], torch.Tensor], variables: list, lr: float,
            extra: Callable[[torch.Tensor], dict] | None = None, offset: int = 0,
            coarse: tuple[int, Objective] | None = None, opt: torch.optim.Adam | None = None) -> torch.optim.Adam:
        """``steps`` Adam steps of ``variables`` (maps from ``maps_fn()``); ``extra(x)`` adds loss terms;
        ``coarse = (k, objective)``: the first ``k`` steps score with that objective (one Adam throughout).
        ``opt``: an Adam over ``variables`` to continue (its state and learning rate kept; ``lr`` is then
        ignored). Returns the Adam, for a later continuation."""
        options = self.options
        if opt is None:
            opt = torch.optim.Adam(variables, lr=lr, betas=(0.9, 0.999))
        lr = float(opt.param_groups[0]["lr"])
        rollbacks = 0
        recent, best, last = [], None, None  # full-resolution windows: (mean, end step, variables) of the lowest
        ticker = Progress(f"capture {self.objective.cls} ({name})", steps, options)
        for i in range(steps):
            step = offset + i
            t0 = time.perf_counter()
            obj = coarse[1] if coarse is not None and i < coarse[0] else self.objective
            shifted = bool(options.shift and not self.aligned)
            dy = dx = 0
            if shifted:
                dy, dx = (int(v) for v in torch.randint(0, self.m, (2,), generator=self.shift_gen))
            snapshot = ([v.detach().clone() for v in variables], copy.deepcopy(opt.state_dict()))
            x = maps_fn()
            losses, _ = obj(x, self.step_seed(step), dy, dx)
            if extra is not None:
                for k, v in extra(x).items():
                    losses[k] = v
                    losses["total"] = losses["total"] + v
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
                self.events.append(f"step {step}: non-finite loss/gradient/variable; rolled back, lr -> {lr:g}")
                if rollbacks > options.max_rollbacks:
                    raise CaptureDiverged(
                        f"capture diverged: NaN/Inf at step {step} after {options.max_rollbacks} roll-backs "
                        f"(lr halved each time, now {lr:g}). Try a smaller --lr, another --init or --seed, or "
                        f"check the photo and scene.")
            rec = {"step": step, "stage": name, "render_size": obj.n,
                   **{k: float(v.detach().sum()) for k, v in losses.items()},
                   "shifted": shifted, "height_scale": float(obj.log_h.detach().exp()),
                   "light_scale": float(obj.log_l.detach().exp()), "lr": lr, "ok": ok,
                   "seconds": time.perf_counter() - t0}
            self.step_times.append(rec["seconds"])
            self.history.append(rec)
            if ok and obj is self.objective:
                recent.append(rec["total"])
                if len(recent) == KEEP_WINDOW:
                    last = sum(recent) / len(recent)
                    recent = []
                    if best is None or last < best[0]:
                        best = (last, step, [v.detach().clone() for v in variables])
            ticker.update(i, rec)
            if self.callback is not None:
                self.callback(step, rec)
        ticker.close()
        if best is not None and last > KEEP_RATIO * best[0]:
            with torch.no_grad():
                for v, b in zip(variables, best[2]):
                    v.copy_(b)
            self.restorations.append({"stage": name, "window_end_step": best[1], "window_loss": round(best[0], 6),
                                      "last_window_loss": round(last, 6)})
            self.events.append(f"{name}: the last {KEEP_WINDOW} steps' mean loss {last:.4g} is above {KEEP_RATIO:g}x "
                               f"the lowest window's ({best[0]:.4g}, steps up to {best[1]}); ending with that "
                               f"window's variables")
        return opt

    def timings(self) -> dict:
        t = self.step_times
        return {"per_step": (sum(t) / len(t)) if t else 0.0, "first_step": t[0] if t else 0.0,
                "per_step_after_first": (sum(t[1:]) / (len(t) - 1)) if len(t) > 1 else 0.0}


class Progress:
    """Progress of one optimisation stage: a tqdm bar on a terminal, else (stderr redirected to a log) one
    line every ``options.progress_every`` seconds with the step, the loss terms, s/step and the ETA."""

    def __init__(self, desc: str, total: int, options: CaptureOptions):
        from ..progress import progress

        self.desc, self.total = desc, total
        self.every = float(options.progress_every)
        tty = sys.stderr.isatty() or os.environ.get("TILEGEN_PROGRESS") == "1"
        self.bar = progress(total=total, desc=desc, disable=not (options.progress and tty))
        self.lines = bool(options.progress and not tty and total)
        self.t0 = self.last = time.perf_counter()

    def update(self, i: int, rec: dict) -> None:
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{rec['total']:.4g}", refresh=False)
        now = time.perf_counter()
        if self.lines and (now - self.last >= self.every or i + 1 == self.total):
            self.last = now
            per = (now - self.t0) / (i + 1)
            terms = ", ".join(f"{k} {rec[k]:.4g}" for k in ("style", "l1", "band", "prior") if k in rec)
            print(f"{self.desc}: step {i + 1}/{self.total}  loss {rec['total']:.4g} ({terms})  {per:.3f} s/step  "
                  f"ETA {_duration(per * (self.total - i - 1))}", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()


def _duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"
