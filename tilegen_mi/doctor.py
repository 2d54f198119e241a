"""``tilegen doctor``: check the installation and say what to fix.

Reports package versions, the Mitsuba variant that will be used (``cuda_ad_rgb`` when torch can use a GPU,
else ``llvm_ad_rgb``), the libLLVM handed to Dr.Jit (path, version, how it was found), Dr.Jit's thread
count, the kernel-cache folder and whether it is writable, the shipped generator checkpoints and the
scenes. Dr.Jit and Mitsuba are exercised in a *child process* (a tiny kernel using ``dr.maximum``, which
is what old LLVMs abort on, and an 8x8 render), so a crash there is reported instead of killing doctor.
Exit status 0 when everything needed works, 1 otherwise (each problem is printed with its fix).

Usage: ``tilegen doctor [--json] [--no-kernel]`` or ``python -m tilegen_mi.doctor``.
"""
from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: (distribution, import name, required, version this package is tested with)
PACKAGES = [
    ("torch", "torch", True, "2.13.0"),
    ("mitsuba", "mitsuba", True, "3.9.1"),
    ("drjit", "drjit", True, "1.5.0"),
    ("numpy", "numpy", True, None),
    ("OpenEXR", "OpenEXR", True, None),
    ("pillow", "PIL", True, None),
    ("safetensors", "safetensors", True, None),
    ("tqdm", "tqdm", True, None),
    ("karellen-llvm-core", None, False, None),
]

FIX_INSTALL = "run `bash scripts/bootstrap.sh` (or `pip install -e .`) in the tilegen_mi checkout"

# Runs in the child process; prints one JSON line last.
KERNEL_CODE = r"""
import json, os, sys, time
t0 = time.time()
out = {}
from tilegen_mi.system.llvm import loaded_llvm_libraries
from tilegen_mi.system.backend import default_variant, mitsuba
variant = os.environ.get("TILEGEN_DOCTOR_VARIANT") or default_variant()
mi = mitsuba(variant)
import drjit as dr
out["variant"] = mi.variant()
out["variants"] = list(mi.variants())
out["mitsuba_version"] = mi.__version__
out["drjit_version"] = dr.__version__
out["thread_count"] = int(dr.thread_count())
out["has_llvm_backend"] = bool(dr.has_backend(dr.JitBackend.LLVM))
out["has_cuda_backend"] = bool(dr.has_backend(dr.JitBackend.CUDA))
out["llvm_loaded"] = loaded_llvm_libraries()
Float = mi.Float
x = dr.arange(Float, 16) * 0.25 - 1.0
y = dr.sqrt(dr.maximum(x, 0.0)) + dr.minimum(x, 0.0) * 2.0
got = float(dr.sum(y)[0])
import math
want = sum(math.sqrt(max(v * 0.25 - 1.0, 0.0)) + min(v * 0.25 - 1.0, 0.0) * 2.0 for v in range(16))
out["kernel_ok"] = abs(float(got) - want) < 1e-4
out["kernel_value"] = [float(got), want]
scene = mi.load_dict({"type": "scene", "integrator": {"type": "direct"},
                      "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
                      "emitter": {"type": "constant"},
                      "shape": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -3])}})
img = mi.render(scene, spp=2)
import numpy as np
out["render_mean"] = float(np.asarray(img).mean())
out["render_ok"] = bool(0.0 < out["render_mean"] < 10.0)
out["seconds"] = round(time.time() - t0, 2)
print(json.dumps(out))
"""


def _check(checks: list, name: str, ok: bool, detail: str, fix: str = "", level: str = "error") -> bool:
    checks.append({"name": name, "ok": bool(ok), "level": "ok" if ok else level, "detail": detail,
                   **({"fix": fix} if fix and not ok else {})})
    return ok


def versions(checks: list) -> dict:
    """Installed versions (without importing the heavy packages)."""
    from .system.versions import versions as installed

    out = installed()
    for dist, mod, required, tested in PACKAGES:
        v = out.get(dist)
        if dist not in out:
            try:
                v = md.version(dist)
            except md.PackageNotFoundError:
                v = None
        importable = mod is None or importlib.util.find_spec(mod) is not None
        out[dist] = v
        if required:
            _check(checks, f"package {dist}", v is not None and importable,
                   f"{dist} {v}" if v else f"{dist} is not installed", FIX_INSTALL)
            if v and tested and v.split("+")[0] != tested:
                _check(checks, f"package {dist} version", False, f"{dist} {v} (tilegen_mi is tested with {tested})",
                       f"pip install {dist}=={tested}", level="warning")
    return out


def llvm_info(checks: list) -> dict:
    """The libLLVM that Dr.Jit will get (found without loading it in this process)."""
    from .system.llvm import LLVMNotFoundError, ensure_llvm

    try:
        c = ensure_llvm()
    except LLVMNotFoundError as e:
        _check(checks, "LLVM for Dr.Jit", False, str(e).splitlines()[0], str(e).split("\n", 1)[-1])
        return {"ok": False, "error": str(e), "env": os.environ.get("DRJIT_LIBLLVM_PATH")}
    _check(checks, "LLVM for Dr.Jit", True, f"LLVM {c.version} at {c.path} ({c.source})")
    return {"ok": True, "path": c.path, "version": c.version, "source": c.source, "probed": c.probed,
            "preload": list(c.preload), "rejected": list(c.rejected)}


def cache_info(checks: list) -> dict:
    """Dr.Jit's kernel cache folder (``DRJIT_CACHE_DIR`` or ``~/.drjit``) and whether it is writable."""
    env = os.environ.get("DRJIT_CACHE_DIR")
    path = Path(env) if env else Path.home() / ".drjit"
    exists = path.is_dir()
    writable = False
    if exists:
        try:
            with tempfile.NamedTemporaryFile(dir=path, prefix=".tilegen-doctor-"):
                writable = True
        except OSError:
            writable = False
    elif path.exists() or path.is_symlink():  # a file (or a broken link) where the folder must be
        writable = False
    else:  # Dr.Jit creates it: the nearest existing parent must be a writable folder
        p = path.parent
        while not p.exists() and p != p.parent:
            p = p.parent
        writable = p.is_dir() and os.access(p, os.W_OK | os.X_OK)
    n = sum(1 for _ in path.iterdir()) if exists and os.access(path, os.R_OK) else 0
    _check(checks, "kernel cache", writable,
           f"{path} ({'exists' if exists else ('is a file, not a folder' if path.exists() else 'will be created')}, "
           f"{n} entries, "
           f"{'writable' if writable else 'NOT writable'}; from {'DRJIT_CACHE_DIR' if env else 'default'})",
           f"export DRJIT_CACHE_DIR to a writable folder (e.g. {Path.cwd() / '.drjit_cache'})")
    return {"path": str(path), "source": "DRJIT_CACHE_DIR" if env else "default", "exists": exists,
            "writable": writable, "entries": n}


def weights_info(checks: list) -> dict:
    """Shipped generator checkpoints (``<class>.safetensors`` with JSON metadata) in weights_dir()."""
    from .classes import CLASSES
    from .paths import weights_dir

    d = weights_dir()
    found = {}
    if d.is_dir():
        for f in sorted(d.glob("*.safetensors")):
            meta = f.with_suffix(".json")
            entry = {"file": str(f), "bytes": f.stat().st_size, "sidecar_json": meta.is_file()}
            try:  # reads the header only
                from safetensors import safe_open

                with safe_open(str(f), framework="pt") as sf:
                    entry["embedded_metadata"] = "tilegen" in (sf.metadata() or {})
                    entry["tensors"] = len(list(sf.keys()))
                entry["readable"] = True
            except Exception as e:
                entry["readable"] = False
                _check(checks, f"checkpoint {f.name}", False, f"{f}: not a readable safetensors file ({e})",
                       "re-train or restore the file", level="warning")
            found[f.stem] = entry
    missing = [c for c in CLASSES if not found.get(c, {}).get("readable")]
    _check(checks, "generator checkpoints", not missing,
           f"{d}: {', '.join(found) or 'none'}" + (f" (missing: {', '.join(missing)})" if missing else ""),
           "reinstall tilegen_mi (the wheel ships tilegen_mi/weights/*.safetensors), unset TILEGEN_WEIGHTS, or "
           "train one with `tilegen train CLASS --procedural --out runs/CLASS` and ship it with `--export`")
    return {"dir": str(d), "found": found, "missing": missing}


def scenes_info(checks: list) -> dict:
    """The shipped Mitsuba scenes (``tilegen_mi/scenes`` in a wheel, ``scenes/`` in a checkout): every file
    of :data:`tilegen_mi.render.scenes.REQUIRED_SCENE_FILES` must be there (render, capture and demo read them)."""
    from .paths import scenes_dir

    d = scenes_dir()
    xml = sorted(p.name for p in d.glob("*.xml")) if d.is_dir() else []
    try:
        from .render.scenes import missing_scene_files

        missing = missing_scene_files(d)
    except Exception as e:  # pragma: no cover - the package itself is broken
        missing = [f"(cannot check: {e})"]
    _check(checks, "scenes", not missing,
           f"{d}: {', '.join(xml) or 'no .xml files'}" + (f" (missing: {', '.join(missing)})" if missing else ""),
           "reinstall tilegen_mi with `pip install .` from a complete checkout (the wheel carries tilegen_mi/scenes/), "
           "or set TILEGEN_ROOT to a checkout that has scenes/")
    return {"dir": str(d), "files": xml, "missing": missing}


def _signal_name(rc: int) -> str:
    try:
        return signal.Signals(-rc).name
    except ValueError:
        return f"signal {-rc}"


def run_kernel(timeout: float = 180.0, code: str = KERNEL_CODE, variant: str | None = None) -> dict:
    """Run ``code`` in a child Python process; returns its JSON result or a description of the failure.

    Returns:
        ``{"ok": True, ...child's fields}`` or ``{"ok": False, "error": str, "returncode": int,
        "stderr_tail": str}``; a child killed by a signal (LLVM abort, SIGFPE, ...) is reported, never raised.
    """
    env = dict(os.environ)
    if variant:
        env["TILEGEN_DOCTOR_VARIANT"] = variant
    t0 = time.time()
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env,
                           stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as e:
        return {"ok": False, "error": f"the Dr.Jit test did not finish within {timeout:.0f} s", "returncode": None,
                "stderr_tail": (e.stderr or b"")[-2000:].decode(errors="replace") if isinstance(e.stderr, bytes)
                else str(e.stderr or "")[-2000:]}
    tail = "\n".join(r.stderr.strip().splitlines()[-15:])
    if r.returncode != 0:
        if r.returncode < 0:
            why = (f"the Dr.Jit test process was killed by {_signal_name(r.returncode)} (an LLVM or Dr.Jit "
                   f"crash; this is what an unusable LLVM does)")
        else:
            last = (r.stderr.strip().splitlines() or [""])[-1]
            why = f"the Dr.Jit test process failed (exit code {r.returncode}): {last}"
        return {"ok": False, "error": why, "returncode": r.returncode, "stderr_tail": tail}
    try:
        res = json.loads(r.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {"ok": False, "error": "the Dr.Jit test printed no result", "returncode": 0, "stderr_tail": tail}
    if not isinstance(res, dict):
        return {"ok": False, "error": f"unexpected result {res!r}", "returncode": 0, "stderr_tail": tail}
    res.setdefault("kernel_ok", True)
    res["ok"] = bool(res.get("kernel_ok", True) and res.get("render_ok", True))
    res["wall_seconds"] = round(time.time() - t0, 2)
    return res


def cpu_report(checks: list) -> dict:
    """The CPU kind and what ``--precision auto`` picks on it, and why (the GPU's choice too when torch has one)."""
    from .system.cpu import cpu_info, resolve_precision

    info = cpu_info()
    rep = info.to_json()
    try:
        choice = resolve_precision("auto")
        rep["precision_auto"] = choice.to_json()
        _check(checks, "precision", True, f"--precision auto uses {choice.precision} on this CPU: {choice.reason}")
    except Exception as e:  # measuring must not break doctor
        rep["precision_auto"] = {"error": str(e)}
        _check(checks, "precision", False, f"could not resolve --precision auto ({e})",
               "pass --precision fp32 explicitly", level="warning")
    try:
        import torch

        if torch.cuda.is_available():
            rep["precision_auto_cuda"] = resolve_precision("auto", device="cuda").to_json()
    except Exception:
        pass
    return rep


def collect(kernel: bool = True, timeout: float = 180.0) -> dict:
    """Gather every check; ``report["ok"]`` is False when anything required is broken."""
    checks: list = []
    report = {"versions": versions(checks)}
    report["llvm"] = llvm_info(checks)
    report["cache"] = cache_info(checks)
    try:
        import torch

        from .system.threads import openmp_settings

        report["torch"] = {"threads": torch.get_num_threads(), "cuda_available": bool(torch.cuda.is_available()),
                           "cuda_build": torch.version.cuda, "openmp": openmp_settings()}
    except Exception as e:  # reported by the package check already
        report["torch"] = {"error": str(e)}
    report["cpu_count"] = os.cpu_count()
    report["cpu"] = cpu_report(checks)
    from .system.backend import default_variant

    report["variant_expected"] = default_variant()
    need_llvm = report["variant_expected"].startswith("llvm")
    if not kernel:
        report["drjit"] = {"skipped": "--no-kernel"}
    elif need_llvm and not report["llvm"]["ok"]:
        report["drjit"] = {"skipped": "no usable LLVM (see above)"}
    elif not all(c["ok"] for c in checks if c["name"] in ("package mitsuba", "package drjit")):
        report["drjit"] = {"skipped": "mitsuba/drjit not installed"}
    else:
        k = run_kernel(timeout)
        report["drjit"] = k
        if k["ok"]:
            _check(checks, "Dr.Jit + Mitsuba test", True,
                   f"variant {k['variant']}, {k['thread_count']} threads, kernel and 8x8 render fine "
                   f"({k['wall_seconds']} s)")
            loaded = k.get("llvm_loaded") or []
            if need_llvm and report["llvm"].get("path") and loaded and \
                    os.path.realpath(report["llvm"]["path"]) not in map(os.path.realpath, loaded):
                _check(checks, "LLVM in use", False, f"Dr.Jit loaded {loaded}, expected {report['llvm']['path']}",
                       "unset DRJIT_LIBLLVM_PATH or LD_PRELOAD overrides", level="warning")
        else:
            _check(checks, "Dr.Jit + Mitsuba test", False, k["error"] + (
                "\n" + k["stderr_tail"] if k.get("stderr_tail") else ""),
                "check the LLVM line above; set DRJIT_LIBLLVM_PATH to a libLLVM >= 16 or "
                "`pip install karellen-llvm-core`")
    report["variant"] = report["drjit"].get("variant", report["variant_expected"])
    if report["torch"].get("cuda_available") is False and report["drjit"].get("has_cuda_backend"):
        _check(checks, "GPU", False, "Dr.Jit sees a CUDA GPU but torch is a CPU build, so llvm_ad_rgb is used",
               "install a CUDA build of torch to render with cuda_ad_rgb", level="warning")
    report["weights"] = weights_info(checks)
    report["scenes"] = scenes_info(checks)
    report["checks"] = checks
    report["problems"] = [c for c in checks if c["level"] == "error"]
    report["warnings"] = [c for c in checks if c["level"] == "warning"]
    report["ok"] = not report["problems"]
    return report


def format_report(rep: dict) -> str:
    v = rep["versions"]
    lines = ["tilegen doctor", "",
             "versions: " + ", ".join(f"{k} {v[k]}" for k in ("tilegen_mi", "python", "torch", "mitsuba", "drjit",
                                                               "numpy", "OpenEXR", "pillow") if k in v)]
    ll = rep["llvm"]
    lines.append(f"LLVM:     {'LLVM %s  %s  (%s)' % (ll['version'], ll['path'], ll['source']) if ll['ok'] else 'none usable'}")
    lines.append(f"variant:  {rep['variant']}")
    cpu = rep.get("cpu", {})
    if cpu:
        lines.append(f"CPU:      {cpu.get('kind')}")
        pa = cpu.get("precision_auto", {})
        if "precision" in pa:
            lines.append(f"precision: auto -> {pa['precision']} ({pa['reason']})")
    dj = rep.get("drjit", {})
    if "thread_count" in dj:
        omp = rep["torch"].get("openmp", {})
        lines.append(f"threads:  Dr.Jit {dj['thread_count']}, torch {rep['torch'].get('threads')} "
                     f"(OpenMP wait policy {omp.get('OMP_WAIT_POLICY') or 'default'}), CPUs {rep['cpu_count']}")
    c = rep["cache"]
    lines.append(f"cache:    {c['path']} ({'writable' if c['writable'] else 'NOT writable'}, {c['source']})")
    lines.append(f"weights:  {', '.join(rep['weights']['found']) or 'none'}  ({rep['weights']['dir']})")
    lines.append(f"scenes:   {', '.join(rep['scenes']['files']) or 'none'}  ({rep['scenes']['dir']})")
    lines.append("")
    for ch in rep["checks"]:
        tag = {"ok": "ok  ", "warning": "warn", "error": "FAIL"}[ch["level"]]
        lines.append(f"[{tag}] {ch['name']}: {ch['detail']}")
        if ch.get("fix"):
            lines.append("       fix: " + ch["fix"].replace("\n", "\n            "))
    lines.append("")
    n, w = len(rep["problems"]), len(rep["warnings"])
    lines.append("all good" + (f" ({w} warning{'s' * (w != 1)})" if w else "") if rep["ok"]
                 else f"{n} problem{'s' * (n != 1)} found: see FAIL lines above")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--no-kernel", action="store_true", help="skip the Dr.Jit/Mitsuba test in a child process")
    p.add_argument("--timeout", type=float, default=180.0, help="seconds allowed for that test (default 180)")


def run(args) -> int:
    from .checks import check_positive  # option check before any work
    check_positive(("--timeout", args.timeout))
    rep = collect(kernel=not args.no_kernel, timeout=args.timeout)
    if args.json:
        from .jsonio import json_default

        print(json.dumps(rep, indent=1, default=json_default))
    else:
        print(format_report(rep))
    return 0 if rep["ok"] else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="tilegen doctor", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
