"""Models, one training iteration (D half, G half, EMA) and checkpoints: :class:`Trainer`.

Recipe (paper §3, StyleGAN2): non-saturating logistic loss, lazy R1 on the real discriminator input
(every ``r1_every`` iterations, gamma scaled with resolution² / batch), an EMA copy of the generator, a
running ``w_avg``, one random circular translation applied jointly to maps and pattern before every
discriminator call (independently for real and fake), and, for conditional models, the shift loss
``L_shift = | roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r)) |_1`` (every ``shift_every`` iterations,
r an integer shift, noise shifted consistently; lower-resolution noise is shifted bilinearly). Generators
built with ``phase_align`` (the default for conditional models, see :mod:`tilegen_mi.nets.generator`) are
exactly equivariant to integer shifts by construction, so their L_shift is identically zero and the term is
skipped (it would cost two extra generator passes for a zero gradient).

Checkpoint (``checkpoint.safetensors`` + ``.json``, format ``tilegen_mi.train.v1``): tensors ``G.*``,
``G_ema.*``, ``D.*``, both Adam states and the training RNG; metadata iteration, nimg, kimg, options, the G
and D configs, optimiser and RNG layouts, material class. ``G_ema.safetensors`` is the shippable generator.
"""
from __future__ import annotations

import copy
import os
import random
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..system.cpu import resolve_precision
from ..classes import get_class
from ..errors import InputError, TilegenError, TrainingDiverged
from ..atomic import keep_copy
from ..nets import DiscriminatorConfig, GeneratorConfig, TileDiscriminator, TileGenerator
from ..nets.checkpoint import (load_tensors, optimizer_from_tensors, optimizer_to_tensors, prefixed,
                               rng_from_tensors, rng_to_tensors, save_generator, save_tensors, unprefixed)
from ..sheets import SAMPLE_COLUMNS, save_material_sheet
from ..tiling import period_correlation
from .bank import MapBank
from .state import load_state_file, non_finite
from .distributed import allreduce_grads, broadcast_params, resolve_device
from .options import TrainingOptions

__all__ = ["Trainer", "build_models", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "tilegen_mi.train.v1"
def build_models(opts: TrainingOptions, height_scale: float):
    """The generator and discriminator an options set describes."""
    gcfg = GeneratorConfig(
        res=opts.res, out_channels=opts.out_channels, conditional=opts.conditional,
        start_res=opts.start_res, enc_bottom=min(opts.enc_bottom, opts.start_res),
        z_dim=opts.z_dim, w_dim=opts.w_dim, map_layers=opts.map_layers,
        channel_base=opts.channel_base, channel_max=opts.channel_max,
        spatial_latent=0 if opts.conditional else opts.spatial_latent,
        material_class=opts.material_class, height_scale=float(height_scale),
        phase_align=bool(opts.phase_align), noise_per_channel=bool(opts.noise_per_channel))
    dcfg = DiscriminatorConfig(res=opts.res, in_channels=opts.out_channels + int(opts.conditional),
                               channel_base=opts.channel_base, channel_max=opts.channel_max,
                               mbstd_group=opts.mbstd_group)
    return TileGenerator(gcfg), TileDiscriminator(dcfg)


class Trainer:
    """Holds models, optimisers and RNG; ``step()`` runs one G+D iteration.

    ``opts.height_scale`` is set here (from the options, the data, or the class registry, in that order).
    """

    def __init__(self, opts: TrainingOptions, bank: MapBank, rank: int = 0, world: int = 1):
        self.opts, self.bank, self.rank, self.world = opts, bank, rank, world
        hs = opts.height_scale or bank.height_scale or get_class(opts.material_class).height_scale_at(opts.res)
        opts.height_scale = float(hs)
        torch.manual_seed(opts.seed)
        np.random.seed(opts.seed & 0xFFFFFFFF)
        random.seed(opts.seed)
        self.device = resolve_device(opts.device)
        #: the precision this process trains in (``opts.precision`` may be "auto"; a resumed run re-resolves
        #: it on the machine at hand), recorded in every checkpoint and stats line
        self.precision = resolve_precision(opts.precision, device=str(self.device), threads=opts.threads)
        self.G, self.D = build_models(opts, hs)
        self.G.to(self.device)
        self.D.to(self.device)
        self.G_ema = copy.deepcopy(self.G).eval().requires_grad_(False)
        broadcast_params(self.G, world)
        broadcast_params(self.D, world)
        self.G_ema.load_state_dict(self.G.state_dict())
        c = self.lazy_ratio
        self.optG = torch.optim.Adam(self.G.parameters(), lr=opts.lr, betas=(0.0, 0.99), eps=1e-8)
        self.optD = torch.optim.Adam(self.D.parameters(), lr=opts.lr * c, betas=(0.0, 0.99 ** c), eps=1e-8)
        self.gen = torch.Generator().manual_seed(opts.seed * 1000 + 17 + rank)
        self.it = 0
        self.nimg = 0
        self.refresh_credit = 0.0  # bank items due (fractional part carried between iterations)

    @property
    def lazy_ratio(self) -> float:
        """StyleGAN2's lazy-regularisation correction of D's learning rate and beta2."""
        return self.opts.r1_every / (self.opts.r1_every + 1)

    # -- helpers ------------------------------------------------------------------------------
    def autocast(self, enabled: bool = True):
        """The arithmetic context of a forward pass: bf16 autocast when the resolved precision is bf16
        (convolutions and matrix products in bfloat16, float32 master weights), else plain float32."""
        on = enabled and self.precision.precision == "bf16"
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=on)

    def _noise(self, b, size: int | None = None):
        """Fresh noise inputs for ``b`` samples of ``size`` (default the training resolution), from the run's RNG."""
        return [torch.randn(b, *s, generator=self.gen).to(self.device)
                for s in self.G.noise_shapes(size or self.opts.res)]

    def _joint_roll(self, maps, pat):
        r = maps.shape[-1]
        dy, dx = (int(v) for v in torch.randint(0, r, (2,), generator=self.gen))
        maps = torch.roll(maps, (dy, dx), dims=(2, 3))
        pat = None if pat is None else torch.roll(pat, (dy, dx), dims=(2, 3))
        return maps, pat

    def _gen(self, b, pat):
        z = torch.randn(b, self.G.z_dim, generator=self.gen).to(self.device)
        return self.G(z, pat, noise=self._noise(b))

    # -- one iteration ------------------------------------------------------------------------
    def step(self) -> dict:
        """One iteration: the D half, the G half, the EMA update; returns the losses of this iteration."""
        b = self.opts.batch
        stats = {}
        real, pat = self.bank.draw(b, self.gen, device=self.device)
        self.discriminator_step(real, pat, stats)
        self.generator_step(pat, stats)
        self.nimg += b * self.world
        if self.opts.bank_refresh > 0:
            self.refresh_credit += self.opts.bank_refresh * b * self.world / 1000
            due = int(self.refresh_credit)
            self.bank.refresh(due)
            self.refresh_credit -= due
        self.update_ema()
        self.it += 1
        return stats

    def discriminator_step(self, real, pat, stats: dict) -> None:
        """Logistic loss (+ lazy R1 on the real input incl. the pattern, + the optional mismatch term)."""
        o, G, D = self.opts, self.G, self.D
        b = real.shape[0]
        G.requires_grad_(False)
        D.requires_grad_(True)
        with torch.no_grad(), self.autocast():
            fake = self._gen(b, pat).float()
        f_maps, f_pat = self._joint_roll(fake, pat)
        r_maps, r_pat = self._joint_roll(real, pat)
        do_r1 = o.r1_every > 0 and self.it % o.r1_every == 0
        if do_r1:
            r_maps = r_maps.detach().requires_grad_(True)
            if r_pat is not None:
                r_pat = r_pat.detach().requires_grad_(True)
        with self.autocast():
            logits_f = D(f_maps, f_pat).float()
        with self.autocast(enabled=not do_r1):  # the R1 pass (and its double backward) stays in float32
            logits_r = D(r_maps, r_pat).float()
        loss_d = F.softplus(logits_f).mean() + F.softplus(-logits_r).mean()
        stats["loss_D"] = float(loss_d.detach())
        if o.conditional and o.mismatch_weight > 0 and b > 1:
            # matching-aware D: real maps with another item's pattern are fake
            with self.autocast():
                logits_m = D(r_maps.detach(), torch.roll(r_pat, 1, dims=0).detach()).float()
            loss_m = F.softplus(logits_m).mean()
            loss_d = loss_d + o.mismatch_weight * loss_m
            stats["D_mismatch"] = float(logits_m.detach().mean())
        stats["D_real"], stats["D_fake"] = float(logits_r.detach().mean()), float(logits_f.detach().mean())
        if do_r1:
            inputs = [r_maps] + ([r_pat] if r_pat is not None else [])
            grads = torch.autograd.grad(logits_r.sum(), inputs, create_graph=True)
            pen = sum(g.square().sum(dim=(1, 2, 3)) for g in grads).mean()
            loss_d = loss_d + pen * (o.r1_gamma / 2) * o.r1_every
            stats["r1"] = float(pen.detach())
        self.optD.zero_grad(set_to_none=True)
        loss_d.backward()
        allreduce_grads(D, self.world)
        self.optD.step()

    def generator_step(self, pat, stats: dict) -> None:
        """Non-saturating loss (+ L_shift for conditional models without phase alignment, + L_repeat for
        unconditional models with ``repeat_weight`` > 0)."""
        o, G, D = self.opts, self.G, self.D
        b = o.batch
        G.requires_grad_(True)
        D.requires_grad_(False)
        with self.autocast():
            fake = self._gen(b, pat)
            f_maps, f_pat = self._joint_roll(fake, pat)
            loss_g = F.softplus(-D(f_maps, f_pat).float()).mean()
        stats["loss_G"] = float(loss_g.detach())
        if o.conditional and o.shift_weight > 0 and self.it % o.shift_every == 0 and not G.phase_aligned:
            with self.autocast():
                l_shift = self.shift_loss(pat)
            loss_g = loss_g + l_shift * o.shift_weight * o.shift_every
            stats["L_shift"] = float(l_shift.detach())
        if not o.conditional and o.repeat_weight > 0 and self.it % o.repeat_every == 0:
            with self.autocast():
                l_repeat = self.repeat_loss()
            loss_g = loss_g + l_repeat * o.repeat_weight * o.repeat_every
            stats["L_repeat"] = float(l_repeat.detach())
        self.optG.zero_grad(set_to_none=True)
        loss_g.backward()
        allreduce_grads(G, self.world)
        self.optG.step()
        D.requires_grad_(True)

    def update_ema(self) -> None:
        """G_ema <- lerp(G, G_ema, beta), with the half-life ``ema_kimg`` (ramped up over the first images)."""
        o = self.opts
        step_img = o.batch * self.world
        ema_nimg = o.ema_kimg * 1000
        if o.ema_rampup:
            ema_nimg = min(ema_nimg, self.nimg * o.ema_rampup)
        beta = 0.5 ** (step_img / max(ema_nimg, 1e-8))
        with torch.no_grad():
            for pe, p in zip(self.G_ema.parameters(), self.G.parameters()):
                pe.copy_(p.detach().lerp(pe, beta))
            for be, bf in zip(self.G_ema.buffers(), self.G.buffers()):
                be.copy_(bf)

    def shift_loss(self, pat):
        """L_shift = mean |roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r))| for one random integer r."""
        G, b, r = self.G, pat.shape[0], self.opts.res
        z = torch.randn(b, G.z_dim, generator=self.gen).to(self.device)
        noise = self._noise(b)
        dy, dx = (int(v) for v in torch.randint(1, r, (2,), generator=self.gen))
        ws = G.mapping_forward(z)
        o1 = G.synthesis(ws, pat, noise)
        o2 = G.synthesis(ws, torch.roll(pat, (dy, dx), dims=(2, 3)), G.shift_noise(noise, dy, dx, r))
        return (torch.roll(o1, (dy, dx), dims=(2, 3)) - o2).abs().mean()

    def repeat_loss(self):
        """L_repeat = max(0, :func:`~tilegen_mi.tiling.period_correlation` at a shift of the training size) of
        half a batch of samples drawn at twice the training size (unconditional models). The start grid is tiled
        at larger sizes, so only the spatial latent field and the noise keep such a sample from repeating 2x2,
        and a discriminator at the training size cannot see the repeat; this term can."""
        G, r = self.G, self.opts.res
        b = max(2, self.opts.batch // 2)
        z = torch.randn(b, G.z_dim, generator=self.gen).to(self.device)
        x = G(z, None, noise=self._noise(b, 2 * r), size=2 * r)
        return period_correlation(x, r).clamp_min(0.0)

    # -- persistence --------------------------------------------------------------------------
    def state(self) -> tuple[dict, dict]:
        """The checkpoint: (tensors, metadata)."""
        t = {}
        t.update(prefixed("G", self.G.state_dict()))
        t.update(prefixed("G_ema", self.G_ema.state_dict()))
        t.update(prefixed("D", self.D.state_dict()))
        tg, mg = optimizer_to_tensors(self.optG, "optG")
        td, md = optimizer_to_tensors(self.optD, "optD")
        tr, mr = rng_to_tensors(self.gen)
        t.update(tg)
        t.update(td)
        t.update(tr)
        meta = {"format": CHECKPOINT_FORMAT, "iteration": self.it, "nimg": self.nimg,
                "kimg": self.nimg / 1000, "options": self.opts.to_json(portable=True), "G_config": self.G.cfg.to_dict(),
                "D_config": self.D.cfg.to_dict(), "optG": mg, "optD": md, "rng": mr,
                "material_class": self.opts.material_class, "precision_used": self.precision.to_json(),
                "bank_replaced": self.bank.replaced, "bank_refresh_credit": self.refresh_credit}
        return t, meta

    def save(self, out: Path):
        """Write ``checkpoint.safetensors`` and ``G_ema.safetensors`` (each with its ``.json``) to ``out``.

        The checkpoint it replaces is kept as ``checkpoint_prev.safetensors``. A state holding a non-finite
        tensor is never written (:class:`~tilegen_mi.errors.TrainingDiverged`), so the folder always keeps
        the last good checkpoint.
        """
        t, meta = self.state()
        bad = non_finite(t)
        if bad:
            raise TrainingDiverged(
                f"the training state at iteration {self.it} holds non-finite values ({len(bad)} tensors, e.g. "
                f"{bad[0]}); not saved, {out} keeps its last good checkpoint: resume with a lower --lr or a "
                f"higher --r1-gamma")
        ck = out / "checkpoint.safetensors"
        if ck.is_file():
            for suffix in (".safetensors", ".json"):
                src = ck.with_suffix(suffix)
                if src.is_file():  # a copy, not a move: checkpoint.safetensors is never missing
                    keep_copy(src, out / f"checkpoint_prev{suffix}")
        save_tensors(ck, t, meta)
        save_generator(out / "G_ema.safetensors", self.G_ema,
                       {"kimg": self.nimg / 1000, "iteration": self.it, "training": self.opts.to_json(portable=True),
                        "w_avg_tracked": True})

    def load(self, out: Path):
        """Continue from ``out/checkpoint.safetensors``; a learning rate changed on resume takes effect.

        A checkpoint holding non-finite tensors (written by an older version after a diverging step) is
        skipped with a notice in favour of ``checkpoint_prev.safetensors``.
        """
        if not any((out / n).is_file() for n in ("checkpoint.safetensors", "checkpoint_prev.safetensors")) \
                and self.opts.from_state:
            t, meta = load_state_file(Path(self.opts.from_state))
            print(f"tilegen train: continuing from the compact state {self.opts.from_state} (iteration "
                  f"{meta['iteration']}, {meta['kimg']:.1f} kimg)", file=sys.stderr)
            self.load_state(t, meta)
            return
        ck = out / "checkpoint.safetensors"
        if not ck.is_file() and (out / "checkpoint_prev.safetensors").is_file():
            print(f"tilegen train: note: {ck} is missing; resuming from checkpoint_prev.safetensors", file=sys.stderr)
            ck = out / "checkpoint_prev.safetensors"
        t, meta = load_tensors(ck)
        bad = non_finite(t)
        if bad:
            prev = out / "checkpoint_prev.safetensors"
            if not prev.is_file() or non_finite(load_tensors(prev)[0]):
                raise TrainingDiverged(f"{out / 'checkpoint.safetensors'} holds non-finite values ({len(bad)} "
                                       f"tensors) and there is no good checkpoint_prev.safetensors: start a new "
                                       f"run (another --out)")
            print(f"tilegen train: note: {out / 'checkpoint.safetensors'} holds non-finite values; resuming from "
                  f"{prev.name} instead", file=sys.stderr)
            t, meta = load_tensors(prev)
        try:
            self.load_state(t, meta)
        except (KeyError, RuntimeError, ValueError, TypeError) as e:  # incomplete or foreign checkpoint
            if isinstance(e, TilegenError):
                raise
            raise InputError(f"{out / 'checkpoint.safetensors'}: incomplete or from another model ({type(e).__name__}: "
                             f"{e}); start a new run (another --out) or restore the checkpoint") from e

    def load_state(self, t: dict, meta: dict):
        """Restore models, optimisers, RNG and progress from checkpoint tensors and metadata."""
        t = self._widen_noise(t)
        self.G.load_state_dict(unprefixed("G", t))
        self.G_ema.load_state_dict(unprefixed("G_ema", t))
        self.D.load_state_dict(unprefixed("D", t))
        optimizer_from_tensors(self.optG, "optG", t, meta["optG"])
        optimizer_from_tensors(self.optD, "optD", t, meta["optD"])
        rng_from_tensors(t, meta["rng"], self.gen)
        self.it, self.nimg = int(meta["iteration"]), int(meta["nimg"])
        self.bank.restore(int(meta.get("bank_replaced", 0)))
        self.refresh_credit = float(meta.get("bank_refresh_credit", 0.0))
        for grp in self.optG.param_groups:
            grp["lr"] = self.opts.lr
        for grp in self.optD.param_groups:
            grp["lr"] = self.opts.lr * self.lazy_ratio
        for ch in self.opts.recipe_changes:
            ch.setdefault("iteration", self.it)

    def _widen_noise(self, t: dict) -> dict:
        """A state saved with one noise strength per layer, resumed with ``noise_per_channel``: each layer's
        strength and its Adam moments are copied to every channel, so the generator computes the same maps."""
        t = dict(t)
        for i, (name, p) in enumerate(self.G.named_parameters()):
            if name.endswith("noise.weight") and p.ndim == 1:
                for key in (f"G.{name}", f"G_ema.{name}", f"optG.{i}.exp_avg", f"optG.{i}.exp_avg_sq"):
                    if key in t and t[key].ndim == 0:
                        t[key] = t[key].expand(p.shape).clone()
        return t

    def sample_sheet(self, path: Path, n: int | None = None):
        """PNG grid of the EMA generator on fixed latents: one row per sample, the columns of
        :data:`tilegen_mi.sheets.SAMPLE_COLUMNS` ([pattern,] albedo, height, roughness[, metallic], flash)."""
        n = n or self.opts.sample_count
        g = torch.Generator().manual_seed(1234)
        z = torch.randn(n, self.G.z_dim, generator=g).to(self.device)
        pat = None
        if self.bank.patterns is not None:
            pat = self.bank.patterns[: n].float().to(self.device)
        noise = [torch.randn(n, *s, generator=g).to(self.device) for s in self.G.noise_shapes(self.opts.res)]
        with torch.no_grad():
            x = self.G_ema(z, pat, noise=noise).cpu()
        save_material_sheet(path, self.G_ema.to_material(x), None if pat is None else pat.cpu(), SAMPLE_COLUMNS)
