"""``tilegen batch`` on the local process pool and on a real local Ray instance (started by the test with 2
CPUs, shut down after; skipped when Ray is not installed): 5 tiny photos, one corrupt -> 4 captures and 1
recorded failure; a re-run skips the 4; a killed worker's capture is retried and complete, no partial folder;
batch captures equal single ``tilegen capture`` runs; Ctrl-C stops cleanly; bad input is one line."""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from tilegen_mi.cli import main
from tilegen_mi.capture.target import highlight_leakage, leakage_amplitude
from tilegen_mi.maps import save_image
from tilegen_mi.maps.io import load_material

SIZE = 32
ROOT = Path(__file__).resolve().parents[1]
TEMP_LEFTOVER = (".tmp", ".old", ".lock")


def make_collection(d: Path, generator: Path, n_good: int = 4, corrupt: bool = True) -> Path:
    """The tiny stone generator and a folder of ``n_good`` 32 px photos (+ one corrupt photo) in ``d``."""
    import shutil

    shutil.copy(generator, d / "stone_tiny.safetensors")
    g = torch.Generator().manual_seed(1)
    (d / "photos").mkdir()
    for k in range(n_good):
        save_image(d / "photos" / f"p{k}.png", (0.3 + 0.4 * torch.rand(1, 3, SIZE, SIZE, generator=g)).clamp(0, 1))
    if corrupt:
        (d / "photos" / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n but not really a PNG")
    return d


def batch_args(d: Path, inp, out: Path, *more) -> list:
    return ["batch", str(inp), "--out", str(out), "--size", str(SIZE), "--steps", "2", "--renderer", "builtin",
            "--no-tiled", "--embed-steps", "1", "--generator", str(d / "stone_tiny.safetensors"), "--threads", "1",
            *more]


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def leftovers(out: Path) -> list:
    return [str(p) for p in out.rglob(".*") if p.name.endswith(TEMP_LEFTOVER)]


def check_first_run(out: Path, err: str) -> dict:
    """4 complete captures and one failure recorded with its one line."""
    s = summary(out)
    assert s["counts"]["done"] == 4 and s["counts"]["failed"] == 1, s["counts"]
    items = {it["name"]: it for it in s["items"]}
    bad = items["bad"]
    assert bad["status"] == "failed" and "bad.png" in bad["error"] and "\n" not in bad["error"]
    assert "Traceback" not in err and "bad failed" in err
    for k in range(4):
        rec = json.loads((out / f"p{k}" / "run.json").read_text())
        assert rec["batch"]["fingerprint"] == items[f"p{k}"]["fingerprint"]
        assert rec["options"]["threads"] == 1 and rec["generator"]["sha256"] == s["generators"]["stone"]["sha256"]
        assert (out / f"p{k}" / "material" / "maps.exr").is_file()
        assert items[f"p{k}"]["style_distance"] > 0 and items[f"p{k}"]["report"] == f"p{k}/report.html"
        # the leakage numbers are those of the saved albedo, in the summary as in run.json
        albedo = load_material(out / f"p{k}" / "material").albedo[..., :SIZE, :SIZE]
        assert rec["batch"]["leakage_amplitude"] == pytest.approx(leakage_amplitude(albedo), abs=2e-4)
        assert rec["batch"]["leakage"] == pytest.approx(highlight_leakage(albedo), abs=2e-4)
        assert items[f"p{k}"]["leakage_amplitude"] == rec["batch"]["leakage_amplitude"]
    page = (out / "index.html").read_text()
    assert "<th class=\"s\" data-num=\"1\">leakage amplitude</th>" in page
    assert "p0/report.html" in page and "p0/render.png" in page and "p0/target.png" in page
    assert (out / "contact.png").is_file() and not leftovers(out)
    # every worker loaded the generator once, however many captures it ran
    loads = s["generator_loads"]
    assert len(loads) == len({w["worker"] for w in loads}) <= s["workers"]
    return s


def check_rerun(out: Path, before: dict) -> None:
    s = summary(out)
    assert s["counts"]["skipped"] == 4 and s["counts"]["done"] == 0 and s["counts"]["failed"] == 1, s["counts"]
    for k in range(4):  # not rewritten
        assert (out / f"p{k}" / "run.json").stat().st_mtime_ns == before[f"p{k}"]


def mtimes(out: Path) -> dict:
    return {f"p{k}": (out / f"p{k}" / "run.json").stat().st_mtime_ns for k in range(4)}


def assert_same_capture(a: Path, b: Path) -> None:
    from tilegen_mi.maps import load_material

    ma, mb = load_material(a / "material"), load_material(b / "material")
    for k in ("albedo", "height", "roughness"):
        torch.testing.assert_close(getattr(ma, k), getattr(mb, k), atol=1e-6, rtol=0)
    assert ma.height_scale == pytest.approx(mb.height_scale, abs=1e-6)


def single_capture(d: Path, photo: Path, out: Path) -> Path:
    args = ["capture", str(photo), "--class", "stone", "--size", str(SIZE), "--steps", "2", "--renderer", "builtin",
            "--no-tiled", "--embed-steps", "1", "--generator", str(d / "stone_tiny.safetensors"), "--threads", "1",
            "--out", str(out)]
    assert main(args) == 0
    return out


def run_in_thread(argv) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def target():
        try:
            box["rc"] = main(argv)
        except BaseException as e:  # surfaced by the test
            box["error"] = e
    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t, box


def kill_when_running(out: Path, name: str, timeout: float = 120.0) -> int:
    """SIGKILL the worker process holding capture ``name`` as soon as summary.json shows it running."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            it = next(i for i in summary(out)["items"] if i["name"] == name)
        except (OSError, ValueError, StopIteration):
            it = {}
        if it.get("status") == "running" and it.get("worker"):
            pid = int(it["worker"].rsplit(":", 1)[1])
            os.kill(pid, signal.SIGKILL)
            return pid
        time.sleep(0.02)
    raise AssertionError(f"{name} never ran")


def kill_manifest(d: Path) -> Path:
    """Two photos; the victim runs long enough (40 steps) to be killed during its capture."""
    m = d / "kill.csv"
    m.write_text("photo,class,steps\nphotos/p0.png,stone,40\nphotos/p1.png,stone,\n")
    return m


def check_retried(out: Path, err: str) -> None:
    s = summary(out)
    items = {it["name"]: it for it in s["items"]}
    assert items["photos/p0"]["status"] == "done" and items["photos/p0"]["attempts"] == 2, items["photos/p0"]
    assert items["photos/p1"]["status"] == "done"
    assert "retrying (attempt 2 of 3)" in err
    rec = json.loads((out / "photos" / "p0" / "run.json").read_text())
    assert rec["options"]["steps"] == 40 and (out / "photos" / "p0" / "report.html").is_file()
    assert not leftovers(out), leftovers(out)


# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def coll(tmp_path_factory, tiny_stone_generator):
    return make_collection(tmp_path_factory.mktemp("batch"), tiny_stone_generator)


@pytest.fixture(scope="module")
def first_run(coll):
    out = coll / "out_local"
    from io import StringIO
    from contextlib import redirect_stderr

    buf = StringIO()
    with redirect_stderr(buf):
        rc = main(batch_args(coll, coll / "photos", out, "--class", "stone", "--workers", "2"))
    return out, rc, buf.getvalue()


def test_local_batch_four_captures_one_failure(first_run):
    out, rc, err = first_run
    assert rc == 1, err  # some captures failed
    s = check_first_run(out, err)
    assert s["backend"] == "local" and s["workers"] == 2 and s["state"] == "finished"
    assert "5/5 done (1 failed)" in err


def test_local_rerun_skips_the_done_captures(coll, first_run, capsys):
    out = first_run[0]
    before = mtimes(out)
    assert main(batch_args(coll, coll / "photos", out, "--class", "stone", "--workers", "2")) == 1
    check_rerun(out, before)
    assert "1 to run, 4 done before (skipped)" in capsys.readouterr().err


def test_fingerprint_holds_inputs_options_threads_and_generator(coll, first_run, tmp_path):
    """Planning only (nothing is captured): what changes the fingerprint makes the capture run again."""
    from tilegen_mi.batch.cli import plan_batch
    from tilegen_mi.cli import build_parser

    out = first_run[0]

    def pending(*more, inp=None):
        args = build_parser().parse_args(batch_args(coll, inp or coll / "photos", out, "--class", "stone", *more))
        batch, _ = plan_batch(args)
        return sorted(batch.tasks)

    assert pending() == ["bad"]
    assert pending("--steps", "3") == ["bad", "p0", "p1", "p2", "p3"]
    assert pending("--threads", "2", "--workers", "1") == ["bad", "p0", "p1", "p2", "p3"]
    assert pending("--precision", "bf16") == ["bad", "p0", "p1", "p2", "p3"]
    moved = tmp_path / "moved"  # the same bytes elsewhere: still done; one photo changed: that one runs
    moved.mkdir()
    for k in range(4):
        (moved / f"p{k}.png").write_bytes((coll / "photos" / f"p{k}.png").read_bytes())
    save_image(moved / "p3.png", torch.full((1, 3, SIZE, SIZE), 0.5))
    assert pending(inp=moved) == ["p3"]
    other = tmp_path / "g.safetensors"
    data = bytearray((coll / "stone_tiny.safetensors").read_bytes())
    other.write_bytes(bytes(data) + b" ")  # another file (the safetensors header allows trailing bytes)
    args = [a if a != str(coll / "stone_tiny.safetensors") else str(other) for a in batch_args(coll, moved, out)]
    batch, _ = plan_batch(build_parser().parse_args(args + ["--class", "stone"]))
    assert sorted(batch.tasks) == ["p0", "p1", "p2", "p3"]


def test_batch_capture_equals_a_single_capture(coll, first_run, tmp_path):
    out = first_run[0]
    for k in (0, 2):
        assert_same_capture(out / f"p{k}", single_capture(coll, coll / "photos" / f"p{k}.png", tmp_path / f"s{k}"))


def test_killed_worker_capture_is_retried(coll, tmp_path, capsys):
    out = tmp_path / "out"
    t, box = run_in_thread(batch_args(coll, kill_manifest(coll), out, "--workers", "1"))
    pid = kill_when_running(out, "photos/p0")
    t.join(180)
    assert not t.is_alive() and "error" not in box, box
    assert box["rc"] == 0
    check_retried(out, capsys.readouterr().err)
    assert summary(out)["items"][0]["worker"] != f"{os.uname().nodename}:{pid}"


def test_ctrl_c_stops_cleanly_and_keeps_finished_captures(coll, tmp_path):
    m = tmp_path / "m.csv"
    m.write_text("photo,class,steps\n" + "".join(f"{coll / 'photos' / f'p{k}.png'},stone,40\n" for k in range(3)))
    out = tmp_path / "out"
    env = dict(os.environ, DRJIT_CACHE_DIR=os.environ.get("DRJIT_CACHE_DIR", str(ROOT / ".drjit_cache")))
    proc = subprocess.Popen([sys.executable, "-m", "tilegen_mi", *batch_args(coll, m, out, "--workers", "1")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True,
                            # a shell's background job ignores SIGINT, and children inherit that: Ctrl-C here
                            # is the terminal's, so the command gets the default disposition
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            try:
                s = summary(out)
            except (OSError, ValueError):
                s = {"items": []}
            st = [it["status"] for it in s["items"]]
            if st.count("done") >= 1 and "running" in st:
                break
            time.sleep(0.05)
        workers = [int(it["worker"].rsplit(":", 1)[1]) for it in s["items"] if it.get("worker")]
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground process group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    s = summary(out)
    assert s["state"] == "interrupted"
    done = [it["name"] for it in s["items"] if it["status"] == "done"]
    assert done and all((out / n / "report.html").is_file() for n in done)
    for it in s["items"]:
        if it["status"] != "done":  # never partial: absent, or complete when the swap was just done
            assert it["status"] in ("interrupted", "pending"), it
            assert not (out / it["name"]).exists() or (out / it["name"] / "report.html").is_file()
    assert not leftovers(out), leftovers(out)
    time.sleep(0.5)
    for pid in workers:
        assert not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text().split(")")[1][:3]


def test_mitsuba_in_the_loop_tiled_preview_and_export_in_a_worker(coll, tmp_path):
    """The default renderer and the tiled preview in a worker process with one thread (with Dr.Jit's pool
    set to one thread, Mitsuba's scene loading deadlocked there), an export, the contact sheet's 3 columns."""
    from tilegen_mi.maps import load_image

    inp = tmp_path / "in"
    inp.mkdir()
    (inp / "p0.png").write_bytes((coll / "photos" / "p0.png").read_bytes())
    out = tmp_path / "out"
    args = [a for a in batch_args(coll, inp, out, "--class", "stone", "--export", "mitsuba") if a != "--no-tiled"]
    args[args.index("builtin")] = "mitsuba"
    t, box = run_in_thread(args)
    t.join(300)
    assert not t.is_alive() and box.get("rc") == 0, box
    it = summary(out)["items"][0]
    assert it["files"]["tiled"] == "tiled_2x2.png" and (out / "p0" / "export" / "material.xml").is_file()
    assert 'src="p0/tiled_2x2.png"' in (out / "index.html").read_text()
    assert load_image(out / "contact.png", crop="none").shape[-2:] == (96 + 4, 3 * (96 + 4))


# ------------------------------------------------------------------------------------------------
def test_folder_layout_and_manifests(tmp_path):
    from tilegen_mi.batch.plan import find_items

    d = tmp_path / "in"
    for p in ("a.png", "a.pattern.png", "tile/b.jpg", "tile/patterns/b.png", "stone/c.png", "patterns/x.png",
              "stone/cap/00.png", "stone/cap/parameters.json"):
        (d / p).parent.mkdir(parents=True, exist_ok=True)
        (d / p).write_bytes(b"x")
    items = {it.name: it for it in find_items(d, "leather")}
    assert sorted(items) == ["a", "stone/c", "stone/cap", "tile/b"]
    assert items["a"].cls == "leather" and items["a"].pattern == str(d / "a.pattern.png")
    assert items["tile/b"].cls == "tile" and items["tile/b"].pattern == str(d / "tile" / "patterns" / "b.png")
    assert items["stone/cap"].photos == [str(d / "stone" / "cap")] and items["stone/c"].pattern is None
    csv = tmp_path / "m.csv"
    csv.write_text("photo,class,pattern,steps,shift\nin/a.png,tile,in/patterns/x.png,100,false\nin/stone/c.png,stone,,,\n")
    a, c = find_items(csv)
    assert (a.name, a.cls, a.pattern, a.options) == ("in/a", "tile", str(d / "patterns" / "x.png"),
                                                      {"steps": 100, "shift": False})
    assert c.options == {} and c.cls == "stone"
    jl = tmp_path / "m.jsonl"
    jl.write_text('{"photo": "in/a.png", "class": "metal", "name": "A", "options": {"lr": 0.01}}\n\n'
                  '{"photo": "in/stone/cap", "class": "stone", "leave_out": 0, "size": 64}\n')
    a, cap = find_items(jl)
    assert (a.name, a.options, cap.name, cap.leave_out, cap.options) == ("A", {"lr": 0.01}, "in/stone/cap", 0,
                                                                         {"size": 64})


def test_scheduler_gives_up_after_retries(tmp_path):
    """A capture whose worker dies every time fails after 1 + --retries attempts; the others finish."""
    from tilegen_mi.batch.run import Batch, run_batch

    class Pool:
        kind, slots = "fake", [0]

        def __init__(self):
            self.task = None

        def idle(self):
            return [0] if self.task is None else []

        def submit(self, i, task):
            self.task = task

        def worker(self, i):
            return {"worker": "here:1"}

        def wait(self, timeout):
            t, self.task = self.task, None
            if t["name"] == "doomed":
                return [("died", 0, "killed by signal 9 (SIGKILL)")]
            return [("result", 0, {"name": t["name"], "status": "failed", "error": "x: bad; fix it", "seconds": 0})]

        def close(self, kill=False):
            pass

    items = [{"name": n, "status": "pending", "attempts": 0} for n in ("doomed", "fine")]
    s = {"items": items, "generator_loads": [], "threads": 1}
    notes = []
    run_batch(Batch(tmp_path, s, {"doomed": {"name": "doomed"}, "fine": {"name": "fine"}}, retries=1,
                    notice=notes.append), Pool)
    assert items[0]["status"] == "failed" and items[0]["attempts"] == 2 and "died 2 times" in items[0]["error"]
    assert items[1]["status"] == "failed" and items[1]["error"] == "x: bad; fix it"
    assert any("retrying (attempt 2 of 2)" in n for n in notes)


@pytest.mark.parametrize("case", ["workers-0", "too-many", "retries", "missing", "stray-folder", "empty",
                                  "manifest-key", "manifest-value", "manifest-class", "ray-address", "no-ray",
                                  "no-class", "out-is-file", "export"])
def test_bad_input_is_one_line(coll, tmp_path, capsys, monkeypatch, case):
    inp, more, out = coll / "photos", ["--class", "stone"], tmp_path / "o"
    if case == "workers-0":
        more += ["--workers", "0"]
    elif case == "too-many":
        more += ["--workers", "4096", "--threads", "4096"]
    elif case == "retries":
        more += ["--retries", "-1"]
    elif case == "missing":
        inp = tmp_path / "nowhere"
    elif case == "stray-folder":
        inp = tmp_path / "in"
        (inp / "thumbs").mkdir(parents=True)
    elif case == "empty":
        inp = tmp_path / "in"
        inp.mkdir()
    elif case.startswith("manifest"):
        inp, more = tmp_path / "m.csv", []
        row = {"manifest-key": "photo,class,colour\na.png,stone,red",
               "manifest-value": "photo,class,steps\na.png,stone,many",
               "manifest-class": "photo,class\na.png,wood"}[case]
        inp.write_text(row + "\n")
    elif case == "ray-address":
        more += ["--ray", str(coll)]
    elif case == "no-ray":
        monkeypatch.setitem(sys.modules, "ray", None)
        more += ["--ray"]
    elif case == "no-class":
        more = []
    elif case == "export":
        more += ["--export", "fbx"]
    else:
        out.write_text("keep")
    assert main(batch_args(coll, inp, out, *more)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith("tilegen batch: error:"), err
    if case == "no-ray":
        assert "pip install 'tilegen_mi[ray]'" in err
    assert case != "out-is-file" or out.read_text() == "keep"


# ------------------------------------------------------------------------------------------------
# Ray: a real local instance on this machine, 2 CPUs, a small object store
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("this process is already connected to a Ray instance")
    ctx = ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2 ** 20,
                   _node_ip_address="127.0.0.1", log_to_driver=False, logging_level=logging.WARNING)
    try:
        yield ctx.address_info["gcs_address"]
    finally:
        ray.shutdown()


def test_ray_batch_failure_rerun_and_same_captures(coll, ray_cluster, tmp_path):
    out = coll / "out_ray"
    from contextlib import redirect_stderr
    from io import StringIO

    buf = StringIO()
    with redirect_stderr(buf):
        rc = main(batch_args(coll, coll / "photos", out, "--class", "stone", "--ray", ray_cluster))
    assert rc == 1, buf.getvalue()
    s = check_first_run(out, buf.getvalue())
    assert s["backend"] == "ray" and s["workers"] == 2
    assert any(":" in w["worker"] for w in s["generator_loads"])
    before = mtimes(out)
    assert main(batch_args(coll, coll / "photos", out, "--class", "stone", "--ray", ray_cluster)) == 1
    check_rerun(out, before)
    assert_same_capture(out / "p1", single_capture(coll, coll / "photos" / "p1.png", tmp_path / "s1"))


def test_ray_killed_worker_capture_is_retried(coll, ray_cluster, tmp_path):
    """The driver joins the running instance by its address (another process, as on a cluster)."""
    out = tmp_path / "out"
    env = dict(os.environ, DRJIT_CACHE_DIR=os.environ.get("DRJIT_CACHE_DIR", str(ROOT / ".drjit_cache")))
    proc = subprocess.Popen([sys.executable, "-m", "tilegen_mi",
                             *batch_args(coll, kill_manifest(coll), out, "--workers", "1", "--ray", ray_cluster)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        kill_when_running(out, "photos/p0")
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    check_retried(out, err)
