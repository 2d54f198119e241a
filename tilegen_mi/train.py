"""``tilegen train``: train a tileable (conditional or unconditional) SVBRDF generator.

Recipe (paper §3, StyleGAN2): non-saturating logistic loss, lazy R1 on the real discriminator input
(every ``r1_every`` iterations, gamma scaled with resolution² / batch), an EMA copy of the generator, a
running ``w_avg``, one random circular translation applied jointly to maps and pattern before every
discriminator call (independently for real and fake), and, for conditional models, the shift loss
``L_shift = | roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r)) |_1`` (every ``shift_every`` iterations,
r an integer shift, noise shifted consistently; lower-resolution noise is shifted bilinearly). Generators
built with ``phase_align`` (the default for conditional models, see :mod:`tilegen_mi.nets.generator`) are
exactly equivariant to integer shifts by construction, so their L_shift is identically zero and the term is
skipped (it would cost two extra generator passes for a zero gradient).

The training set is held in memory (``data_cache.safetensors`` in the run folder): ``--procedural``
samples it once from :class:`tilegen_mi.data.ProceduralDataset`, ``--data DIR`` reads a ``tilegen dataset``
folder via :class:`tilegen_mi.data.FolderDataset`. Each drawn item also gets a random joint circular roll.

Run folder: ``options.json`` (resolved options), ``stats.jsonl`` (one JSON line per log interval),
``samples/`` (PNG sheets), ``checkpoint.safetensors`` (+ ``.json``: G, G_ema, D, Adam states, iteration,
RNG states; atomic) and ``G_ema.safetensors`` (+ ``.json``: the shippable generator). ``--resume``
continues bit-exactly where the last checkpoint left off (single process). Multi-process data parallel
training works with ``torchrun --nproc_per_node N -m tilegen_mi train ...`` (gradients are averaged with
all-reduce; rank 0 writes the run folder).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from .classes import CLASSES, get_class

DEFAULTS = dict(
    res=64, batch=8, kimg=200.0, minutes=None, lr=0.002, r1_gamma=None, r1_every=16, shift_weight=1.0,
    shift_every=4, ema_kimg=2.5, ema_rampup=0.05, cache_size=2048, seed=0, snap_min=5.0, log_every=20,
    channel_base=1024, channel_max=128, z_dim=128, w_dim=128, map_layers=4, start_res=None,
    enc_bottom=4, spatial_latent=8, threads=1, sample_count=6, device="auto", mismatch_weight=0.0,
    phase_align=True,
)
# options that may be changed when resuming (schedule only; everything else comes from options.json)
RESUME_OVERRIDABLE = ("kimg", "minutes", "snap_min", "log_every", "threads", "device")
# loss weights may also be changed on resume; the run then follows the new recipe from that iteration on
# (recorded in options.json and in stats.jsonl's "recipe" lines)
RESUME_RECIPE = ("shift_weight", "r1_gamma", "lr", "mismatch_weight")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("material_class", metavar="CLASS", choices=CLASSES,
                   help="material class (tile and leather are pattern-conditioned)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", metavar="DIR", help="a `tilegen dataset` output folder")
    src.add_argument("--procedural", action="store_true", help="sample training data procedurally")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder (created or resumed)")
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.safetensors")
    p.add_argument("--res", type=int, help=f"training resolution (default {DEFAULTS['res']})")
    p.add_argument("--kimg", type=float, help=f"stop after this many thousand real images (default "
                                             f"{DEFAULTS['kimg']})")
    p.add_argument("--minutes", type=float, help="also stop (with a checkpoint) after this wall time")
    p.add_argument("--batch", type=int, help=f"batch per process (default {DEFAULTS['batch']})")
    p.add_argument("--lr", type=float, help="Adam learning rate for G and D (default 0.002)")
    p.add_argument("--r1-gamma", type=float, help="R1 weight (default 0.0002 * res^2 / batch)")
    p.add_argument("--shift-weight", type=float, help="L_shift weight per iteration (default 1)")
    p.add_argument("--mismatch-weight", type=float,
                   help="conditional models: weight of a D loss term scoring real maps paired with another "
                        "item's pattern as fake (matching-aware D; default 0 = off)")
    p.add_argument("--no-phase-align", dest="phase_align", action="store_const", const=False,
                   help="conditional models: train the network without phase alignment, so equivariance to "
                        "non-multiples of the encoder stride comes from the L_shift loss alone")
    p.add_argument("--cache-size", type=int, help="number of training items held in memory (default 2048)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--snap-min", type=float, help="minutes between checkpoints/sample sheets (default 5)")
    p.add_argument("--log-every", type=int, help="iterations between stats lines (default 20)")
    p.add_argument("--channel-base", type=int, help="channels at size r = min(max, base / r) (default 1024)")
    p.add_argument("--channel-max", type=int, help="maximum channels (default 128)")
    p.add_argument("--start-res", type=int, help="start grid size at the training res (default res/4, "
                                                 "unconditional res/16)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default 1)")
    p.add_argument("--device", help="torch device: auto (CUDA when available, else CPU; default), cpu, cuda:0")
    p.add_argument("--export", nargs="?", const="", metavar="FILE",
                   help="do not train: copy RUN_DIR's EMA generator to FILE (default "
                        "tilegen_mi/weights/CLASS.safetensors, the shipped model) and exit")
    p.add_argument("--max-iters", type=int, default=None, help=argparse.SUPPRESS)  # tests


# ------------------------------------------------------------------------------------------------
# options
# ------------------------------------------------------------------------------------------------
def resolve_options(args) -> dict:
    """Merge command line, defaults and (with --resume) the run folder's options.json."""
    out = Path(args.out)
    given = {k: getattr(args, k, None) for k in DEFAULTS}
    given = {k: v for k, v in given.items() if v is not None}
    if args.resume:
        opt_file = out / "options.json"
        if not opt_file.is_file():
            raise FileNotFoundError(f"{opt_file}: no options.json to resume from; start without --resume")
        opts = json.loads(opt_file.read_text())
        if opts["material_class"] != args.material_class:
            raise ValueError(f"{out} was trained for {opts['material_class']!r}, not {args.material_class!r}")
        for k in RESUME_OVERRIDABLE:
            if k in given:
                opts[k] = given[k]
        changes = {k: given[k] for k in RESUME_RECIPE if k in given and given[k] != opts.get(k)}
        if changes:
            opts.update(changes)
            opts.setdefault("recipe_changes", []).append({"options": changes})
        return opts
    if not args.data and not args.procedural:
        raise ValueError("choose a data source: --procedural or --data DIR")
    if (out / "checkpoint.safetensors").exists():
        raise ValueError(f"{out} already holds a checkpoint: pass --resume to continue it or choose a new --out")
    opts = dict(DEFAULTS)
    opts.update(given)
    opts["material_class"] = args.material_class
    opts["data"] = str(args.data) if args.data else None
    opts["procedural"] = bool(args.procedural)

    opts["conditional"] = get_class(args.material_class).conditional
    opts["out_channels"] = get_class(args.material_class).channels
    if opts["start_res"] is None:
        opts["start_res"] = max(4, opts["res"] // (4 if opts["conditional"] else 16))
    if opts["r1_gamma"] is None:
        opts["r1_gamma"] = 0.0002 * opts["res"] ** 2 / opts["batch"]
    return opts


def build_models(opts: dict, height_scale: float):
    from .nets import DiscriminatorConfig, GeneratorConfig, TileDiscriminator, TileGenerator

    gcfg = GeneratorConfig(
        res=opts["res"], out_channels=opts["out_channels"], conditional=opts["conditional"],
        start_res=opts["start_res"], enc_bottom=min(opts["enc_bottom"], opts["start_res"]),
        z_dim=opts["z_dim"], w_dim=opts["w_dim"], map_layers=opts["map_layers"],
        channel_base=opts["channel_base"], channel_max=opts["channel_max"],
        spatial_latent=0 if opts["conditional"] else opts["spatial_latent"],
        material_class=opts["material_class"], height_scale=float(height_scale),
        phase_align=bool(opts.get("phase_align", True)))
    dcfg = DiscriminatorConfig(res=opts["res"], in_channels=opts["out_channels"] + int(opts["conditional"]),
                               channel_base=opts["channel_base"], channel_max=opts["channel_max"])
    return TileGenerator(gcfg), TileDiscriminator(dcfg)


# ------------------------------------------------------------------------------------------------
# data
# ------------------------------------------------------------------------------------------------
class MapBank:
    """In-memory training items: maps (N, C, R, R) and patterns (N, 1, R, R) or None, float16 in [0, 1]."""

    def __init__(self, maps, patterns=None, height_scale: float | None = None):
        import torch

        self.maps = maps.to(torch.float16)
        self.patterns = None if patterns is None else patterns.to(torch.float16)
        self.height_scale = height_scale

    def __len__(self):
        return self.maps.shape[0]

    def draw(self, batch: int, gen, roll: bool = True, device="cpu"):
        """A random batch (float32 on ``device``) with one random joint circular roll per item."""
        import torch

        idx = torch.randint(0, len(self), (batch,), generator=gen)
        maps = self.maps[idx].float()
        pats = None if self.patterns is None else self.patterns[idx].float()
        if roll:
            r = maps.shape[-1]
            sh = torch.randint(0, r, (batch, 2), generator=gen)
            for i in range(batch):
                s = (int(sh[i, 0]), int(sh[i, 1]))
                maps[i] = torch.roll(maps[i], s, dims=(1, 2))
                if pats is not None:
                    pats[i] = torch.roll(pats[i], s, dims=(1, 2))
        return maps.to(device), None if pats is None else pats.to(device)

    def save(self, path):
        from .nets.checkpoint import save_tensors

        t = {"maps": self.maps}
        if self.patterns is not None:
            t["patterns"] = self.patterns
        save_tensors(path, t, {"height_scale": self.height_scale, "count": len(self)})

    @classmethod
    def load(cls, path):
        from .nets.checkpoint import load_tensors

        t, meta = load_tensors(path)
        return cls(t["maps"], t.get("patterns"), meta.get("height_scale"))


def _items_to_bank(items, n: int, desc: str, need_pattern: bool, height_scale=None) -> MapBank:
    import torch

    from .util import progress

    maps, pats = [], []
    it = iter(items)
    for _ in progress(range(n), desc=desc):
        d = next(it)
        maps.append(torch.as_tensor(d["maps"]).float())
        if need_pattern:
            if "pattern" not in d:
                raise ValueError(f"{desc}: items have no 'pattern' but the class is conditional")
            pats.append(torch.as_tensor(d["pattern"]).float())
    return MapBank(torch.stack(maps).clamp(0, 1), torch.stack(pats).clamp(0, 1) if need_pattern else None,
                   height_scale)


def build_bank(opts: dict) -> MapBank:
    """Sample (procedural) or read (folder) the training items."""
    cls, res, n = opts["material_class"], opts["res"], opts["cache_size"]
    if opts.get("data"):
        from .data import FolderDataset

        ds = FolderDataset(opts["data"])
        if ds.cls != cls:
            raise ValueError(f"{opts['data']} holds {ds.cls!r} samples, not {cls!r}: train `{ds.cls}` on it or "
                             f"pass a {cls} dataset")
        n = min(n, len(ds))
        items = (ds[i] for i in range(n))
        bank = _items_to_bank(items, n, f"reading {opts['data']}", opts["conditional"])
        if bank.maps.shape[-1] != res:
            import torch.nn.functional as F

            bank.maps = F.interpolate(bank.maps.float(), size=(res, res), mode="area").half()
            if bank.patterns is not None:
                bank.patterns = F.interpolate(bank.patterns.float(), size=(res, res), mode="area").half()
        # the intensity is per pixel: resampling the maps from ds.res to res scales it by res / ds.res
        bank.height_scale = ds.height_scale * res / (ds.res or res)
    else:
        from .data import ProceduralDataset

        ds = ProceduralDataset(cls, res, n, opts["seed"], augment=True)
        bank = _items_to_bank((ds[i] for i in range(n)), n, f"sampling {cls} data", opts["conditional"])
        bank.height_scale = get_class(cls).height_scale_at(res)
    exp_c = opts["out_channels"]
    if bank.maps.shape[1] != exp_c:
        raise ValueError(f"training items have {bank.maps.shape[1]} channels, class {cls} needs {exp_c}")
    return bank


# ------------------------------------------------------------------------------------------------
# distributed helpers
# ------------------------------------------------------------------------------------------------
def _dist_setup():
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws <= 1:
        return 0, 1
    import torch
    import torch.distributed as dist

    if not dist.is_initialized():
        if torch.cuda.is_available():
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _allreduce_grads(module, world: int):
    if world <= 1:
        return
    import torch.distributed as dist

    for p in module.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= world


def _broadcast(module, world: int):
    if world <= 1:
        return
    import torch.distributed as dist

    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, 0)


# ------------------------------------------------------------------------------------------------
# training
# ------------------------------------------------------------------------------------------------
class Trainer:
    """Holds models, optimisers and RNG; ``step()`` runs one G+D iteration."""

    def __init__(self, opts: dict, bank: MapBank, rank: int = 0, world: int = 1):
        import copy

        import torch

        self.opts, self.bank, self.rank, self.world = opts, bank, rank, world
        hs = opts.get("height_scale") or bank.height_scale or get_class(opts["material_class"]).height_scale_at(opts["res"])
        opts["height_scale"] = float(hs)
        import random

        import numpy as np

        torch.manual_seed(opts["seed"])
        np.random.seed(opts["seed"] & 0xFFFFFFFF)
        random.seed(opts["seed"])
        self.device = resolve_device(opts.get("device"))
        self.G, self.D = build_models(opts, hs)
        self.G.to(self.device)
        self.D.to(self.device)
        self.G_ema = copy.deepcopy(self.G).eval().requires_grad_(False)
        _broadcast(self.G, world)
        _broadcast(self.D, world)
        self.G_ema.load_state_dict(self.G.state_dict())
        c = opts["r1_every"] / (opts["r1_every"] + 1)
        self.optG = torch.optim.Adam(self.G.parameters(), lr=opts["lr"], betas=(0.0, 0.99), eps=1e-8)
        self.optD = torch.optim.Adam(self.D.parameters(), lr=opts["lr"] * c, betas=(0.0, 0.99 ** c), eps=1e-8)
        self.gen = torch.Generator().manual_seed(opts["seed"] * 1000 + 17 + rank)
        self.it = 0
        self.nimg = 0

    # -- helpers ------------------------------------------------------------------------------
    def _noise(self, b):
        import torch

        return [torch.randn(b, *s, generator=self.gen).to(self.device) for s in self.G.noise_shapes(self.opts["res"])]

    def _joint_roll(self, maps, pat):
        import torch

        r = maps.shape[-1]
        dy, dx = (int(v) for v in torch.randint(0, r, (2,), generator=self.gen))
        maps = torch.roll(maps, (dy, dx), dims=(2, 3))
        pat = None if pat is None else torch.roll(pat, (dy, dx), dims=(2, 3))
        return maps, pat

    def _gen(self, b, pat):
        import torch

        z = torch.randn(b, self.G.z_dim, generator=self.gen).to(self.device)
        return self.G(z, pat, noise=self._noise(b))

    # -- one iteration ------------------------------------------------------------------------
    def step(self) -> dict:
        import torch
        import torch.nn.functional as F

        o, G, D = self.opts, self.G, self.D
        b = o["batch"]
        stats = {}
        real, pat = self.bank.draw(b, self.gen, device=self.device)

        # discriminator: logistic loss (+ lazy R1 on the real input incl. the pattern)
        G.requires_grad_(False)
        D.requires_grad_(True)
        with torch.no_grad():
            fake = self._gen(b, pat)
        f_maps, f_pat = self._joint_roll(fake, pat)
        r_maps, r_pat = self._joint_roll(real, pat)
        do_r1 = o["r1_every"] > 0 and self.it % o["r1_every"] == 0
        if do_r1:
            r_maps = r_maps.detach().requires_grad_(True)
            if r_pat is not None:
                r_pat = r_pat.detach().requires_grad_(True)
        logits_f = D(f_maps, f_pat)
        logits_r = D(r_maps, r_pat)
        loss_d = F.softplus(logits_f).mean() + F.softplus(-logits_r).mean()
        stats["loss_D"] = float(loss_d.detach())
        if o["conditional"] and o.get("mismatch_weight", 0) > 0 and b > 1:
            # matching-aware D: real maps with another item's pattern are fake
            logits_m = D(r_maps.detach(), torch.roll(r_pat, 1, dims=0).detach())
            loss_m = F.softplus(logits_m).mean()
            loss_d = loss_d + o["mismatch_weight"] * loss_m
            stats["D_mismatch"] = float(logits_m.detach().mean())
        stats["D_real"], stats["D_fake"] = float(logits_r.detach().mean()), float(logits_f.detach().mean())
        if do_r1:
            inputs = [r_maps] + ([r_pat] if r_pat is not None else [])
            grads = torch.autograd.grad(logits_r.sum(), inputs, create_graph=True)
            pen = sum(g.square().sum(dim=(1, 2, 3)) for g in grads).mean()
            loss_d = loss_d + pen * (o["r1_gamma"] / 2) * o["r1_every"]
            stats["r1"] = float(pen.detach())
        self.optD.zero_grad(set_to_none=True)
        loss_d.backward()
        _allreduce_grads(D, self.world)
        self.optD.step()

        # generator: non-saturating loss (+ L_shift for conditional models)
        G.requires_grad_(True)
        D.requires_grad_(False)
        fake = self._gen(b, pat)
        f_maps, f_pat = self._joint_roll(fake, pat)
        loss_g = F.softplus(-D(f_maps, f_pat)).mean()
        stats["loss_G"] = float(loss_g.detach())
        if (o["conditional"] and o["shift_weight"] > 0 and self.it % o["shift_every"] == 0
                and not G.phase_aligned):
            l_shift = self.shift_loss(pat)
            loss_g = loss_g + l_shift * o["shift_weight"] * o["shift_every"]
            stats["L_shift"] = float(l_shift.detach())
        self.optG.zero_grad(set_to_none=True)
        loss_g.backward()
        _allreduce_grads(G, self.world)
        self.optG.step()
        D.requires_grad_(True)

        # EMA
        self.nimg += b * self.world
        ema_nimg = o["ema_kimg"] * 1000
        if o["ema_rampup"]:
            ema_nimg = min(ema_nimg, self.nimg * o["ema_rampup"])
        beta = 0.5 ** (b * self.world / max(ema_nimg, 1e-8))
        with torch.no_grad():
            for pe, p in zip(self.G_ema.parameters(), G.parameters()):
                pe.copy_(p.detach().lerp(pe, beta))
            for be, bf in zip(self.G_ema.buffers(), G.buffers()):
                be.copy_(bf)
        self.it += 1
        return stats

    def shift_loss(self, pat):
        """L_shift = mean |roll(G(p, z, n), r) - G(roll(p, r), z, shift(n, r))| for one random integer r."""
        import torch

        G, b, r = self.G, pat.shape[0], self.opts["res"]
        z = torch.randn(b, G.z_dim, generator=self.gen).to(self.device)
        noise = self._noise(b)
        dy, dx = (int(v) for v in torch.randint(1, r, (2,), generator=self.gen))
        ws = G.mapping_forward(z)
        o1 = G.synthesis(ws, pat, noise)
        o2 = G.synthesis(ws, torch.roll(pat, (dy, dx), dims=(2, 3)), G.shift_noise(noise, dy, dx, r))
        return (torch.roll(o1, (dy, dx), dims=(2, 3)) - o2).abs().mean()

    # -- persistence --------------------------------------------------------------------------
    def state(self) -> tuple[dict, dict]:
        from .nets.checkpoint import optimizer_to_tensors, prefixed, rng_to_tensors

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
        meta = {"format": "tilegen_mi.train.v1", "iteration": self.it, "nimg": self.nimg,
                "kimg": self.nimg / 1000, "options": self.opts, "G_config": self.G.cfg.to_dict(),
                "D_config": self.D.cfg.to_dict(), "optG": mg, "optD": md, "rng": mr,
                "material_class": self.opts["material_class"]}
        return t, meta

    def save(self, out: Path):
        from .nets.checkpoint import save_generator, save_tensors

        t, meta = self.state()
        save_tensors(out / "checkpoint.safetensors", t, meta)
        save_generator(out / "G_ema.safetensors", self.G_ema,
                       {"kimg": self.nimg / 1000, "iteration": self.it, "training": self.opts,
                        "w_avg_tracked": True})

    def load(self, out: Path):
        from .nets.checkpoint import load_tensors, optimizer_from_tensors, rng_from_tensors, unprefixed

        t, meta = load_tensors(out / "checkpoint.safetensors")
        self.G.load_state_dict(unprefixed("G", t))
        self.G_ema.load_state_dict(unprefixed("G_ema", t))
        self.D.load_state_dict(unprefixed("D", t))
        optimizer_from_tensors(self.optG, "optG", t, meta["optG"])
        optimizer_from_tensors(self.optD, "optD", t, meta["optD"])
        rng_from_tensors(t, meta["rng"], self.gen)
        self.it, self.nimg = int(meta["iteration"]), int(meta["nimg"])
        c = self.opts["r1_every"] / (self.opts["r1_every"] + 1)
        for grp in self.optG.param_groups:  # a learning rate changed on resume takes effect
            grp["lr"] = self.opts["lr"]
        for grp in self.optD.param_groups:
            grp["lr"] = self.opts["lr"] * c
        for ch in self.opts.get("recipe_changes", []):
            ch.setdefault("iteration", self.it)

    def sample_sheet(self, path: Path, n: int | None = None):
        """PNG grid: one row per sample [pattern,] albedo (display), height, roughness[, metallic][, render]."""
        import torch

        n = n or self.opts["sample_count"]
        g = torch.Generator().manual_seed(1234)
        z = torch.randn(n, self.G.z_dim, generator=g).to(self.device)
        pat = None
        if self.bank.patterns is not None:
            pat = self.bank.patterns[: n].float().to(self.device)
        noise = [torch.randn(n, *s, generator=g).to(self.device) for s in self.G.noise_shapes(self.opts["res"])]
        with torch.no_grad():
            x = self.G_ema(z, pat, noise=noise).cpu()
        save_sheet(path, self.G_ema.to_material(x), None if pat is None else pat.cpu())


def resolve_device(name=None):
    """``auto``/None -> CUDA when available, else CPU; anything else is passed to ``torch.device``."""
    import torch

    if name in (None, "auto"):
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        return torch.device("cpu")
    return torch.device(name)


def material_columns(mat, pattern=None, render: bool = True):
    """List of (B, 3, H, W) display images: [pattern,] albedo, height, roughness[, metallic][, flash]."""
    from .maps.color import tonemap

    g3 = lambda t: t.clamp(0, 1).repeat(1, 3, 1, 1)
    cols = []
    if pattern is not None:
        cols.append(g3(pattern))
    cols += [tonemap(mat.albedo), g3(mat.height), g3(mat.roughness)]
    if mat.metallic is not None:
        cols.append(g3(mat.metallic))
    if render:
        try:
            from .render import render_flash

            cols.append(tonemap(render_flash(mat.detach())))
        except Exception:  # renderer unavailable in this build
            pass
    return cols


def save_sheet(path, mat, pattern=None, render: bool = True, pad: int = 2):
    """Write a PNG sample sheet (rows = batch items, columns = maps), atomically."""
    import numpy as np
    import torch
    from PIL import Image

    from .util import atomic_path

    cols = material_columns(mat, pattern, render)
    rows = []
    for i in range(mat.batch):
        row = [torch.nn.functional.pad(c[i], (pad, pad, pad, pad), value=1.0) for c in cols]
        rows.append(torch.cat(row, dim=2))
    img = torch.cat(rows, dim=1).clamp(0, 1).permute(1, 2, 0).numpy()
    with atomic_path(path) as tmp:
        Image.fromarray((img * 255 + 0.5).astype(np.uint8)).save(tmp, format="PNG")


def train(opts: dict, out: Path, resume: bool = False, max_iters: int | None = None, quiet: bool = False) -> dict:
    """Run (or continue) a training run in ``out``; returns the last stats dict."""
    import torch

    from .util import progress, write_json

    rank, world = _dist_setup()
    torch.set_num_threads(int(opts.get("threads") or 1))
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "data_cache.safetensors"
    if cache.is_file():
        bank = MapBank.load(cache)
    else:
        bank = build_bank(opts)
        if rank == 0:
            bank.save(cache)
    trainer = Trainer(opts, bank, rank, world)
    if resume:
        trainer.load(out)
    if rank == 0:
        write_json(out / "options.json", trainer.opts)
        (out / "samples").mkdir(exist_ok=True)
    stop = {"flag": False}

    def _handler(sig, frame):
        stop["flag"] = True

    old = {s: signal.signal(s, _handler) for s in (signal.SIGTERM, signal.SIGINT)} \
        if threading_main() else {}
    total_nimg = int(opts["kimg"] * 1000)
    t_start = time.time()
    t_snap = time.time()
    t_log, n_log = time.time(), trainer.nimg
    last, acc = {}, {}
    bar = progress(total=total_nimg, desc=f"train {opts['material_class']}", unit="img", disable=quiet or None)
    bar.update(trainer.nimg)
    try:
        while trainer.nimg < total_nimg and not stop["flag"]:
            if max_iters is not None and trainer.it >= max_iters:
                break
            if opts.get("minutes") and time.time() - t_start > opts["minutes"] * 60:
                break
            stats = trainer.step()
            bar.update(opts["batch"] * world)
            for k, v in stats.items():
                if not math.isfinite(v):
                    raise FloatingPointError(f"non-finite {k} = {v} at iteration {trainer.it}")
            last = stats
            for k, v in stats.items():
                acc.setdefault(k, []).append(v)
            if rank == 0 and trainer.it % opts["log_every"] == 0:
                dt = time.time() - t_log
                means = {k: round(sum(v) / len(v), 5) for k, v in acc.items()}
                line = dict(it=trainer.it, kimg=round(trainer.nimg / 1000, 4),
                            img_s=round((trainer.nimg - n_log) / max(dt, 1e-9), 3), time=round(time.time(), 1),
                            **means)
                with open(out / "stats.jsonl", "a") as f:
                    f.write(json.dumps(line) + "\n")
                t_log, n_log = time.time(), trainer.nimg
                acc = {}
            if rank == 0 and time.time() - t_snap > opts["snap_min"] * 60:
                trainer.save(out)
                trainer.sample_sheet(out / "samples" / f"sheet_{trainer.nimg // 1000:06d}k.png")
                t_snap = time.time()
    finally:
        bar.close()
        if rank == 0:
            trainer.save(out)
            try:
                trainer.sample_sheet(out / "samples" / "latest.png")
            except Exception as e:  # a sheet must never lose a checkpoint
                print(f"sample sheet failed: {e}", file=sys.stderr)
        for s, h in old.items():
            signal.signal(s, h)
    last = dict(last, iteration=trainer.it, kimg=trainer.nimg / 1000)
    return last


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def run(args) -> int:
    if getattr(args, "export", None) is not None:
        from .nets.checkpoint import export_generator

        path = export_generator(args.out, args.export or None, expect_class=args.material_class)
        print(json.dumps({"exported": str(path), "from": str(args.out)}))
        return 0
    opts = resolve_options(args)
    out = Path(args.out)
    last = train(opts, out, resume=args.resume, max_iters=getattr(args, "max_iters", None))
    print(json.dumps({"run": str(out), **{k: (round(v, 5) if isinstance(v, float) else v)
                                          for k, v in last.items()}}))
    return 0
