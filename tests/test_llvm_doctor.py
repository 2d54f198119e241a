"""LLVM discovery (with fake folders, independent of what is installed) and ``tilegen doctor``."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tilegen_mi.system import llvm
from tilegen_mi import doctor

ROOT = Path(__file__).resolve().parents[1]


def _system_library():
    """Path of a real shared library that is not LLVM (libm/libz as mapped into this process)."""
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                p = line.split()[-1]
                if p.startswith("/") and ("/libm.so" in p or "/libz.so" in p) and os.path.isfile(p):
                    return p
    except OSError:
        pass
    return None


def _touch(p: Path, text: str = "fake library") -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


@pytest.fixture
def fake(tmp_path, monkeypatch):
    """No karellen wheel, an empty sys.prefix, and system folders under tmp_path; probing fakes LLVMGetVersion."""
    saved_env = dict(os.environ)  # ensure_llvm() exports variables: restore all of them afterwards
    for var in ("DRJIT_LIBLLVM_PATH", "CONDA_PREFIX", "LD_LIBRARY_PATH", "TILEGEN_LLVM_VERIFIED", "TILEGEN_LLVM_PROBE"):
        os.environ.pop(var, None)
    monkeypatch.setattr(llvm, "_karellen_dirs", lambda: [])
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    sysroot = tmp_path / "sys"
    monkeypatch.setattr(llvm, "SYSTEM_PATTERNS", [str(sysroot / "usr/lib/llvm-*/lib/libLLVM*.so*"),
                                                   str(sysroot / "usr/lib/x86_64-linux-gnu/libLLVM*.so*")])
    probed = []

    def fake_probe(path, preload=(), timeout=60.0):
        probed.append(path)
        major = llvm.llvm_major_from_name(path)
        if major is None or major >= 16:
            return {"ok": True, "major": major or 18, "version": f"{major or 18}.0.0"}
        return {"ok": False, "major": None, "error": "is an LLVM older than 16 (no LLVMGetVersion)"}

    monkeypatch.setattr(llvm, "probe_llvm", fake_probe)
    monkeypatch.setattr(llvm, "_CHOICE", None)  # forget the cached choice; restored afterwards
    yield sysroot, probed
    os.environ.clear()
    os.environ.update(saved_env)


@pytest.mark.parametrize("path,major", [
    ("/usr/lib/llvm-14/lib/libLLVM.so", 14),
    ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", 15),
    ("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1", 14),
    ("/venv/lib/libLLVM.so.23.1", 23),
    ("/usr/lib64/llvm17/lib/libLLVM.so", 17),
    ("/opt/homebrew/Cellar/llvm/19.1.7/lib/libLLVM.dylib", 19),
    ("/opt/custom/libLLVM.so", None),
])
def test_major_from_name(path, major):
    assert llvm.llvm_major_from_name(path) == major


def test_system_llvm_used_when_wheel_absent_and_14_rejected(fake):
    sysroot, _ = fake
    _touch(sysroot / "usr/lib/llvm-14/lib/libLLVM-14.so")
    _touch(sysroot / "usr/lib/x86_64-linux-gnu/libLLVM-15.so.1")
    good = _touch(sysroot / "usr/lib/llvm-17/lib/libLLVM-17.so")
    c = llvm.find_llvm()
    assert c.path == str(good) and c.version == 17 and c.source == "system"
    # newest first: 17 is accepted before 15/14 are even looked at
    _touch(sysroot / "usr/lib/llvm-19/lib/libLLVM-19.so")
    assert llvm.find_llvm().version == 19


def test_only_old_llvm_gives_install_hint(fake):
    sysroot, _ = fake
    _touch(sysroot / "usr/lib/llvm-14/lib/libLLVM-14.so")
    _touch(sysroot / "usr/lib/x86_64-linux-gnu/libLLVM-15.so")
    with pytest.raises(llvm.LLVMNotFoundError) as e:
        llvm.find_llvm()
    msg = str(e.value)
    assert "pip install karellen-llvm-core" in msg and "DRJIT_LIBLLVM_PATH" in msg
    assert "llvm-14" in msg and "LLVM 14" in msg and "LLVM 15" in msg


def test_nothing_found_gives_install_hint(fake):
    with pytest.raises(llvm.LLVMNotFoundError, match="pip install karellen-llvm-core"):
        llvm.find_llvm()


def test_wheel_preferred_and_runtime_preloaded(fake, tmp_path, monkeypatch):
    sysroot, _ = fake
    _touch(sysroot / "usr/lib/llvm-19/lib/libLLVM-19.so")
    wheel = tmp_path / "wheel" / "lib"
    lib = _touch(wheel / "libLLVM.so.21.1")
    os.symlink(lib.name, wheel / "libLLVM.so")
    cxx = _touch(wheel / "x86_64-unknown-linux-gnu" / "libc++.so.1")
    monkeypatch.setattr(llvm, "_karellen_dirs", lambda: [wheel])
    c = llvm.find_llvm()
    assert c.source == "karellen-llvm-core" and c.version == 21 and c.path == str(lib)
    assert str(cxx) in c.preload


def test_python_prefix_library_found(fake):
    _touch(Path(sys.prefix) / "lib" / "libLLVM-18.so")
    c = llvm.find_llvm()
    assert c.source == "prefix" and c.version == 18


def test_env_override_checked_not_silently_replaced(fake, tmp_path, monkeypatch):
    sysroot, _ = fake
    _touch(sysroot / "usr/lib/llvm-19/lib/libLLVM-19.so")  # would be found, but the user chose otherwise
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing" / "libLLVM.so"))
    with pytest.raises(llvm.LLVMNotFoundError, match="DRJIT_LIBLLVM_PATH=.*does not exist"):
        llvm.find_llvm()
    old = _touch(tmp_path / "llvm-14" / "lib" / "libLLVM-14.so")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(old))
    with pytest.raises(llvm.LLVMNotFoundError, match="LLVM 14, which aborts Dr.Jit"):
        llvm.find_llvm()
    mine = _touch(tmp_path / "custom" / "libLLVM.so")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(mine))
    c = llvm.find_llvm()
    assert c.source == "env" and c.path == str(mine) and c.version == 18  # version from the (fake) probe


def test_verified_probe_is_remembered(fake, monkeypatch):
    sysroot, probed = fake
    lib = _touch(sysroot / "usr/lib/llvm-18/lib/libLLVM-18.so")
    monkeypatch.setattr(llvm, "_preload", lambda libs: None)
    c = llvm.ensure_llvm()
    assert os.environ["DRJIT_LIBLLVM_PATH"] == c.path == str(lib) and probed == [str(lib)]
    monkeypatch.setattr(llvm, "_CHOICE", None)
    llvm.ensure_llvm()  # a child process inherits the verification: no second probe
    assert probed == [str(lib)]


def test_already_imported_drjit_with_old_llvm_is_an_error(fake, monkeypatch):
    sysroot, _ = fake
    _touch(sysroot / "usr/lib/llvm-18/lib/libLLVM-18.so")
    monkeypatch.setitem(sys.modules, "drjit", object())
    monkeypatch.setattr(llvm, "loaded_llvm_libraries", lambda: ["/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"])
    with pytest.raises(llvm.LLVMNotFoundError, match="imported before tilegen_mi"):
        llvm.ensure_llvm()


def test_real_probe_rejects_system_llvm14():
    p = Path("/usr/lib/llvm-14/lib/libLLVM.so")
    if not p.exists():
        pytest.skip("no system LLVM 14 here")
    r = llvm.probe_llvm(str(p))
    assert not r["ok"] and "older than 16" in r["error"]


# ------------------------------------------------------------------------------------------------
# doctor
# ------------------------------------------------------------------------------------------------
def _run(args, env_extra=None, drop=()):
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "tilegen_mi.doctor", *args], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=300, stdin=subprocess.DEVNULL)


def test_doctor_json_healthy():
    r = _run(["--json"])
    rep = json.loads(r.stdout)
    assert r.returncode == (0 if rep["ok"] else 1)
    assert rep["ok"], [c for c in rep["checks"] if c["level"] == "error"]
    for k in ("python", "torch", "mitsuba", "drjit", "numpy", "OpenEXR", "pillow"):
        assert rep["versions"][k], k
    assert rep["llvm"]["ok"] and rep["llvm"]["version"] >= 16
    assert rep["variant"] in ("llvm_ad_rgb", "cuda_ad_rgb")
    assert rep["drjit"]["kernel_ok"] and rep["drjit"]["render_ok"] and rep["drjit"]["thread_count"] >= 1
    assert rep["cache"]["path"] and isinstance(rep["cache"]["writable"], bool)
    assert isinstance(rep["weights"]["found"], dict) and isinstance(rep["scenes"]["files"], list)


def test_doctor_llvm14_is_a_clear_error_not_a_crash(tmp_path):
    real = Path("/usr/lib/llvm-14/lib/libLLVM.so")
    path = real if real.exists() else _touch(tmp_path / "llvm-14/lib/libLLVM-14.so")
    r = _run(["--json"], {"DRJIT_LIBLLVM_PATH": str(path), "TILEGEN_VARIANT": "llvm_ad_rgb"},
             drop=("TILEGEN_LLVM_VERIFIED",))
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    rep = json.loads(r.stdout)
    assert not rep["ok"] and not rep["llvm"]["ok"]
    assert "DRJIT_LIBLLVM_PATH" in rep["llvm"]["error"] and "LLVM 14" in rep["llvm"]["error"]
    assert "skipped" in rep["drjit"]
    fixes = " ".join(c.get("fix", "") for c in rep["problems"])
    assert "karellen-llvm-core" in fixes


@pytest.mark.parametrize("kind", ["missing", "garbage", "not-llvm"])
def test_bogus_env_llvm_rejected_by_real_probe(tmp_path, monkeypatch, kind):
    """The same checks doctor and backend run, in-process (the probe itself runs in a child)."""
    if kind == "missing":
        path, want = tmp_path / "nowhere" / "libLLVM.so", "does not exist"
    elif kind == "garbage":
        path, want = _touch(tmp_path / "libLLVM-19.so", "garbage"), "cannot be loaded"
    else:
        path, want = _system_library(), "not a libLLVM"
        if not path:
            pytest.skip("no shared C library path found")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(path))
    monkeypatch.delenv("TILEGEN_LLVM_VERIFIED", raising=False)
    with pytest.raises(llvm.LLVMNotFoundError, match=want) as e:
        llvm.find_llvm(probe=True)
    assert "DRJIT_LIBLLVM_PATH" in str(e.value) and "karellen-llvm-core" in str(e.value)


def test_backend_with_garbage_llvm_raises_instead_of_dying(tmp_path, monkeypatch):
    """Without the check, Dr.Jit dies with SIGFPE on such a library; here the error comes before any import."""
    from tilegen_mi.system import backend

    lib = _touch(tmp_path / "libLLVM-19.so", "garbage")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(lib))
    monkeypatch.delenv("TILEGEN_LLVM_VERIFIED", raising=False)
    monkeypatch.setattr(llvm, "_CHOICE", None)
    monkeypatch.setattr(backend, "_MI", None)
    with pytest.raises(llvm.LLVMNotFoundError, match="cannot be loaded"):
        backend.mitsuba("llvm_ad_rgb")


def test_doctor_reports_a_crashing_child():
    res = doctor.run_kernel(timeout=60, code="import os; os.abort()")
    assert not res["ok"] and "SIGABRT" in res["error"]
    res = doctor.run_kernel(timeout=60, code="raise SystemExit('boom')")
    assert not res["ok"] and "boom" in res["error"]


def test_doctor_text_report_without_kernel(capsys):
    rc = doctor.main(["--no-kernel"])
    out = capsys.readouterr().out
    assert "LLVM:" in out and "variant:" in out and "cache:" in out and "weights:" in out
    assert (rc == 0) == ("all good" in out) and (rc == 1) == ("FAIL" in out)
