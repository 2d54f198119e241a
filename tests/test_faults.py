"""Faults: kill -9 during capture, training and dataset writing, concurrent writers of one folder, a diverging
training run, an unwritable --out. Nothing is half-written, nothing is lost beyond one checkpoint interval."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
TINY_TRAIN = ["--res", "16", "--batch", "2", "--cache-size", "4", "--channel-base", "64", "--channel-max", "16",
              "--log-every", "1", "--threads", "1"]
LEFTOVER = (".tmp", ".old", ".lock")


def _env(**kw):
    return dict(os.environ, PYTHONPATH=str(ROOT), **kw)


def _tilegen(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "tilegen_mi", *map(str, args)], env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for(cond, timeout: float, proc=None) -> None:
    t0 = time.time()
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        if time.time() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.05)


def _kill9(proc) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


def _leftovers(folder: Path) -> list[str]:
    return [str(p) for p in folder.rglob(".*") if p.name.endswith(LEFTOVER)]


def _photo(path: Path, n: int = 64) -> Path:
    from tilegen_mi.maps import save_image

    rng = np.random.default_rng(0)
    save_image(path, rng.uniform(0.2, 0.8, (n, n, 3)).astype(np.float32))
    return path


# ------------------------------------------------------------------------------------------------
# atomic folder writes
# ------------------------------------------------------------------------------------------------
def _material(value: float, n: int = 8):
    from tilegen_mi.maps import Material

    full = lambda c: torch.full((1, c, n, n), value)  # noqa: E731
    return Material(albedo=full(3), height=full(1), roughness=full(1), height_scale=1.0 + value,
                    material_class="stone")


def _check_one_copy(folder: Path) -> None:
    """Every file of one save_material call: the JSON and the maps come from the same writer."""
    from tilegen_mi.maps import load_material

    info = json.loads((folder / "material.json").read_text())
    m = load_material(folder, prefer="png")
    assert abs(float(m.roughness.mean()) - (info["height_scale"] - 1.0)) < 1 / 255 + 1e-6


def test_concurrent_writers_threads_never_lose_the_folder(tmp_path):
    from tilegen_mi.maps import save_material

    out = tmp_path / "mat"
    save_material(_material(0.0), out, exr=False)
    (out / "notes.txt").write_text("mine\n")
    stop, seen, errors = threading.Event(), [0], []

    def writer(k):
        try:
            for i in range(6):
                save_material(_material((k * 6 + i) / 40), out, exr=False)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    def reader():
        while not stop.is_set():
            if not (out / "material.json").is_file() or not (out / "notes.txt").is_file():
                errors.append(AssertionError("folder missing or incomplete during a write"))
            seen[0] += 1

    ts = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    r = threading.Thread(target=reader)
    r.start()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    stop.set()
    r.join()
    assert not errors, errors[:3]
    assert seen[0] > 10
    _check_one_copy(out)
    assert (out / "notes.txt").read_text() == "mine\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mat"]


WRITER = r"""
import sys, torch
from tilegen_mi.maps import Material, save_material
k, n = int(sys.argv[1]), int(sys.argv[2])
for i in range(n):
    v = (k * n + i) / (8 * n)
    f = lambda c: torch.full((1, c, 8, 8), v)
    save_material(Material(albedo=f(3), height=f(1), roughness=f(1), height_scale=1.0 + v, material_class="stone"),
                  sys.argv[3], exr=False)
"""


@pytest.mark.slow
def test_concurrent_writer_processes_stress(tmp_path):
    """N processes save into one material folder at once; a reader never finds it missing or incomplete, and
    the result is one complete copy with the user's file kept."""
    from tilegen_mi.maps import save_material

    out = tmp_path / "mat"
    save_material(_material(0.0), out, exr=False)
    (out / "notes.txt").write_text("mine\n")
    n_proc, n_writes = 6, 15
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(k), str(n_writes), str(out)], env=_env(),
                              stderr=subprocess.PIPE, text=True) for k in range(n_proc)]
    checks, missing = 0, 0
    while any(p.poll() is None for p in procs):
        ok = all((out / f).is_file() for f in ("material.json", "albedo.png", "height.png", "roughness.png",
                                               "notes.txt"))
        missing += not ok
        checks += 1
    for p in procs:
        assert p.returncode == 0, p.stderr.read()
    assert missing == 0 and checks > 100
    _check_one_copy(out)
    assert (out / "notes.txt").read_text() == "mine\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mat"]
    print(json.dumps({"writers": n_proc, "writes": n_proc * n_writes, "reader_checks": checks, "missing": missing}))


def test_stale_temp_of_a_killed_writer_is_cleaned(tmp_path):
    from tilegen_mi.atomic import STALE_SECONDS, atomic_path
    from tilegen_mi.jsonio import write_json

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".out.{dead.pid}-abc123.tmp"
    (stale / "out").mkdir(parents=True)
    live = tmp_path / f".out.{os.getpid()}-xyz789.tmp"
    live.mkdir()
    young = tmp_path / f".data.json.{dead.pid}-qqq.tmp"
    young.mkdir()
    old_t = time.time() - STALE_SECONDS - 1
    os.utime(stale, (old_t, old_t))
    with atomic_path(tmp_path / "out") as t:
        t.mkdir()
    assert not stale.exists() and live.exists()  # a live writer's temp folder is never touched
    write_json(tmp_path / "data.json", {})
    assert young.exists()  # too young: it may belong to a writer in another PID namespace
    live.rmdir()


def test_previous_copy_of_a_writer_killed_mid_swap_is_restored(tmp_path):
    from tilegen_mi.atomic import STALE_SECONDS, atomic_path

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    old = tmp_path / f".out.{dead.pid}-abc123.old"
    (old / "out").mkdir(parents=True)
    (old / "out" / "keep.txt").write_text("previous")
    t = time.time() - STALE_SECONDS - 1
    os.utime(old, (t, t))
    with atomic_path(tmp_path / "other") as p:
        p.write_text("x")
    with atomic_path(tmp_path / "out", owned=()) as p:  # the target is missing: the old copy comes back first
        p.mkdir()
        (p / "new.txt").write_text("new")
    assert (tmp_path / "out" / "keep.txt").read_text() == "previous" and (tmp_path / "out" / "new.txt").is_file()


# ------------------------------------------------------------------------------------------------
# kill -9
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_kill9_during_dataset_writing_keeps_a_valid_manifest(tmp_path):
    from tilegen_mi.data import FolderDataset

    out = tmp_path / "ds"
    p = _tilegen("dataset", "stone", "--count", "400", "--res", "32", "--no-sheet", "--out", out)
    man = out / "manifest.json"
    _wait_for(lambda: man.is_file() and json.loads(man.read_text())["count"] >= 32, 120, p)
    _kill9(p)
    m = json.loads(man.read_text())
    assert not m["complete"] and m["count"] >= 32
    ds = FolderDataset(out)
    assert all(torch.isfinite(ds[i]["maps"]).all() for i in range(len(ds)))  # every listed sample is whole
    written = sorted(q.name for q in out.glob("*.npz"))
    assert len(written) - m["count"] <= 16  # at most one manifest interval (16 samples) not listed
    time.sleep(5.2)
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", "dataset", "stone", "--count", str(m["count"] + 4),
                        "--res", "32", "--no-sheet", "--resume", "--out", str(out)], env=_env(), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(man.read_text())["complete"]
    assert not _leftovers(out), _leftovers(out)


@pytest.mark.slow
def test_kill9_during_training_loses_at_most_one_interval(tmp_path):
    """--minutes 0.5 with the default --snap-min 5: checkpoints every 7.5 s (a quarter of the run)."""
    from tilegen_mi.nets.checkpoint import load_tensors
    from tilegen_mi.training.state import non_finite

    out = tmp_path / "run"
    p = _tilegen("train", "stone", "--procedural", "--minutes", "0.5", *TINY_TRAIN, "--out", out)
    ck = out / "checkpoint.safetensors"
    _wait_for(ck.is_file, 120, p)
    first = ck.stat().st_mtime
    _wait_for(lambda: ck.stat().st_mtime > first, 60, p)  # a second periodic checkpoint
    time.sleep(3.0)
    _kill9(p)
    killed = time.time()
    t, meta = load_tensors(ck)
    assert not non_finite(t) and meta["iteration"] > 0
    assert killed - ck.stat().st_mtime < 7.5 + 2.0  # lost at most one interval
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", "train", "stone", "--resume", "--kimg",
                        str((meta["nimg"] + 4) / 1000), "--out", str(out)], env=_env(), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert load_tensors(ck)[1]["iteration"] > meta["iteration"]


@pytest.mark.slow
def test_kill9_during_capture_keeps_the_previous_output(tmp_path):
    photo = _photo(tmp_path / "photo.png")
    out = tmp_path / "cap"
    base = ["capture", photo, "--class", "stone", "--method", "pixel", "--renderer", "builtin", "--size", "32",
            "--no-tiled", "--out", out]
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", *map(str, base), "--steps", "2"], env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (out / "my_notes.txt").write_text("keep me\n")
    before = {q.name: q.read_bytes() for q in out.iterdir() if q.is_file()}
    for delay in (0.5, 2.0, 4.0):
        p = _tilegen(*base, "--steps", "100000")
        time.sleep(delay)
        _kill9(p)
        assert {q.name: q.read_bytes() for q in out.iterdir() if q.is_file()} == before
        assert json.loads((out / "run.json").read_text())["files"]
    time.sleep(5.2)
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", *map(str, base), "--steps", "2", "--seed", "3"],
                       env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (out / "my_notes.txt").read_text() == "keep me\n"  # the user's file survives a re-capture
    assert not _leftovers(tmp_path), _leftovers(tmp_path)


# ------------------------------------------------------------------------------------------------
# a diverging run, an unwritable --out
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_diverging_training_cli_keeps_the_good_checkpoint(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", "train", "stone", "--procedural", "--kimg", "0.004",
                        *TINY_TRAIN, "--out", str(out)], env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    before = (out / "checkpoint.safetensors").read_bytes()
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", "train", "stone", "--resume", "--kimg", "1", "--lr",
                        "1e30", "--out", str(out)], env=_env(), capture_output=True, text=True, timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "note:" not in ln]
    assert r.returncode == 2 and len(lines) == 1 and "non-finite" in lines[0] and "--lr" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert (out / "checkpoint.safetensors").read_bytes() == before


def test_unwritable_out_fails_before_any_work(tmp_path):
    """capture with --out under /proc (unwritable even for root) or a file in the way: exit 2 at once."""
    photo = _photo(tmp_path / "photo.png")
    (tmp_path / "in_the_way").write_text("x")
    for out in ("/proc/tilegen_out",):  # a file in the way: tests/test_bad_input.py
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "tilegen_mi", "capture", str(photo), "--class", "stone",
                            "--steps", "500", "--out", str(out)], env=_env(), capture_output=True, text=True,
                           timeout=120)
        dt = time.perf_counter() - t0
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--out" in r.stderr, r.stderr
        assert dt < 30, dt  # the start-up (imports) only: the 500 steps would take minutes


def test_output_folder_checks(tmp_path, monkeypatch):
    from tilegen_mi.errors import OutputError
    from tilegen_mi.output import OutputFolder, check_output_file

    assert OutputFolder(tmp_path / "new" / "deeper", "capture").check().path == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # nothing created
    (tmp_path / "f").write_text("x")
    (tmp_path / "prev").mkdir()
    (tmp_path / "prev" / "run.json").write_text("{}")
    (tmp_path / "prev" / "x.png").write_text("x")
    OutputFolder(tmp_path / "prev", "capture").check()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.png").write_text("x")
    (tmp_path / "dotted").mkdir()
    (tmp_path / "dotted" / ".DS_Store").write_text("x")
    OutputFolder(tmp_path / "dotted", "capture").check()  # hidden files only: as good as empty
    OutputFolder(tmp_path / "other", "export").check()  # an export goes into any folder
    for path, kind, needle in [(tmp_path / "f", "capture", "a file is in the way"),
                               (tmp_path / "f" / "sub", "capture", "is a file"),
                               (tmp_path / "other", "capture", "not a previous capture output"),
                               (tmp_path / "other", "run", "not a previous training run"),
                               ("/proc/tilegen_out", "generate", "cannot write")]:
        with pytest.raises(OutputError, match=needle):
            OutputFolder(path, kind).check()
    monkeypatch.setenv("TILEGEN_MIN_FREE_MB", "1e12")
    with pytest.raises(OutputError, match="MB free"):
        OutputFolder(tmp_path / "ok", "edit").check()
    with pytest.raises(OutputError, match="MB free"):
        check_output_file(tmp_path / "new" / "r.png")
    monkeypatch.delenv("TILEGEN_MIN_FREE_MB")
    with pytest.raises(OutputError, match="is a folder"):
        check_output_file(tmp_path / "prev")
    check_output_file(tmp_path / "new" / "r.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dotted", "f", "other", "prev"]


def test_snapshot_interval_is_a_quarter_of_a_short_run():
    from tilegen_mi.training import TrainingOptions
    from tilegen_mi.training.loop import snap_seconds

    assert snap_seconds(TrainingOptions(snap_min=5.0, minutes=2.0)) == 30.0
    assert snap_seconds(TrainingOptions(snap_min=5.0, minutes=60.0)) == 300.0
    assert snap_seconds(TrainingOptions(snap_min=5.0)) == 300.0


def test_output_folder_through_a_link_writes_where_it_points(tmp_path):
    """A --out that is a link to a folder is written in place (with a notice); the link stays a link."""
    from tilegen_mi.output import OutputFolder

    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "mine.txt").write_text("keep")
    os.symlink(tmp_path / "real", tmp_path / "link")
    with pytest.warns(UserWarning, match="is a link"):
        out = OutputFolder(tmp_path / "link", "export").check()
    with out.write() as t:
        (t / "doc.xml").write_text("<x/>")
    assert os.path.islink(tmp_path / "link")
    assert sorted(os.listdir(tmp_path / "real")) == ["doc.xml", "mine.txt"]


def test_exr_write_failure_is_an_output_error(tmp_path, monkeypatch):
    """OpenEXR reports a full disk as a C++ RuntimeError: it reaches the user as one OutputError line."""
    import numpy as np
    import OpenEXR

    from tilegen_mi.errors import OutputError
    from tilegen_mi.maps.exr import write_exr

    class Full:
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def write(self, path):
            raise RuntimeError("Cannot write image file: No space left on device")
    monkeypatch.setattr(OpenEXR, "File", Full)
    with pytest.raises(OutputError, match="No space left on device"):
        write_exr(tmp_path / "x.exr", {"R": np.zeros((4, 4), np.float32)})
    assert list(tmp_path.iterdir()) == []
