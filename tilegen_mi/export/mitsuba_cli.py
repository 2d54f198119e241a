"""``tilegen mitsuba ARGS...``: the standalone Mitsuba 3 renderer (the ``mitsuba`` command of the mitsuba
wheel) run in a child process with the LLVM tilegen_mi found for Dr.Jit, so it never aborts on LLVM 14/15.

Every argument is passed through unchanged, e.g.::

    tilegen mitsuba out/mat0_export/mat0.xml -o flash.exr
    tilegen mitsuba -m llvm_ad_rgb scenes/flash.xml -Dbsdf=principled -Dtexdir=$PWD/out/mat0_export -o f.exr

The child gets ``DRJIT_LIBLLVM_PATH`` and loads the library's runtime (the ``karellen-llvm-core`` libc++)
before Dr.Jit starts, as :func:`tilegen_mi.system.llvm.ensure_llvm` does in this process, and ``-a <shipped scene
folder>``, so includes such as ``bsdfs/principled.xml`` of a copied ``flash.xml`` resolve from any directory.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

# Preload the LLVM runtime (RTLD_LOCAL, as system.llvm does) and hand over to Mitsuba's own command line.
_BOOT = ("import ctypes, sys\n"
         "for lib in [p for p in sys.argv[1].split(':') if p]:\n"
         "    ctypes.CDLL(lib, mode=ctypes.RTLD_LOCAL)\n"
         "from mitsuba.cli import _main\n"
         "sys.argv = ['mitsuba'] + sys.argv[2:]\n"
         "sys.exit(_main())\n")


def add_arguments(p) -> None:
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the mitsuba command (`tilegen mitsuba -h` "
                                                          "prints its help)")
    # every argument belongs to mitsuba, options included (-m VARIANT, -Dname=value, -o FILE, -h): with no
    # prefix character left, argparse hands them all to the REMAINDER positional unchanged
    p.prefix_chars = "\0"


def command(args: list[str]) -> tuple[list[str], dict]:
    """The child command line and environment that run ``mitsuba ARGS`` with the chosen LLVM."""
    from ..system.llvm import ensure_llvm

    choice = ensure_llvm()
    env = dict(os.environ)
    env["DRJIT_LIBLLVM_PATH"] = choice.path
    from ..paths import scenes_dir

    # the shipped scene folder joins the search path, so scenes/*.xml copied anywhere find bsdfs/, lights/, textures/
    return [sys.executable, "-c", _BOOT, ":".join(choice.preload), "-a", str(scenes_dir()), *args], env


def run_mitsuba(args: list[str], **kw) -> subprocess.CompletedProcess:
    """Run the standalone renderer with ``args``; keyword arguments go to :func:`subprocess.run`."""
    cmd, env = command(list(args))
    return subprocess.run(cmd, env=env, **kw)


def run(args) -> int:
    a = list(args.args or [])
    if a and a[0] == "--":
        a = a[1:]
    if not a:
        a = ["--help"]
    return run_mitsuba(a).returncode


__all__ = ["command", "run_mitsuba"]
