"""One capture pipeline, one output owner: single- and multi-photo capture, the demo and every other command
write through :class:`tilegen_mi.output.OutputFolder`, check everything before work and resolve models one way.
Each test here failed on the code before the pipeline existed."""
import json
import math
import os
from pathlib import Path

import pytest
import torch

from tilegen_mi.cli import main
from tilegen_mi.maps import save_image

SIZE = 32


@pytest.fixture(scope="module")
def files(tmp_path_factory, tiny_stone_generator):
    """Two photos, a tiny stone generator file, a material folder."""
    import shutil

    d = tmp_path_factory.mktemp("pipe")
    shutil.copy(tiny_stone_generator, d / "stone_tiny.safetensors")
    g = torch.Generator().manual_seed(1)
    for k in range(2):
        save_image(d / f"{k}.png", (0.4 + 0.2 * torch.rand(1, 3, SIZE, SIZE, generator=g)).clamp(0, 1))
    return d


def _capture_args(files, out, *more):
    return ["capture", str(files / "0.png"), "--class", "stone", "--size", str(SIZE), "--steps", "2",
            "--renderer", "builtin", "--no-tiled", "--embed-steps", "1", "--generator",
            str(files / "stone_tiny.safetensors"), "--out", str(out), *more]


def test_pixel_capture_over_a_gan_capture_leaves_no_stale_latent(files, tmp_path, capsys):
    """A per-pixel capture written where a GAN capture was must remove the GAN latent: `tilegen edit` on the
    folder would otherwise regenerate the *old* material."""
    out = tmp_path / "cap"
    assert main(_capture_args(files, out)) == 0, capsys.readouterr().err
    assert (out / "latent.safetensors").is_file() and (out / "latent.json").is_file()
    (out / "my_notes.txt").write_text("mine")
    assert main(_capture_args(files, out, "--method", "pixel")) == 0, capsys.readouterr().err
    assert not (out / "latent.safetensors").exists() and not (out / "latent.json").exists()
    assert (out / "my_notes.txt").read_text() == "mine"  # the user's own file is kept
    capsys.readouterr()
    assert main(["edit", str(out), "--out", str(tmp_path / "ed"), "--no-tiled"]) == 2
    err = capsys.readouterr().err
    assert "latent" in err and err.count("\n") == 1


def test_multi_photo_capture_exports(files, tmp_path, capsys):
    out = tmp_path / "multi"
    args = _capture_args(files, out, "--export", "mitsuba")
    args.insert(2, str(files / "1.png"))
    assert main(args) == 0, capsys.readouterr().err
    rec = json.loads((out / "run.json").read_text())
    assert (out / "export" / "material.xml").is_file(), sorted(p.name for p in out.iterdir())
    assert rec["export"]["mitsuba"] == "export/material.xml" and len(rec["inputs"]["photos"]) == 2
    assert (out / "views.png").is_file()


@pytest.mark.parametrize("problem", ["out-is-file", "export-unknown", "free-space", "scene-missing"])
def test_multi_photo_capture_checks_everything_before_work(files, tmp_path, capsys, monkeypatch, problem):
    """Every check of the one-photo capture also guards a multi-photo capture, before any optimisation."""
    import tilegen_mi.capture.loop as loop

    def never(*a, **k):
        raise AssertionError("the optimisation started before the checks")
    monkeypatch.setattr(loop, "capture", never)
    out = tmp_path / "o"
    args = _capture_args(files, out)
    args.insert(2, str(files / "1.png"))
    if problem == "out-is-file":
        out.write_text("keep")
    elif problem == "export-unknown":
        args += ["--export", "fbx"]
    elif problem == "free-space":
        monkeypatch.setenv("TILEGEN_MIN_FREE_MB", "1e12")
    else:
        args += ["--scene", str(tmp_path / "none0.xml"), "--scene", str(tmp_path / "none1.xml")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert problem != "out-is-file" or out.read_text() == "keep"


def test_a_size_the_model_cannot_draw_is_rounded_alike_by_capture_and_generate(files, tmp_path, capsys):
    """The tiny stone model draws multiples of 32 px: ``--size 48`` becomes 64 with the same notice in both
    commands (and ``edit``, tested with its captures), and the capture really runs at 64."""
    from tilegen_mi.maps import load_material

    args = _capture_args(files, tmp_path / "cap")
    args[args.index("--size") + 1] = "48"
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "--size 48 rounded to 64" in err
    assert load_material(tmp_path / "cap" / "material").size == (64, 64)
    assert json.loads((tmp_path / "cap" / "run.json").read_text())["capture_size"] == 64
    assert main(["generate", str(files / "stone_tiny.safetensors"), "--seeds", "0", "--size", "48", "--no-tiled",
                 "--out", str(tmp_path / "gen")]) == 0
    assert "--size 48 rounded to 64" in capsys.readouterr().err
    assert load_material(next(p for p in (tmp_path / "gen").iterdir() if p.is_dir())).size == (64, 64)


def test_memory_check_counts_every_photo():
    from tilegen_mi.capture.pipeline import capture_memory_bytes, check_capture_memory
    from tilegen_mi.errors import InputError

    assert capture_memory_bytes(256, 1, 3) > capture_memory_bytes(256, 1, 1)
    need1 = capture_memory_bytes(256, 1, 1)
    check_capture_memory(256, 1, 1, available=need1)
    with pytest.raises(InputError, match="with 8 photos"):
        check_capture_memory(256, 1, 8, available=need1)


def test_a_folder_named_like_a_class_is_never_the_model(files, tmp_path, monkeypatch, capsys):
    """`./stone` in the working directory is not the shipped stone model, for every way a model is found."""
    from tilegen_mi.nets import load_generator, load_model
    from tilegen_mi.paths import weights_dir

    (tmp_path / "stone").mkdir()
    (tmp_path / "stone" / "G_ema.safetensors").write_bytes(b"not a model")
    monkeypatch.chdir(tmp_path)
    for G, meta in (load_generator("stone"), load_model("stone")):
        assert Path(meta["path"]).parent == weights_dir()
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "stone.safetensors").write_bytes((files / "stone_tiny.safetensors").read_bytes())
    G, _ = load_model("stone", str(tmp_path / "models"))  # a folder of per-class models
    assert G.source["path"] == str(tmp_path / "models" / "stone.safetensors") and G.source["name"] == "stone"
    from tilegen_mi.errors import InputError

    with pytest.raises(InputError, match="not a readable safetensors"):
        load_generator("./stone")  # asked for as a path: the folder is used (and its file is no model)
    # the multi-photo capture and the demo resolve the same way: run one multi-photo capture in this folder
    out = tmp_path / "m"
    args = ["capture", str(files / "0.png"), str(files / "1.png"), "--class", "stone", "--size", "128",
            "--steps", "1", "--renderer", "builtin", "--no-tiled", "--embed-steps", "1", "--out", str(out)]
    assert main(args) == 0, capsys.readouterr().err
    rec = json.loads((out / "run.json").read_text())
    assert Path(rec["generator"]["path"]).parent == weights_dir()


COMMANDS = {
    "capture": lambda f, o: _capture_args(f, o),
    "batch": lambda f, o: ["batch", str(f), "--class", "stone", "--out", str(o)],
    "demo": lambda f, o: ["demo", "--steps", "1", "--size", "32", "--renderer", "builtin", "--out", str(o)],
    "generate": lambda f, o: ["generate", str(f / "stone_tiny.safetensors"), "--seeds", "0", "--no-tiled",
                              "--out", str(o)],
    "export": lambda f, o: ["export", str(f / "mat"), "--format", "mitsuba", "--out", str(o)],
    "dataset": lambda f, o: ["dataset", "stone", "--count", "1", "--res", "16", "--out", str(o)],
    "train": lambda f, o: ["train", "stone", "--procedural", "--res", "16", "--kimg", "0.001", "--out", str(o)],
    "render": lambda f, o: ["render", str(f / "mat"), "--res", "16", "--spp", "1", "--out", str(o) + ".png"],
    "validate": lambda f, o: ["validate", str(f / "mat"), str(f / "0.png"), "--renderer", "builtin",
                              "--out", str(o)],
    "edit": lambda f, o: ["edit", str(f / "cap"), "--no-tiled", "--out", str(o)],
}


@pytest.fixture(scope="module")
def with_material(files):
    """A material folder and a GAN capture folder in ``files``."""
    from tilegen_mi.data import sample_material
    from tilegen_mi.maps import save_material

    if not (files / "mat").is_dir():
        save_material(sample_material("stone", 0, 32)[0], files / "mat")
    if not (files / "cap").is_dir():
        assert main(_capture_args(files, files / "cap")) == 0
    return files


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_free_space_setting_is_honoured_by_every_command(with_material, tmp_path, capsys, monkeypatch, command):
    out = tmp_path / "o"
    capsys.readouterr()
    monkeypatch.setenv("TILEGEN_MIN_FREE_MB", "1e12")
    assert main(COMMANDS[command](with_material, out)) == 2
    err = capsys.readouterr().err
    assert "MB free" in err and "TILEGEN_MIN_FREE_MB" in err and err.count("\n") == 1, err
    assert not out.exists() and not Path(str(out) + ".png").exists()
    for bad in ("abc", "nan", "-5"):
        monkeypatch.setenv("TILEGEN_MIN_FREE_MB", bad)
        assert main(COMMANDS[command](with_material, out)) == 2
        err = capsys.readouterr().err
        assert f"TILEGEN_MIN_FREE_MB={bad!r}" in err and err.count("\n") == 1, err


def test_generate_does_not_hide_a_renderer_bug(tmp_path, monkeypatch):
    """Only a missing Mitsuba gives the built-in tiled preview; any other error is a bug and is raised."""
    import tilegen_mi.render as render
    from tilegen_mi.data import sample_material
    from tilegen_mi.generate import write_material_folder
    from tilegen_mi.system.llvm import LLVMNotFoundError

    mat, _ = sample_material("stone", 0, 32)

    def bug(*a, **k):
        raise RuntimeError("a bug in tiled rendering")
    monkeypatch.setattr(render, "render_tiled", bug)
    with pytest.raises(RuntimeError, match="a bug in tiled rendering"):
        write_material_folder(mat, tmp_path / "a", tiled_res=32, spp=1)

    def missing(*a, **k):
        raise LLVMNotFoundError("no usable LLVM")
    monkeypatch.setattr(render, "render_tiled", missing)
    note = write_material_folder(mat, tmp_path / "b", tiled_res=32, spp=1)
    assert "built-in" in note and "no usable LLVM" in note and (tmp_path / "b" / "tiled_2x2.png").is_file()


def test_a_command_that_fails_to_import_is_a_bug_unless_a_package_is_missing(monkeypatch, capsys):
    import tilegen_mi.cli as cli

    monkeypatch.setitem(cli.COMMANDS, "doctor", ("tilegen_mi.no_such_module_here", "x"))
    with pytest.raises(ModuleNotFoundError):  # our own module missing: a bug, with its traceback
        cli.main(["doctor"])
    err = ModuleNotFoundError("No module named 'pygltflib'", name="pygltflib")
    assert cli._missing_package(err) == "pygltflib"
    assert cli._missing_package(ModuleNotFoundError("x", name="tilegen_mi.export.gltf")) is None
    assert cli._missing_package(ValueError("bad")) is None


def test_export_leaves_no_temporary_folder_when_interrupted(with_material, tmp_path, monkeypatch):
    """An export that fails half-way leaves the previous export folder as it was and no temp folder beside."""
    import tilegen_mi.export as export

    out = tmp_path / "exp"
    export.export_material(with_material / "mat", "mitsuba", out)
    before = sorted(p.name for p in out.iterdir())

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(export, "_writers", lambda: {"mitsuba": boom})
    with pytest.raises(KeyboardInterrupt):
        export.export_material(with_material / "mat", "mitsuba", out)
    assert sorted(p.name for p in out.iterdir()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp"], os.listdir(tmp_path)


@pytest.mark.parametrize("sig, code, word", [("SIGTERM", 143, "terminated (SIGTERM)"), ("SIGINT", 130, "interrupted")])
def test_a_signal_while_the_commands_import_is_one_line(monkeypatch, capsys, sig, code, word):
    """A real signal that arrives while the parser still imports the commands (seconds on a busy machine):
    one line and the signal's exit status, not a silent kill or a traceback."""
    import signal
    import time

    from tilegen_mi import cli

    def slow_imports():
        os.kill(os.getpid(), getattr(signal, sig))
        time.sleep(5)  # the handler interrupts this

    monkeypatch.setattr(cli, "build_parser", slow_imports)
    # Python's own Ctrl-C handler, also where the tests run as a shell's background job (SIGINT ignored there)
    prev_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        before = signal.getsignal(signal.SIGTERM)
        assert cli.main(["capture"]) == code
        assert capsys.readouterr().err.strip() == f"tilegen: {word}"
        assert signal.getsignal(signal.SIGTERM) == before  # the handler is removed again
    finally:
        signal.signal(signal.SIGINT, prev_int)


@pytest.mark.parametrize("command", ["generate", "dataset", "validate", "export"])
@pytest.mark.parametrize("sig", ["SIGTERM", pytest.param("SIGINT", marks=pytest.mark.slow)])
def test_a_signal_ends_a_command_with_one_line_and_its_previous_output(with_material, tmp_path, command, sig):
    """SIGTERM or SIGINT while a command writes: one line, exit 143 / 130, no temporary folder left, and the
    previous output of the same command intact. The signal is sent once the command is inside its run (after
    its imports), by a wrapper that starts the command and signals it when its output's temp sibling appears
    or after a short time."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    argv = [a for a in COMMANDS[command](with_material, out)]
    if command == "generate":
        argv += ["--size", "256", "--seeds", "0-3"]
    if command == "dataset":
        argv[argv.index("--count") + 1] = "1500"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    first = subprocess.run([sys.executable, "-m", "tilegen_mi", *argv], capture_output=True, text=True, env=env,
                           cwd=tmp_path, timeout=600)
    assert first.returncode == 0, first.stderr[-500:]
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    p = subprocess.Popen([sys.executable, "-m", "tilegen_mi", *argv], stderr=subprocess.PIPE, text=True, env=env,
                         cwd=tmp_path)
    t0 = time.time()
    while time.time() - t0 < 60 and p.poll() is None:
        if command != "dataset" and any(e.name.startswith(f".{out.name}.") for e in os.scandir(tmp_path)):
            break
        if command == "dataset" and time.time() - t0 > 5:  # past the imports, amid the samples
            break
        time.sleep(0.05)
    if p.poll() is None:
        p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:
        pytest.skip(f"{command} finished before the signal arrived")
    lines = [ln for ln in err.splitlines() if ln.strip() and "tilegen" in ln and ("interrupted" in ln or
                                                                                  "terminated" in ln)]
    assert p.returncode == {"SIGTERM": 143, "SIGINT": 130}[sig], err[-800:]
    assert "Traceback" not in err and len(lines) == 1, err[-800:]
    assert not [e.name for e in os.scandir(tmp_path) if e.name.endswith((".tmp", ".old", ".lock"))]
    after = sorted(str(q.relative_to(out)) for q in out.rglob("*"))
    if command == "dataset":  # a dataset is a run folder: it keeps what it finished, the old items intact
        assert set(before) <= set(after)
    else:
        assert after == before


def test_demo_records_both_leakage_measures_of_capture_and_truth(mi, tmp_path, capsys):
    """The demo's record and its one-line result carry the correlation and the amplitude of the baked light
    (:func:`~tilegen_mi.capture.target.leakage_measures`) for the capture and for the truth it was made from."""
    out = tmp_path / "demo"
    assert main(["demo", "--steps", "1", "--size", "32", "--renderer", "builtin", "--threads", "1",
                 "--out", str(out)]) == 0
    demo = json.loads((out / "run.json").read_text())["demo"]
    for who in ("capture", "truth"):
        assert -1.0 <= demo[f"leakage_{who}"] <= 1.0 and math.isfinite(demo[f"leakage_amplitude_{who}"]), demo
    assert "leakage_placement_truth" not in demo  # the truth is not periodic
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("demo: done"))
    assert f"{demo['leakage_amplitude_capture']:+.3f}" in line and "amplitude" in line, line
