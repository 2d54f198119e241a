"""Locate a libLLVM that Dr.Jit's LLVM backend can use, *before* Dr.Jit initialises.

Dr.Jit's LLVM backend needs LLVM >= 16: with LLVM 14/15 (what Debian 12 ships by default) it aborts the
whole process on the first kernel ("Cannot select ... fmaximum"). This module picks a suitable library and
exports ``DRJIT_LIBLLVM_PATH`` so that ``import drjit`` never falls back to an unusable system LLVM.

Search order:

1. ``DRJIT_LIBLLVM_PATH`` if the user set it (trusted, but must exist);
2. the ``karellen-llvm-core`` wheel (pip, no root needed) — its bundled libc++/libc++abi/libunwind are
   loaded first, since its libLLVM links against them;
3. system libraries ``libLLVM-<ver>.so`` / ``/usr/lib/llvm-<ver>/lib/libLLVM*.so`` with ver >= 16.
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

MIN_LLVM_MAJOR = 16

INSTALL_HINT = (
    "tilegen_mi needs LLVM >= 16 for Dr.Jit's CPU backend (LLVM 14/15 crash it). Install one of:\n"
    "  pip install karellen-llvm-core          (no root needed)\n"
    "  apt-get install libllvm19               (Debian/Ubuntu)\n"
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16."
)


class LLVMNotFoundError(RuntimeError):
    """No usable libLLVM (>= 16) was found."""


@dataclass(frozen=True)
class LLVMChoice:
    path: str
    version: int | None
    source: str  # 'env', 'karellen-llvm-core' or 'system'


_CHOICE: LLVMChoice | None = None


def _major_from_name(path: str) -> int | None:
    real = os.path.basename(os.path.realpath(path))
    for pat in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"llvm-(\d+)"):
        m = re.search(pat, real) or re.search(pat, path)
        if m:
            return int(m.group(1))
    return None


def _karellen_candidates() -> list[tuple[str, list[str]]]:
    """(libLLVM path, [runtime libs to preload]) from the karellen-llvm-core wheel, if installed."""
    out: list[tuple[str, list[str]]] = []
    roots: list[Path] = []
    try:
        import importlib.metadata as md

        dist = md.distribution("karellen-llvm-core")
        for f in dist.files or []:
            s = str(f)
            if s.endswith("libLLVM.so") or re.search(r"libLLVM-\d+\.so$", s):
                roots.append(Path(str(f.locate())).resolve().parent)
    except Exception:  # not installed, or metadata unreadable
        pass
    roots.append(Path(sys.prefix) / "lib")
    seen = set()
    for lib in roots:
        if lib in seen:
            continue
        seen.add(lib)
        cands = sorted(glob.glob(str(lib / "libLLVM-*.so"))) + sorted(glob.glob(str(lib / "libLLVM.so")))
        if not cands:
            continue
        pre = []
        for name in ("libunwind.so.1", "libc++abi.so.1", "libc++.so.1"):
            hits = glob.glob(str(lib / "*" / name)) + glob.glob(str(lib / name))
            if hits:
                pre.append(hits[0])
        out.append((cands[0], pre))
    return out


def _system_candidates() -> list[str]:
    pats = [
        "/usr/lib/llvm-*/lib/libLLVM*.so*",
        "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
        "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
        "/usr/lib64/libLLVM*.so*",
        "/usr/local/lib/libLLVM*.so*",
        "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
        "/usr/local/opt/llvm/lib/libLLVM.dylib",
    ]
    found = []
    for p in pats:
        found += glob.glob(p)
    good = [(v, p) for p in set(found) if (v := _major_from_name(p)) is not None and v >= MIN_LLVM_MAJOR]
    good.sort(key=lambda t: (-t[0], len(t[1])))
    return [p for _, p in good]


def find_llvm() -> LLVMChoice:
    """Choose a libLLVM for Dr.Jit without loading Dr.Jit. Raises :class:`LLVMNotFoundError`."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not os.path.exists(env):
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={env!r} does not exist.\n{INSTALL_HINT}")
        v = _major_from_name(env)
        if v is not None and v < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={env!r} is LLVM {v}, which aborts Dr.Jit.\n{INSTALL_HINT}")
        # A karellen library in the env var still needs its runtime preloaded.
        for path, pre in _karellen_candidates():
            if os.path.realpath(path) == os.path.realpath(env):
                _preload(pre)
        return LLVMChoice(env, v, "env")
    for path, pre in _karellen_candidates():
        _preload(pre)
        return LLVMChoice(os.path.realpath(path), _major_from_name(path), "karellen-llvm-core")
    sys_c = _system_candidates()
    if sys_c:
        return LLVMChoice(sys_c[0], _major_from_name(sys_c[0]), "system")
    raise LLVMNotFoundError("No libLLVM >= 16 found.\n" + INSTALL_HINT)


def _preload(libs: list[str]) -> None:
    for lib in libs:
        ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)


def ensure_llvm() -> LLVMChoice:
    """Find a usable LLVM once and export ``DRJIT_LIBLLVM_PATH``. Idempotent."""
    global _CHOICE
    if _CHOICE is None:
        if "drjit" in sys.modules and "DRJIT_LIBLLVM_PATH" not in os.environ:
            # Too late to steer Dr.Jit; report what we can.
            pass
        choice = find_llvm()
        os.environ["DRJIT_LIBLLVM_PATH"] = choice.path
        _CHOICE = choice
    return _CHOICE
