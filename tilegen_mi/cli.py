"""The ``tilegen`` command line. Each sub-command lives in the module that owns the feature and exposes
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches."""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS = {
    "doctor": ("tilegen_mi.doctor", "check the installation (versions, variant, LLVM, cache)"),
    "render": ("tilegen_mi.render.cli", "render a material folder in a Mitsuba scene"),
    "crosscheck": ("tilegen_mi.render.crosscheck", "compare the built-in renderer with Mitsuba"),
    "dataset": ("tilegen_mi.data.cli", "write a procedural SVBRDF dataset"),
    "train": ("tilegen_mi.training.cli", "train a tileable generator"),
    "generate": ("tilegen_mi.generate", "generate material folders from a trained model"),
    "capture": ("tilegen_mi.capture.cli", "capture a tileable material from one flash photo"),
    "validate": ("tilegen_mi.validate", "render a capture in a photo's geometry and compare it with the photo"),
    "demo": ("tilegen_mi.demo", "run the main job on embedded defaults"),
    "export": ("tilegen_mi.export.cli", "export a material folder as glTF, MaterialX, USD or a Mitsuba scene"),
    "mitsuba": ("tilegen_mi.export.mitsuba_cli", "run the standalone Mitsuba renderer with a working LLVM"),
}


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="tilegen", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"tilegen_mi {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (mod, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=mod)
        try:
            importlib.import_module(mod).add_arguments(sp)
        except Exception as e:  # one broken feature must not take the other commands down
            sp.set_defaults(_missing=f"{type(e).__name__}: {e}")
    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not getattr(args, "command", None):
        p.print_help()
        return 0
    if getattr(args, "_missing", None):
        print(f"tilegen {args.command}: not available ({args._missing})", file=sys.stderr)
        return 2
    from .errors import TilegenError

    try:
        mod = importlib.import_module(args._module)
        return int(mod.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (TilegenError, FileNotFoundError, ValueError) as e:
        print(f"tilegen {args.command}: error: {e}", file=sys.stderr)
        return getattr(e, "exit_code", 2)


if __name__ == "__main__":
    raise SystemExit(main())
