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
    "batch": ("tilegen_mi.batch.cli", "capture a whole photo collection, resumably, locally or on a Ray cluster"),
    "edit": ("tilegen_mi.edit", "regenerate a capture with a new or larger pattern or size"),
    "rectify": ("tilegen_mi.rectify.cli", "phone flash photos of the marker sheet -> the multi-photo capture layout"),
    "validate": ("tilegen_mi.capture.validate", "render a capture in a photo's geometry and compare it with the photo"),
    "demo": ("tilegen_mi.demo", "run the main job on embedded defaults"),
    "export": ("tilegen_mi.export.cli", "export a material folder as glTF, MaterialX, USD or a Mitsuba scene"),
    "mitsuba": ("tilegen_mi.export.mitsuba_cli", "run the standalone Mitsuba renderer with a working LLVM"),
    "view": ("tilegen_mi.view.cli", "write a relightable, tiled browser preview (viewer.html) of a material or capture"),
}


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line naming the option and where the help is (exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="tilegen", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"tilegen_mi {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (mod, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=mod)
        try:
            importlib.import_module(mod).add_arguments(sp)
        except Exception as e:  # one broken command must not take the others down; it fails when it is run
            sp.set_defaults(_broken=e)
    return p


def _missing_package(e: BaseException) -> str | None:
    """The third-party package whose absence made a command's import fail, or None (then it is a bug)."""
    name = getattr(e, "name", None) if isinstance(e, ModuleNotFoundError) else None
    if name and not name.split(".")[0] == "tilegen_mi":
        return name.split(".")[0]
    return None


def main(argv=None) -> int:
    """Parse and dispatch. A :class:`~tilegen_mi.errors.TilegenError` (a user error: bad input, option or
    output path) prints one line ``tilegen CMD: error: MESSAGE`` and exits with its ``exit_code`` (2); Ctrl-C
    exits with 130, SIGTERM with 143, from the first line on (also while the commands are still being
    imported). Any other exception is a bug and keeps its traceback."""
    previous = _terminate_like_ctrl_c()
    try:
        return _main(argv)
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


def _main(argv) -> int:
    try:  # building the parser imports every command (torch, ...): an early signal is one line too
        p = build_parser()
    except Terminated:
        print("tilegen: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("tilegen: interrupted", file=sys.stderr)
        return 130
    args = p.parse_args(argv)
    if not getattr(args, "command", None):
        p.print_help()
        return 0
    broken = getattr(args, "_broken", None)
    if broken is not None:
        pkg = _missing_package(broken)
        if pkg is None:  # an error in the package itself: a bug, shown with its traceback
            raise broken
        print(f"tilegen {args.command}: error: needs the Python package {pkg!r}, which is not installed; "
              f"`pip install {pkg}` (or run `bash scripts/bootstrap.sh`)", file=sys.stderr)
        return 2
    from .errors import TilegenError

    _one_line_warnings(args.command)
    try:
        mod = importlib.import_module(args._module)
        return int(mod.run(args) or 0)
    except Terminated:
        print(f"tilegen {args.command}: terminated (SIGTERM); finished outputs are kept, nothing half-written",
              file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"tilegen {args.command}: interrupted", file=sys.stderr)
        return 130
    except TilegenError as e:
        print(f"tilegen {args.command}: error: {one_line(e)}", file=sys.stderr)
        return int(getattr(e, "exit_code", 2))


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a job scheduler) stops a command the way Ctrl-C does: every ``finally`` runs, so an
    atomic write in progress removes its temporary folder and the previous output stays."""


def _raise_terminated(signum, frame):
    raise Terminated


def _terminate_like_ctrl_c():
    """Install the SIGTERM handler (main thread only); returns the previous handler or None."""
    import signal

    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        return None


def _one_line_warnings(command: str) -> None:
    """Print warnings as ``tilegen CMD: warning: MESSAGE`` (one line, no source line)."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"tilegen {command}: warning: {one_line(message)}", file=file or sys.stderr)

    warnings.showwarning = show


def one_line(e) -> str:
    """The message of ``e`` on one line (newlines and runs of blanks folded)."""
    return " ".join(str(e).split()) or type(e).__name__


if __name__ == "__main__":
    raise SystemExit(main())
