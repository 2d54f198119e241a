"""Average the weights of several generator files of one training run (e.g. its snapshots) into one file.

A uniform average of the EMA generators written over a stretch of training is what a longer ``--ema-kimg`` would
have produced, give or take the weighting: a cheap way to see, from snapshots already on disk, whether a longer
half-life helps before a run is switched to it. Floating-point tensors (weights, noise strengths, ``w_avg``)
are averaged; the output's metadata is the last file's, with ``post_training`` listing the averaged files
(``averaged``). ``--field-scale S`` (unconditional models) then multiplies the spatial latent field's effect by S
(:meth:`~tilegen_mi.nets.generator.TileGenerator.scale_field`), recorded as ``post_training.field_scale``; with
``--field-scale`` a single file is accepted (its field-scaled copy).

    python scripts/average_generators.py OUT.safetensors runs/pilot_stone/RUN.snapshots/cpu0*.safetensors
    python scripts/eval_generator.py --class stone --model OUT.safetensors --res 128 --capture-scale --kid-only
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from tilegen_mi.errors import InputError, OutputError
from tilegen_mi.nets.checkpoint import load_generator, save_generator
from tilegen_mi.output import check_output_file


def average(paths: list[Path]):
    """(G, meta): the generator of the last file with every floating-point tensor replaced by the mean over all."""
    loaded = [load_generator(p) for p in paths]
    G, meta = loaded[-1]
    for p, (g, m) in zip(paths, loaded):
        if m["config"] != meta["config"]:
            raise InputError(f"{p}: another generator configuration than {paths[-1]}; average files of one run only")
    states = [g.state_dict() for g, _ in loaded]
    G.load_state_dict({k: torch.stack([s[k] for s in states]).mean(0) if v.is_floating_point() else v
                       for k, v in states[-1].items()})
    return G, meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path, help="the averaged generator file to write (.safetensors)")
    ap.add_argument("generators", nargs="+", type=Path,
                    help="generator files of one run, oldest first (one file with --field-scale)")
    ap.add_argument("--field-scale", type=float, default=1.0, metavar="S",
                    help="multiply the result's spatial latent field by S (unconditional models; default 1)")
    args = ap.parse_args(argv)
    try:
        if args.out.suffix != ".safetensors":
            raise InputError(f"{args.out}: the output must be a .safetensors file")
        if len(args.generators) < 2 and args.field_scale == 1.0:
            raise InputError("give at least two generator files to average, or one with --field-scale S")
        check_output_file(args.out, "OUT")
        G, meta = average(args.generators)
        if args.field_scale != 1.0:
            G.scale_field(args.field_scale)
    except (InputError, OutputError, FileNotFoundError) as e:
        print(f"average_generators: {e}", file=sys.stderr)
        return 2
    keep = {k: v for k, v in meta.items() if k not in ("format", "config", "material_class", "num_ws", "path")}
    post = {"averaged": [str(p) for p in args.generators]}
    if args.field_scale != 1.0:
        post["field_scale"] = args.field_scale
    save_generator(args.out, G, {**keep, "post_training": post})
    what = f"average of {len(args.generators)} generators" if len(args.generators) > 1 else "one generator"
    field = f", field x{args.field_scale:g}" if args.field_scale != 1.0 else ""
    print(f"{args.out}: {what} (last at {meta.get('kimg')} kimg){field}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
