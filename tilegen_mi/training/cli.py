"""``tilegen train CLASS (--procedural | --data DIR) --out RUN_DIR [...]``: the command line of training.

The defaults shown in ``--help`` are those of :class:`tilegen_mi.training.options.TrainingOptions`; an option
not given stays None here and takes the dataclass default (or, with ``--resume``, the run's options.json).
Data parallel: ``torchrun --nproc_per_node N -m tilegen_mi train ...``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..classes import CLASSES, CONDITIONAL_CLASSES
from ..system.cpu import PRECISIONS
from .options import default

__all__ = ["add_arguments", "run"]


def _d(name: str) -> str:
    return f"(default {default(name)})"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("material_class", metavar="CLASS", choices=CLASSES,
                   help=f"material class ({' and '.join(CONDITIONAL_CLASSES)} are pattern-conditioned)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", metavar="DIR", help="a `tilegen dataset` output folder")
    src.add_argument("--procedural", action="store_true", help="sample training data procedurally")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder (created or resumed)")
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoint.safetensors")
    p.add_argument("--res", type=int, help=f"training resolution, a power of two >= 16 {_d('res')}")
    p.add_argument("--kimg", type=float, help=f"stop after this many thousand real images {_d('kimg')}")
    p.add_argument("--minutes", type=float, help="also stop (with a checkpoint) after this wall time")
    p.add_argument("--batch", type=int, help=f"batch per process {_d('batch')}")
    p.add_argument("--lr", type=float, help=f"Adam learning rate for G and D {_d('lr')}")
    p.add_argument("--r1-gamma", type=float, help="R1 weight (default 0.0002 * res^2 / batch)")
    p.add_argument("--shift-weight", type=float, help=f"L_shift weight per iteration {_d('shift_weight')}")
    p.add_argument("--mismatch-weight", type=float,
                   help="conditional models: weight of a D loss term scoring real maps paired with another "
                        f"item's pattern as fake (matching-aware D; default {default('mismatch_weight')} = off)")
    p.add_argument("--no-phase-align", dest="phase_align", action="store_const", const=False,
                   help="conditional models: train the network without phase alignment, so equivariance to "
                        "non-multiples of the encoder stride comes from the L_shift loss alone")
    noise = p.add_mutually_exclusive_group()
    noise.add_argument("--noise-per-channel", dest="noise_per_channel", action="store_const", const=True,
                       help="one learned noise strength per feature channel of each conv instead of one per layer "
                            "(also on --resume: each layer's strength is copied to its channels)")
    noise.add_argument("--noise-per-layer", dest="noise_per_channel", action="store_const", const=False,
                       help="one noise strength per layer (the default)")
    p.add_argument("--cache-size", type=int, help=f"number of training items held in memory {_d('cache_size')}")
    p.add_argument("--bank-refresh", type=float,
                   help="procedural data: replace this many training items by freshly sampled ones per thousand "
                        f"images seen, so the discriminator cannot learn a fixed set (also on --resume) "
                        f"{_d('bank_refresh')}")
    p.add_argument("--ema-kimg", type=float,
                   help="half-life, in thousands of images, of the moving average G_ema of the generator (the model "
                        f"that is exported and sampled; training itself does not change; also on --resume) {_d('ema_kimg')}")
    p.add_argument("--mbstd-group", type=int,
                   help="group size of the discriminator's minibatch standard deviation: how many samples it "
                        "compares at once to see their spread (it has no weights, so also on --resume) "
                        f"{_d('mbstd_group')}")
    p.add_argument("--repeat-weight", type=float,
                   help="unconditional classes: weight of L_repeat, how much samples drawn at twice the training "
                        "size repeat their layout at the training size (the start grid is tiled; a discriminator "
                        f"at the training size cannot see the repeat; 0 = off; also on --resume) {_d('repeat_weight')}")
    p.add_argument("--repeat-every", type=int, help=f"iterations between L_repeat terms {_d('repeat_every')}")
    p.add_argument("--seed", type=int, help=f"random seed {_d('seed')}")
    p.add_argument("--snap-min", type=float, help=f"minutes between checkpoints/sample sheets {_d('snap_min')}")
    p.add_argument("--log-every", type=int, help=f"iterations between stats lines {_d('log_every')}")
    p.add_argument("--channel-base", type=int,
                   help=f"channels at size r = min(max, base / r) {_d('channel_base')}")
    p.add_argument("--channel-max", type=int, help=f"maximum channels {_d('channel_max')}")
    p.add_argument("--start-res", type=int, help="start grid size at the training res (default res/4, "
                                                 "unconditional res/16)")
    p.add_argument("--feature-scale", type=float,
                   help="procedural data: features this many times larger in pixels than the generators' native "
                        "sizes (default: the class value that matches real photos at the 256 px capture "
                        "resolution, scaled with --res; see docs/generator.md)")
    p.add_argument("--feature-scale-jitter", type=float,
                   help=f"procedural data: per-item feature scale jitter factor {_d('feature_scale_jitter')}")
    p.add_argument("--precision", choices=PRECISIONS,
                   help=f"auto: bf16 only on hardware with native bf16 (AMX-BF16/AVX512-BF16 CPUs, recent GPUs) "
                        f"where it is measured faster, else fp32; bf16: convolutions in bfloat16 under autocast "
                        f"(fp32 weights, R1 and demodulation; emulated and ~10x slower on AVX2-only CPUs); "
                        f"fp32 {_d('precision')}")
    p.add_argument("--threads", type=int, help=f"torch CPU threads {_d('threads')}")
    p.add_argument("--device", help=f"torch device: auto (CUDA when available, else CPU), cpu, cuda:0 "
                                    f"{_d('device')}")
    p.add_argument("--from-state", metavar="FILE",
                   help="with --resume on a folder without a run: continue from this compact state (default "
                        "the committed tilegen_mi/weights/resume/CLASS.safetensors)")
    p.add_argument("--export-state", nargs="?", const="", metavar="FILE",
                   help="do not train: write RUN_DIR's latest checkpoint in compact form (float16 weights, "
                        "bfloat16 Adam states) to FILE (default tilegen_mi/weights/resume/CLASS.safetensors) and exit")
    p.add_argument("--export", nargs="?", const="", metavar="FILE",
                   help="do not train: copy RUN_DIR's EMA generator (or the generator file given as --out, e.g. a "
                        "snapshot) to FILE (default tilegen_mi/weights/CLASS.safetensors, the shipped model) and exit")


def run(args) -> int:
    if getattr(args, "export_state", None) is not None:
        from .state import export_state

        path = export_state(Path(args.out), Path(args.export_state) if args.export_state else None)
        print(json.dumps({"exported_state": str(path), "from": str(args.out),
                          "megabytes": round(path.stat().st_size / 2 ** 20, 2)}))
        return 0
    if getattr(args, "export", None) is not None:
        from ..nets.checkpoint import export_generator

        path = export_generator(args.out, args.export or None, expect_class=args.material_class)
        print(json.dumps({"exported": str(path), "from": str(args.out)}))
        return 0
    from .loop import train
    from .options import resolve_options
    from ..output import OutputFolder

    OutputFolder(args.out, "run").check()  # before any work: the run folder can be written

    opts = resolve_options(args)
    out = Path(args.out)
    last = train(opts, out, resume=args.resume)
    print(json.dumps({"run": str(out), **{k: (round(v, 5) if isinstance(v, float) else v)
                                          for k, v in last.items()}}))
    return 0
