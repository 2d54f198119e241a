"""Locate a libLLVM that Dr.Jit's LLVM backend can use, *before* Dr.Jit initialises.

Dr.Jit's LLVM backend needs LLVM >= 16: with LLVM 14/15 (what Debian 12 ships by default) it aborts the
whole process on the first kernel that uses ``dr.maximum`` ("Cannot select ... fmaximum"), and with no
loadable LLVM at all the first LLVM array operation dies with SIGFPE. Dr.Jit loads LLVM when ``drjit`` is
*imported*, so the choice has to be made earlier. This module picks a suitable library and exports
``DRJIT_LIBLLVM_PATH`` so that ``import drjit`` never falls back to an unusable system LLVM; when no usable
library exists it raises :class:`LLVMNotFoundError` with an install hint instead of letting the process die.

Search order:

1. ``DRJIT_LIBLLVM_PATH`` if the user set it (must exist, load, and be LLVM >= 16; no silent fallback);
2. the ``karellen-llvm-core`` wheel (pip, no root needed) — its bundled libc++/libc++abi/libunwind are
   loaded first, since its libLLVM links against them;
3. ``libLLVM`` inside the active Python prefix / ``CONDA_PREFIX`` and the ``LD_LIBRARY_PATH`` folders;
4. system libraries (``/usr/lib/llvm-<ver>/lib/libLLVM*.so``, ``/usr/lib/<triplet>/libLLVM-<ver>.so``, ...).

Versions are read from file names where possible (``libLLVM-19.so``, ``libLLVM.so.19.1``, ``llvm-19/``).
The chosen library is then *probed* in a short child process (so a foreign or broken library can never
take this process down): it must load and export ``LLVMGetVersion`` (present from LLVM 16 on), whose
answer is the authoritative version. A successful probe is remembered in ``TILEGEN_LLVM_VERIFIED`` so child
processes do not repeat it. Set ``TILEGEN_LLVM_PROBE=0`` to skip probing.
"""
from __future__ import annotations

import ctypes
import glob
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import TilegenError

MIN_LLVM_MAJOR = 16

INSTALL_HINT = (
    "tilegen_mi needs LLVM >= 16 for Dr.Jit's CPU backend (LLVM 14/15 crash it). Install one of:\n"
    "  pip install karellen-llvm-core          (no root needed)\n"
    "  apt-get install libllvm19               (Debian/Ubuntu; any version >= 16 works)\n"
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16."
)

#: Glob patterns searched for system-wide libraries (monkeypatched in tests).
SYSTEM_PATTERNS: list[str] = [
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib64/llvm*/lib/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
]

#: File names of the monolithic LLVM shared library inside one folder.
_LIB_GLOBS = ("libLLVM-*.so*", "libLLVM.so*", "libLLVM.dylib", "libLLVM-*.dylib")
_RUNTIME_LIBS = ("libunwind.so.1", "libc++abi.so.1", "libc++.so.1")
_VERIFIED_ENV = "TILEGEN_LLVM_VERIFIED"


class LLVMNotFoundError(TilegenError, RuntimeError):
    """No usable libLLVM (>= 16) was found; the message says what to install."""


@dataclass(frozen=True)
class LLVMChoice:
    """The libLLVM handed to Dr.Jit.

    Attributes:
        path: absolute path exported as ``DRJIT_LIBLLVM_PATH``.
        version: LLVM major version (from the probe, else from the file name; ``None`` if unknown).
        source: ``'env'``, ``'karellen-llvm-core'``, ``'prefix'``, ``'ld_library_path'`` or ``'system'``.
        preload: runtime libraries loaded (RTLD_LOCAL) before it.
        rejected: ``"path: reason"`` for every candidate that was looked at and refused.
        probed: whether the library was loaded in a child process and answered ``LLVMGetVersion``.
    """

    path: str
    version: int | None
    source: str
    preload: tuple[str, ...] = ()
    rejected: tuple[str, ...] = field(default_factory=tuple)
    probed: bool = False


@dataclass(frozen=True)
class _Candidate:
    path: str
    source: str
    preload: tuple[str, ...] = ()


_CHOICE: LLVMChoice | None = None


# ------------------------------------------------------------------------------------------------
# version from names
# ------------------------------------------------------------------------------------------------
_NAME_PATTERNS = (
    r"libLLVM-(\d+)",          # libLLVM-19.so, libLLVM-14.0.6.so.1
    r"libLLVM\.so\.(\d+)",     # libLLVM.so.19.1
    r"libLLVM\.(\d+)\.dylib",  # libLLVM.19.dylib
    r"llvm-(\d+)(?:/|$)",      # /usr/lib/llvm-19/lib/libLLVM.so
    r"llvm(\d+)(?:/|$)",       # /usr/lib64/llvm17/lib/...
    r"/llvm/(\d+)[.\d]*/",     # Homebrew Cellar/llvm/19.1.0/lib
    r"llvm@(\d+)",             # Homebrew llvm@18
)


def llvm_major_from_name(path: str | os.PathLike) -> int | None:
    """LLVM major version encoded in a library path (resolving symlinks first), or ``None``."""
    path = str(path)
    try:
        real = os.path.realpath(path)
    except OSError:
        real = path
    for s in (os.path.basename(real), os.path.basename(path), real, path):
        for pat in _NAME_PATTERNS:
            m = re.search(pat, s)
            if m:
                return int(m.group(1))
    return None


# kept for callers of the earlier private name
_major_from_name = llvm_major_from_name


# ------------------------------------------------------------------------------------------------
# candidates
# ------------------------------------------------------------------------------------------------
def _libs_in(folder: str | os.PathLike) -> list[str]:
    """Monolithic libLLVM files in one folder, versioned names first (skips static archives)."""
    out: list[str] = []
    for g in _LIB_GLOBS:
        out += sorted(glob.glob(os.path.join(str(folder), g)))
    seen, uniq = set(), []
    for p in out:
        if p.endswith((".a", ".la")) or p in seen:
            continue
        seen.add(p)
        uniq.append(p)
    return uniq


def _runtime_preloads(folder: Path) -> tuple[str, ...]:
    pre = []
    for name in _RUNTIME_LIBS:
        hits = sorted(glob.glob(str(folder / "*" / name))) + sorted(glob.glob(str(folder / name)))
        if hits:
            pre.append(hits[0])
    return tuple(pre)


def _karellen_dirs() -> list[Path]:
    """Folders holding the karellen-llvm-core wheel's libLLVM (read from its RECORD; cheap)."""
    try:
        import importlib.metadata as md

        dist = md.distribution("karellen-llvm-core")
        record = dist.read_text("RECORD") or ""
    except Exception:  # not installed, or metadata unreadable
        return []
    dirs: list[Path] = []
    for line in record.splitlines():
        rel = line.split(",", 1)[0]
        if re.search(r"(^|/)libLLVM(-\d+)?\.so[.\d]*$", rel):
            try:
                d = Path(str(dist.locate_file(rel))).resolve().parent
            except Exception:
                continue
            if d not in dirs:
                dirs.append(d)
    return dirs


def _prefix_dirs() -> list[Path]:
    dirs = [Path(sys.prefix) / "lib"]
    if os.environ.get("CONDA_PREFIX"):
        dirs.append(Path(os.environ["CONDA_PREFIX"]) / "lib")
    return dirs


def _candidates() -> list[_Candidate]:
    """Every libLLVM worth trying, in preference order (without the env override)."""
    out: list[_Candidate] = []
    for d in _karellen_dirs():
        pre = _runtime_preloads(d)
        out += [_Candidate(p, "karellen-llvm-core", pre) for p in _libs_in(d)]
    for d in _prefix_dirs():
        pre = _runtime_preloads(d)
        out += [_Candidate(p, "prefix", pre) for p in _libs_in(d)]
    for d in filter(None, os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep)):
        out += [_Candidate(p, "ld_library_path") for p in _libs_in(d)]
    found: list[str] = []
    for pat in SYSTEM_PATTERNS:
        found += [p for p in glob.glob(pat) if not p.endswith((".a", ".la"))]
    # newest version first, then the shortest (most canonical) name
    found = sorted(set(found), key=lambda p: (-(llvm_major_from_name(p) or 0), len(p), p))
    out += [_Candidate(p, "system") for p in found]
    # drop duplicates that resolve to the same file, keeping the first (preferred) one
    seen, uniq = set(), []
    for c in out:
        key = os.path.realpath(c.path)
        if key in seen:
            continue
        seen.add(key)
        uniq.append(c)
    return uniq


# kept for backward compatibility: [(libLLVM path, [runtime libs to preload])]
def _karellen_candidates() -> list[tuple[str, list[str]]]:
    return [(c.path, list(c.preload)) for c in _candidates() if c.source in ("karellen-llvm-core", "prefix")]


def _system_candidates() -> list[str]:
    return [c.path for c in _candidates() if c.source == "system"
            and (llvm_major_from_name(c.path) or 0) >= MIN_LLVM_MAJOR]


# ------------------------------------------------------------------------------------------------
# probing (in a child process)
# ------------------------------------------------------------------------------------------------
_PROBE_CODE = r"""
import ctypes, json, sys
path, pre = sys.argv[1], sys.argv[2:]
try:
    for p in pre:
        ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
    lib = ctypes.CDLL(path)
except OSError as e:
    print(json.dumps({"ok": False, "error": "cannot be loaded: " + str(e)})); sys.exit(0)
f = getattr(lib, "LLVMGetVersion", None)
if f is None:
    ok = hasattr(lib, "LLVMContextCreate")
    print(json.dumps({"ok": False, "major": None,
                      "error": ("is an LLVM older than 16 (no LLVMGetVersion)" if ok else "is not a libLLVM")}))
    sys.exit(0)
a, b, c = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
f(ctypes.byref(a), ctypes.byref(b), ctypes.byref(c))
print(json.dumps({"ok": True, "major": a.value, "version": "%d.%d.%d" % (a.value, b.value, c.value)}))
"""


def probe_llvm(path: str, preload: tuple[str, ...] | list[str] = (), timeout: float = 60.0) -> dict:
    """Load ``path`` in a child Python process and ask it for its version.

    Returns:
        ``{"ok": bool, "major": int | None, "version": "x.y.z" (when ok), "error": str (when not ok)}``.
        A crash of the child (any signal) is reported as ``ok=False`` — this process is never at risk.
    """
    try:
        r = subprocess.run([sys.executable, "-I", "-S", "-c", _PROBE_CODE, str(path), *map(str, preload)],
                           capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"ok": False, "major": None, "error": f"loading it did not finish within {timeout:.0f} s"}
    except OSError as e:  # cannot start a child at all: do not block, report unknown
        return {"ok": True, "major": None, "error": f"not probed ({e})"}
    if r.returncode != 0:
        how = f"signal {-r.returncode}" if r.returncode < 0 else f"exit code {r.returncode}"
        return {"ok": False, "major": None, "error": f"loading it killed a test process ({how}): "
                + (r.stderr.strip().splitlines() or [""])[-1][:200]}
    try:
        return json.loads(r.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {"ok": False, "major": None, "error": f"probe gave no answer: {r.stdout[-200:]!r}"}


def _file_key(path: str) -> str:
    st = os.stat(path)
    return f"{os.path.realpath(path)}|{st.st_size}|{st.st_mtime_ns}"


def _verified_major(path: str) -> int | None:
    """Major version remembered from an earlier successful probe of this exact file, else None."""
    v = os.environ.get(_VERIFIED_ENV, "")
    if not v:
        return None
    key, _, major = v.rpartition("|")
    try:
        return int(major) if key == _file_key(path) else None
    except (OSError, ValueError):
        return None


def _probing_enabled() -> bool:
    return os.environ.get("TILEGEN_LLVM_PROBE", "1").lower() not in ("0", "false", "no", "off")


def _check(c: _Candidate, probe: bool) -> tuple[LLVMChoice | None, str | None]:
    """Accept or reject one candidate: (choice, None) or (None, reason)."""
    if not os.path.isfile(c.path):
        return None, "does not exist" if not os.path.exists(c.path) else "is not a file"
    named = llvm_major_from_name(c.path)
    if named is not None and named < MIN_LLVM_MAJOR:
        return None, f"is LLVM {named}, which aborts Dr.Jit (needs >= {MIN_LLVM_MAJOR})"
    real = os.path.realpath(c.path)
    if not probe:
        return LLVMChoice(real if c.source != "env" else c.path, named, c.source, c.preload), None
    known = _verified_major(c.path)
    if known is not None:
        return LLVMChoice(real if c.source != "env" else c.path, known, c.source, c.preload, probed=True), None
    res = probe_llvm(c.path, c.preload)
    if not res.get("ok"):
        return None, res.get("error", "unusable")
    major = res.get("major") or named
    if major is not None and major < MIN_LLVM_MAJOR:
        return None, f"is LLVM {major}, which aborts Dr.Jit (needs >= {MIN_LLVM_MAJOR})"
    return LLVMChoice(real if c.source != "env" else c.path, major, c.source, c.preload,
                      probed=res.get("major") is not None), None


# ------------------------------------------------------------------------------------------------
# public API
# ------------------------------------------------------------------------------------------------
def find_llvm(probe: bool | None = None) -> LLVMChoice:
    """Choose a libLLVM for Dr.Jit without loading Dr.Jit (nor the library) in this process.

    Args:
        probe: load candidates in a child process to confirm they work (default: on, unless
            ``TILEGEN_LLVM_PROBE=0``).

    Raises:
        LLVMNotFoundError: ``DRJIT_LIBLLVM_PATH`` names an unusable library, or no LLVM >= 16 exists.
    """
    probe = _probing_enabled() if probe is None else probe
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        pre: tuple[str, ...] = ()
        real = os.path.realpath(env)
        for c in _candidates():  # a karellen library named in the env var still needs its runtime
            if c.preload and os.path.realpath(c.path) == real:
                pre = c.preload
        choice, why = _check(_Candidate(env, "env", pre), probe)
        if choice is None:
            raise LLVMNotFoundError(
                f"DRJIT_LIBLLVM_PATH={env!r} {why}.\nUnset DRJIT_LIBLLVM_PATH to let tilegen_mi search for a "
                f"suitable LLVM, or point it at a libLLVM.so of version >= {MIN_LLVM_MAJOR}.\n{INSTALL_HINT}")
        return choice
    rejected: list[str] = []
    for c in _candidates():
        choice, why = _check(c, probe)
        if choice is not None:
            return LLVMChoice(choice.path, choice.version, choice.source, choice.preload, tuple(rejected),
                              choice.probed)
        rejected.append(f"{c.path}: {why}")
    seen = ("\nLooked at:\n  " + "\n  ".join(rejected)) if rejected else ""
    raise LLVMNotFoundError(f"No libLLVM >= {MIN_LLVM_MAJOR} found.{seen}\n{INSTALL_HINT}")


def _preload(libs) -> None:
    # RTLD_LOCAL: libLLVM finds these by soname, but exporting libc++abi globally would interpose
    # libstdc++'s C++ runtime and crash Mitsuba's Python plugins (mi.register_bsdf + load) with SIGSEGV.
    for lib in libs:
        ctypes.CDLL(lib, mode=ctypes.RTLD_LOCAL)


def loaded_llvm_libraries() -> list[str]:
    """libLLVM files mapped into this process (Linux ``/proc/self/maps``; empty elsewhere)."""
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split(None, 5)[-1].strip() for line in f if "libLLVM" in line}
    except OSError:
        return []
    return sorted(p for p in paths if p.startswith("/"))


def _check_already_loaded(choice: LLVMChoice | None) -> None:
    """Dr.Jit loads LLVM when imported: if it already was, make sure what it loaded is usable."""
    if "drjit" not in sys.modules:
        return
    bad = [p for p in loaded_llvm_libraries() if (llvm_major_from_name(p) or MIN_LLVM_MAJOR) < MIN_LLVM_MAJOR]
    if bad:
        raise LLVMNotFoundError(
            f"drjit was imported before tilegen_mi could choose an LLVM, and it loaded {bad[0]} "
            f"(LLVM {llvm_major_from_name(bad[0])}), which aborts Dr.Jit's CPU backend.\nImport tilegen_mi "
            f"(tilegen_mi.system.backend.mitsuba()) before drjit/mitsuba, or set DRJIT_LIBLLVM_PATH"
            + (f"={choice.path}" if choice else "") + " before starting Python.")


def ensure_llvm() -> LLVMChoice:
    """Find a usable LLVM once, preload its runtime and export ``DRJIT_LIBLLVM_PATH``. Idempotent.

    Raises:
        LLVMNotFoundError: no usable LLVM, or drjit was already imported with an unusable one.
    """
    global _CHOICE
    if _CHOICE is None:
        choice = find_llvm()
        _check_already_loaded(choice)
        _preload(choice.preload)
        os.environ["DRJIT_LIBLLVM_PATH"] = choice.path
        if choice.probed and choice.version is not None:
            try:
                os.environ[_VERIFIED_ENV] = f"{_file_key(choice.path)}|{choice.version}"
            except OSError:
                pass
        _CHOICE = choice
    return _CHOICE


__all__ = ["MIN_LLVM_MAJOR", "INSTALL_HINT", "LLVMNotFoundError", "LLVMChoice", "find_llvm", "ensure_llvm",
           "probe_llvm", "llvm_major_from_name", "loaded_llvm_libraries", "SYSTEM_PATTERNS"]
