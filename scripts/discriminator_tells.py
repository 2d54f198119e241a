"""What gives a generator's samples away to its own discriminator: prints JSON, one record per training state.

For each compact training state (``tilegen train --export-state``) or full checkpoint: the discriminator's mean
logit on fresh procedural items (``real``; not the training bank, seed 777777) and on the EMA generator's
samples for the same patterns (``fake``), then on samples with one part replaced by the data's:

* ``swap_albedo`` / ``swap_height`` / ``swap_roughness`` (/ ``swap_metallic``): that whole map;
* ``swap_height_detail``: the data's fine detail (the height minus its 3x3 box mean) on the sample's coarse height;
* ``swap_height_layout``: the data's coarse height under the sample's fine detail;
* ``zero_noise_conv<k>`` (the last two synthesis convs): the same samples (same z and noise) with that conv's
  noise strengths set to 0: a positive ``recovered_*`` means the discriminator holds that noise against the
  samples, about 0 that it does not see it;
* ``zero_field`` (unconditional models): the same samples with the spatial latent field's projection set to 0 (as
  ``eval_generator --field-scale 0``): a positive ``recovered_zero_field`` means the discriminator holds what the
  field paints against the samples.

``real_by_kind`` (classes whose procedural items come in kinds: metal, stone): per kind, the count and mean
logit of the fresh items, and ``recovered`` as for the swaps: where that kind stands between the samples (0) and
all the data (1). A kind near 0 or below is one the discriminator scores like the samples: the adversarial loss
does not ask the generator for more of it.

``recovered_*`` is the share of the real-fake gap that the swap closes (1: the swapped sample scores like the
data). ``bank``: the mean logit on ``--n-bank`` items of the state's own training bank (procedural runs: the items
its slots hold after the state's bank replacements; default ``--n``), ``real_n_bank`` on as many fresh items, and
``memorised``, how far above the fresh items the bank's score as a share of the real-fake gap (about 0: the
discriminator judges its training items like any others; it grows as a fixed bank is learnt). ``noise``: per conv,
the noise strength(s) and their size relative to the features they are added to (std of the feature map; noise is
N(0, 1)). ``--figure PNG``: for the first state, data and samples side by
side (height, its 3x3 detail, roughness), four patterns.

    python scripts/discriminator_tells.py tilegen_mi/weights/resume/pilot/tile_cb2048_res128_g1.6.safetensors
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from tilegen_mi.data.dataset import item_seed
from tilegen_mi.data.sampling import sample_dict
from tilegen_mi.errors import InputError
from tilegen_mi.nets.checkpoint import load_tensors
from tilegen_mi.training.options import TrainingOptions
from tilegen_mi.training.bank import MapBank, procedural_source
from tilegen_mi.training.state import load_state_file
from tilegen_mi.training.trainer import build_models

FRESH_SEED = 777777


def load_models(path: Path):
    """(G_ema, D, metadata) of a compact state or a full checkpoint."""
    try:
        t, meta = load_state_file(path)
    except InputError:  # not a compact state: a full checkpoint
        t, meta = load_tensors(path)
    if "options" not in meta:
        raise InputError(f"{path}: not a training state or checkpoint; pass a file written by tilegen train")
    opts = TrainingOptions.from_json(meta["options"], str(path))
    G, D = build_models(opts, meta["G_config"]["height_scale"])
    G.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("G_ema.")})
    D.load_state_dict({k[2:]: v for k, v in t.items() if k.startswith("D.")})
    return G.eval().requires_grad_(False), D.eval().requires_grad_(False), meta, opts


def _items(opts: TrainingOptions, index, desc: str, seed: int | None = None):
    """Items ``index`` of the run's procedural stream (of another ``seed``: fresh items of the same distribution)."""
    src = procedural_source(opts if seed is None else dataclasses.replace(opts, seed=seed))
    index = list(index)
    bank = MapBank.from_items((src[i] for i in index), len(index), desc, bool(opts.conditional))
    return bank.maps.float(), None if bank.patterns is None else bank.patterns.float()


def fresh_items(opts: TrainingOptions, n: int):
    return _items(opts, range(n), "fresh procedural items", FRESH_SEED)


def fresh_kinds(opts: TrainingOptions, n: int) -> list:
    """The procedural kind of each of the first ``n`` fresh items (None for classes without kinds). The kind
    is the item seed's first draw, so it does not depend on the resolution: read at 16 px."""
    return [sample_dict(opts.material_class, item_seed(FRESH_SEED, i), 16)["params"].get("kind") for i in range(n)]


def bank_items(opts: TrainingOptions, meta: dict, n: int):
    """``n`` items (spread over the slots) of the training bank a procedural state was trained on last, or
    None for a ``--data`` run."""
    if not opts.procedural or opts.data:
        return None
    held = MapBank.held_items(int(opts.cache_size), int(meta.get("bank_replaced", 0)))
    slots = torch.linspace(0, len(held) - 1, min(n, len(held))).long().tolist()
    return _items(opts, (held[s] for s in slots), "training-bank items")


def box_mean(x: torch.Tensor, k: int = 3) -> torch.Tensor:
    return F.avg_pool2d(F.pad(x, (k // 2,) * 4, mode="circular"), k, stride=1)


def noise_use(G, pats, n: int = 4) -> list:
    """Per conv: noise strength(s) and max |strength| / feature std."""
    feats = {}
    hooks = [c.noise.register_forward_hook(lambda m, i, o, k=k: feats.__setitem__(k, float(i[0].std())))
             for k, c in enumerate(G.convs)]
    g = torch.Generator().manual_seed(11)
    G(torch.randn(n, G.z_dim, generator=g), None if pats is None else pats[:n], noise=G.make_noise(n, generator=g))
    for h in hooks:
        h.remove()
    out = []
    for k, c in enumerate(G.convs):
        w = c.noise.weight.detach().flatten()
        out.append({"conv": k, "strength_maxabs": round(float(w.abs().max()), 5),
                    "strength_mean": round(float(w.mean()), 5), "relative_to_features": round(float(w.abs().max()) / max(feats[k], 1e-8), 4)})
    return out


def tells(path: Path, n: int, batch: int = 32, n_bank: int | None = None) \
        -> tuple[dict, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    G, D, meta, opts = load_models(path)
    n_bank = n if n_bank is None else n_bank
    fresh_m, fresh_p = fresh_items(opts, max(n, n_bank))
    real, pats = fresh_m[:n], None if fresh_p is None else fresh_p[:n]
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        inputs = [(torch.randn(min(batch, n - i), G.z_dim, generator=g), None if pats is None else pats[i:i + batch],
                   G.make_noise(min(batch, n - i), generator=g)) for i in range(0, n, batch)]
        generate = lambda: torch.cat([G(z, p, noise=nz) for z, p, nz in inputs])  # noqa: E731
        fake = generate()

        def logits(m, p):
            return torch.cat([D(m[i:i + batch], None if p is None else p[i:i + batch]).float().flatten()
                              for i in range(0, m.shape[0], batch)])

        def mean_logit(m, p):
            return float(logits(m, p).mean())

        def score(x):
            return mean_logit(x, pats)

        real_logits = logits(real, pats)
        rec = {"state": str(path), "kimg": round(float(meta["kimg"]), 3), "n": n, "real": round(float(real_logits.mean()), 4),
               "fake": round(score(fake), 4)}
        kinds = fresh_kinds(opts, n)
        if any(k is not None for k in kinds):
            gap = rec["real"] - rec["fake"]
            rec["real_by_kind"] = {}
            for kind in sorted({k for k in kinds if k is not None}):
                v = real_logits[torch.tensor([k == kind for k in kinds])]
                m = float(v.mean())
                rec["real_by_kind"][kind] = {"n": int(v.numel()), "mean_logit": round(m, 4),
                                             "recovered": round((m - rec["fake"]) / gap, 3) if abs(gap) > 1e-6 else None}
        trained = bank_items(opts, meta, n_bank)
        if trained is not None:
            k = trained[0].shape[0]
            rec["n_bank"], rec["bank"] = k, round(mean_logit(*trained), 4)
            rec["real_n_bank"] = round(mean_logit(fresh_m[:k], None if fresh_p is None else fresh_p[:k]), 4)
            rec["memorised"] = round((rec["bank"] - rec["real_n_bank"]) / (rec["real"] - rec["fake"]), 3) \
                if abs(rec["real"] - rec["fake"]) > 1e-6 else None
        parts = {"albedo": slice(0, 3), "height": slice(3, 4), "roughness": slice(4, 5)}
        if real.shape[1] > 5:
            parts["metallic"] = slice(5, 6)
        swapped = {}
        for name, sl in parts.items():
            x = fake.clone()
            x[:, sl] = real[:, sl]
            swapped[name] = score(x)
        fh, rh = fake[:, 3:4], real[:, 3:4]
        for name, h in (("height_detail", box_mean(fh) + rh - box_mean(rh)), ("height_layout", box_mean(rh) + fh - box_mean(fh))):
            x = fake.clone()
            x[:, 3:4] = h.clamp(0, 1)
            swapped[name] = score(x)
        zeroed = {f"zero_noise_conv{k}": G.convs[k].noise.weight for k in range(max(0, len(G.convs) - 2), len(G.convs))}
        if getattr(G, "latent_proj", None) is not None:
            zeroed["zero_field"] = G.latent_proj.weight
        for name, w in zeroed.items():
            kept = w.clone()
            w.zero_()
            swapped[name] = score(generate())
            w.copy_(kept)
        gap = rec["real"] - rec["fake"]
        for name, v in swapped.items():
            rec[f"swap_{name}"] = round(v, 4)
            rec[f"recovered_{name}"] = round((v - rec["fake"]) / gap, 3) if abs(gap) > 1e-6 else None
        rec["noise"] = noise_use(G, pats)
    return rec, real, fake, pats


def figure(path: Path, real: torch.Tensor, fake: torch.Tensor, rows: int = 4) -> None:
    """Columns: data height, sample height, data 3x3 detail, sample 3x3 detail, data roughness, sample roughness."""
    from tilegen_mi.maps.images import save_image

    out = []
    for i in range(min(rows, real.shape[0])):
        hr, hf = real[i:i + 1, 3:4], fake[i:i + 1, 3:4]
        dr, df = hr - box_mean(hr), hf - box_mean(hf)
        s = 4 * float(dr.std()) + 1e-6
        out.append(torch.cat([hr, hf, (dr / s + 0.5).clamp(0, 1), (df / s + 0.5).clamp(0, 1),
                              real[i:i + 1, 4:5], fake[i:i + 1, 4:5]], 3))
    img = torch.cat(out, 2)[0]
    save_image(path, img.repeat_interleave(2, 1).repeat_interleave(2, 2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("states", nargs="+", type=Path, help="compact training states or full checkpoints")
    ap.add_argument("--n", type=int, default=256, help="items and samples per state")
    ap.add_argument("--n-bank", type=int, default=None,
                    help="training-bank items (and as many fresh ones) for 'memorised' (default --n; the bank's "
                         "size for all of it)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--figure", type=Path, default=None, help="PNG of data vs samples for the first state")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        for k, path in enumerate(args.states):
            if not path.is_file():
                raise InputError(f"{path}: no such file; pass a compact state (tilegen train --export-state)")
            rec, real, fake, _ = tells(path, args.n, n_bank=args.n_bank)
            if k == 0 and args.figure:
                figure(args.figure, real, fake)
            print(json.dumps(rec), flush=True)
    except InputError as e:
        print(f"discriminator_tells: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
