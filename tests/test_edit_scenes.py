"""Editable captures (latent.safetensors, tilegen edit), scenes found from anywhere, checks before long work,
--export on capture/generate, and the doctor's scene/weights checks."""
import json
import os
import shutil

import pytest
import torch

from tilegen_mi.capture.target import photo_like_target
from tilegen_mi.cli import main
from tilegen_mi.errors import OutputError, SceneError
from tilegen_mi.maps import load_material, load_pattern
from tilegen_mi.maps.images import save_image
from tilegen_mi.nets import GeneratorConfig, TileGenerator, save_generator

SIZE = 32


def _tiny(cls, seed=0):
    torch.manual_seed(seed)
    cond = cls in ("tile", "leather")
    cfg = GeneratorConfig(res=32, start_res=8, enc_bottom=4, z_dim=16, w_dim=16, map_layers=2, channel_base=256,
                          channel_max=16, spatial_latent=0 if cond else 4, conditional=cond,
                          out_channels=6 if cls == "metal" else 5, material_class=cls, height_scale=0.6)
    return TileGenerator(cfg).eval()


def _maps(m):
    return torch.cat([m.albedo, m.height, m.roughness] + ([m.metallic] if m.metallic is not None else []), 1)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("editfiles")
    t = photo_like_target("tile", 3, res=SIZE)
    save_image(d / "photo.png", t.photo)
    save_image(d / "pattern.png", t.pattern)
    save_generator(d / "tile.safetensors", _tiny("tile"))
    save_generator(d / "stone.safetensors", _tiny("stone"))
    return d


def _capture(files, out, cls, *extra):
    args = ["capture", str(files / "photo.png"), "--class", cls, "--generator", str(files / f"{cls}.safetensors"),
            "--size", str(SIZE), "--steps", "4", "--renderer", "builtin", "--init", "random", "--no-tiled",
            "--out", str(out), *extra]
    if cls == "tile":
        args += ["--pattern", str(files / "pattern.png")]
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def tile_capture(files, tmp_path_factory):
    return _capture(files, tmp_path_factory.mktemp("cap") / "tile", "tile", "--export", "mitsuba")


@pytest.fixture(scope="module")
def stone_capture(files, tmp_path_factory):
    return _capture(files, tmp_path_factory.mktemp("cap") / "stone", "stone")


def test_capture_keeps_latent_and_exports(tile_capture):
    from tilegen_mi.capture.latent import load_latent

    lat = load_latent(tile_capture)
    meta = lat["meta"]
    assert meta["class"] == "tile" and meta["generator"]["sha256"] and len(meta["generator"]["sha256"]) == 64
    assert lat["pattern"].shape == (1, 1, SIZE, SIZE) and lat["phase"].shape == (1, 2) and lat["noise"]
    assert meta["height_scale"] > 0 and meta["light_scale"] > 0 and meta["pattern_file"].endswith("pattern.png")
    assert (tile_capture / "latent.json").is_file()
    assert (tile_capture / "export" / "material.xml").is_file()
    assert json.loads((tile_capture / "run.json").read_text())["latent"] == "latent.safetensors"


def test_edit_same_pattern_reproduces_capture_and_2x_is_periodic(tile_capture, files, tmp_path):
    ref = _maps(load_material(tile_capture / "material"))
    assert main(["edit", str(tile_capture), "--no-tiled", "--out", str(tmp_path / "same")]) == 0
    same = _maps(load_material(tmp_path / "same"))
    assert float((same - ref).abs().max()) <= 1e-6
    # 2x: the captured pattern tiled (--size) gives exactly the capture repeated 2 x 2
    assert main(["edit", str(tile_capture), "--size", str(2 * SIZE), "--no-tiled", "--out", str(tmp_path / "x2")]) == 0
    x2 = _maps(load_material(tmp_path / "x2"))
    assert x2.shape[-1] == 2 * SIZE
    assert float((x2 - ref.repeat(1, 1, 2, 2)).abs().max()) <= 1e-5
    # a pattern file with the captured layout 2 x 2: the captured material repeated (period SIZE)
    from PIL import Image

    small = Image.open(files / "pattern.png")
    big = Image.new(small.mode, (2 * SIZE, 2 * SIZE))
    for oy in (0, SIZE):
        for ox in (0, SIZE):
            big.paste(small, (ox, oy))
    big.save(tmp_path / "p2.png")
    assert main(["edit", str(tile_capture), "--pattern", str(tmp_path / "p2.png"), "--no-tiled",
                 "--out", str(tmp_path / "p2")]) == 0
    p2 = _maps(load_material(tmp_path / "p2"))
    assert p2.shape[-1] == 2 * SIZE and float((p2 - ref.repeat(1, 1, 2, 2)).abs().max()) <= 1e-5
    assert (tmp_path / "p2" / "flash.png").is_file() and (tmp_path / "p2" / "pattern.png").is_file()
    # a 2x larger layout (the pattern scaled up): a 2x material, exactly periodic at its own size
    small.resize((2 * SIZE, 2 * SIZE), Image.NEAREST).save(tmp_path / "s2.png")
    assert main(["edit", str(tile_capture), "--pattern", str(tmp_path / "s2.png"), "--no-tiled",
                 "--out", str(tmp_path / "s2")]) == 0
    from tilegen_mi.capture.latent import load_latent
    from tilegen_mi.capture.loop import periodicity_error
    from tilegen_mi.nets import load_generator

    s2 = load_latent(tmp_path / "s2")
    assert s2["pattern"].shape[-1] == 2 * SIZE
    G, _ = load_generator(files / "tile.safetensors")
    assert periodicity_error(G, s2, s2["pattern"]) <= 1e-5
    # edits can be edited again
    assert main(["edit", str(tmp_path / "x2"), "--no-tiled", "--out", str(tmp_path / "again")]) == 0
    assert float((_maps(load_material(tmp_path / "again")) - x2).abs().max()) <= 1e-6


def test_generate_names_a_pattern_side_it_rounds(files, tmp_path, capsys):
    """A pattern whose side the conditional model cannot draw (total stride 8) is resampled with a notice."""
    save_image(tmp_path / "p36.png", torch.nn.functional.interpolate(load_pattern(files / "pattern.png"), size=36))
    assert main(["generate", str(files / "tile.safetensors"), "--pattern", str(tmp_path / "p36.png"), "--seeds", "0",
                 "--no-tiled", "--out", str(tmp_path / "g")]) == 0
    assert "pattern side 36 rounded to 32" in capsys.readouterr().err
    assert load_material(next(p for p in (tmp_path / "g").iterdir() if p.is_dir())).size == (32, 32)


def test_edit_unconditional_sizes_and_noise_modes(stone_capture, tmp_path, capsys):
    ref = _maps(load_material(stone_capture / "material"))
    assert main(["edit", str(stone_capture), "--no-tiled", "--out", str(tmp_path / "same")]) == 0
    assert float((_maps(load_material(tmp_path / "same")) - ref).abs().max()) <= 1e-6
    assert main(["edit", str(stone_capture), "--size", "64", "--no-tiled", "--out", str(tmp_path / "t")]) == 0
    t = _maps(load_material(tmp_path / "t"))
    assert float((t - ref.repeat(1, 1, 2, 2)).abs().max()) <= 1e-5
    assert main(["edit", str(stone_capture), "--size", "64", "--noise", "fresh", "--no-tiled",
                 "--out", str(tmp_path / "f")]) == 0
    f = _maps(load_material(tmp_path / "f"))
    assert f.shape[-1] == 64 and float((f - f.roll((SIZE, SIZE), (2, 3))).abs().max()) > 1e-2
    # a size the model cannot draw is rounded with the notice generate and capture give
    assert main(["edit", str(stone_capture), "--size", "48", "--no-tiled", "--out", str(tmp_path / "r")]) == 0
    assert "--size 48 rounded to 64" in capsys.readouterr().err
    assert _maps(load_material(tmp_path / "r")).shape[-1] == 64


def test_edit_refuses_other_generator_and_bad_options(tile_capture, files, tmp_path, capsys):
    other = tmp_path / "tile.safetensors"
    save_generator(other, _tiny("tile", seed=5))
    capsys.readouterr()
    rc = main(["edit", str(tile_capture), "--generator", str(other), "--no-tiled", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "sha256" in err and str(other) in err
    moved = tmp_path / "moved"
    shutil.copytree(tile_capture, moved)
    from tilegen_mi.capture.latent import load_latent, save_latent

    lat = load_latent(moved)
    meta = lat["meta"]
    save_latent(moved / "latent.safetensors", lat, "tile", dict(meta["generator"], path=str(other), name="x/tile"),
                lat["pattern"], meta["height_scale"], meta["light_scale"])
    rc = main(["edit", str(moved), "--no-tiled", "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "sha256" in err[0] and "--generator" in err[0]
    assert main(["edit", str(moved), "--generator", str(files / "tile.safetensors"), "--no-tiled",
                 "--out", str(tmp_path / "ok")]) == 0
    rc = main(["edit", str(tile_capture), "--size", "48", "--no-tiled", "--out", str(tmp_path / "b2")])
    assert rc == 2 and "multiple of 32" in capsys.readouterr().err
    rc = main(["edit", str(tmp_path), "--out", str(tmp_path / "b3")])
    assert rc == 2 and "latent.safetensors" in capsys.readouterr().err


def test_capture_checks_outputs_and_scenes_before_optimising(files, tmp_path, capsys, monkeypatch):
    from tilegen_mi.capture import loop

    def boom(*a, **k):
        raise AssertionError("the capture started")

    monkeypatch.setattr(loop, "capture", boom)
    base = ["capture", str(files / "photo.png"), "--class", "stone", "--generator", str(files / "stone.safetensors"),
            "--size", str(SIZE), "--steps", "2", "--renderer", "builtin"]
    (tmp_path / "afile").write_text("x")
    assert main(base + ["--out", str(tmp_path / "afile" / "out")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "o"), "--export", "obj"]) == 2
    assert "--export obj" in capsys.readouterr().err
    import shutil as sh

    monkeypatch.setattr(sh, "disk_usage", lambda p: sh._ntuple_diskusage(100, 99, 1))
    assert main(base + ["--out", str(tmp_path / "o")]) == 2
    assert "MB free" in capsys.readouterr().err
    monkeypatch.undo()
    monkeypatch.setattr(loop, "capture", boom)
    # a builtin capture still renders the tiled preview: a missing preview scene fails up front
    root = tmp_path / "root"
    shutil.copytree(os.path.join(os.path.dirname(__file__), "..", "scenes"), root / "scenes")
    (root / "scenes" / "preview.xml").unlink()
    monkeypatch.setenv("TILEGEN_ROOT", str(root))
    assert main(base + ["--out", str(tmp_path / "o")]) == 2
    assert "preview.xml" in capsys.readouterr().err


def test_scene_copy_works_anywhere_and_bad_scenes_are_named(mi, tmp_path, monkeypatch):
    from tilegen_mi.maps.material import Material
    from tilegen_mi.render import MitsubaRenderer
    from tilegen_mi.render.scenes import check_scene
    from tilegen_mi.paths import scenes_dir

    mine = tmp_path / "elsewhere"
    mine.mkdir()
    shutil.copy(scenes_dir() / "flash.xml", mine / "flash.xml")
    monkeypatch.chdir(tmp_path)
    r = MitsubaRenderer(mine / "flash.xml", res=16, spp=4, bsdf="principled", light="area")
    img = r(Material.constant((16, 16), albedo=(0.5, 0.5, 0.5), roughness=0.5), seed=0)
    assert img.shape == (1, 3, 16, 16) and float(img.mean()) > 0
    info = check_scene(mine / "flash.xml", {"bsdf": "principled"})
    assert info["includes"][0] == scenes_dir().resolve() / "bsdfs" / "principled.xml"
    text = (mine / "flash.xml").read_text()
    (mine / "notexdir.xml").write_text(text.replace('<default name="texdir" value="textures"/>', ""))
    with pytest.raises(SceneError, match=r"\$texdir.*docs/scenes.md"):
        MitsubaRenderer(mine / "notexdir.xml", res=16)
    (mine / "badtex.xml").write_text(text.replace('value="textures"/>', 'value="nowhere"/>'))
    with pytest.raises(SceneError, match=r"nowhere/normal.exr.*docs/scenes.md"):
        check_scene(mine / "badtex.xml")
    with pytest.raises(SceneError, match=r"available lights.*point"):
        check_scene(mine / "flash.xml", {"light": "candle"})


def test_render_cli_names_scene_and_light_errors(mi, tmp_path, capsys):
    from tilegen_mi.maps import save_material
    from tilegen_mi.maps.material import Material

    save_material(Material.constant((16, 16), albedo=(0.5, 0.4, 0.3), roughness=0.5), tmp_path / "m")
    assert main(["render", str(tmp_path / "m"), "--res", "16", "--spp", "4", "--out", str(tmp_path / "r.png")]) == 0
    err = capsys.readouterr().err
    assert "flash.xml" in err and "bsdf lambert_ggx" in err and "lights/point.xml" in err
    xml = tmp_path / "nolight.xml"
    from tilegen_mi.paths import scenes_dir

    xml.write_text((scenes_dir() / "flash.xml").read_text().replace('<default name="light" value="point"/>', "")
                   .replace("lights/$light.xml", "lights/point.xml"))
    assert main(["render", str(tmp_path / "m"), "--scene", str(xml), "--light", "area",
                 "--out", str(tmp_path / "r2.png")]) == 2
    err = capsys.readouterr().err
    assert "'light'" in err and "docs/scenes.md" in err


def test_mitsuba_command_gets_the_scene_folder():
    from tilegen_mi.export.mitsuba_cli import command
    from tilegen_mi.paths import scenes_dir

    cmd, _ = command(["x.xml"])
    assert cmd[cmd.index("-a") + 1] == str(scenes_dir()) and cmd[-1] == "x.xml"


def test_doctor_fails_without_scenes_or_weights(tmp_path, monkeypatch):
    from tilegen_mi import doctor

    monkeypatch.setenv("TILEGEN_ROOT", str(tmp_path))
    checks = []
    info = doctor.scenes_info(checks)
    assert checks[0]["level"] == "error" and "flash.xml" in info["missing"] and "pip install ." in checks[0]["fix"]
    monkeypatch.setenv("TILEGEN_WEIGHTS", str(tmp_path))
    checks = []
    doctor.weights_info(checks)
    assert checks[-1]["level"] == "error" and "reinstall" in checks[-1]["fix"]


def test_generate_name_is_not_a_folder_and_procedural_pattern_at_size(tmp_path, monkeypatch):
    from tilegen_mi.generate import procedural_pattern
    from tilegen_mi.nets import load_model

    (tmp_path / "metal").mkdir()
    monkeypatch.chdir(tmp_path)
    G, meta = load_model("metal")
    assert G.cfg.material_class == "metal" and G.source["name"] == "metal" and "weights" in meta["path"]
    with pytest.raises(FileNotFoundError, match="--generator"):
        load_model("nosuch")
    p = procedural_pattern("tile", 0, 128)
    assert p.shape == (1, 1, 128, 128)
    assert not torch.equal(p, p[..., :64, :64].repeat(1, 1, 2, 2))  # one layout, not a 64-px pattern repeated


def test_edit_falls_back_to_tiles_when_memory_is_short(stone_capture, tmp_path, monkeypatch, capsys):
    """A material too large for memory is synthesised in tiles, with the same maps as one pass."""
    from tilegen_mi.nets import memory, tiled

    assert main(["edit", str(stone_capture), "--size", "64", "--no-tiled", "--out", str(tmp_path / "one")]) == 0
    monkeypatch.setattr(memory, "choose_tile", lambda G, size, **kw: tiled.tile_quantum(G))
    assert main(["edit", str(stone_capture), "--size", "64", "--no-tiled", "--out", str(tmp_path / "tiles")]) == 0
    assert "px tiles" in capsys.readouterr().err
    a, b = _maps(load_material(tmp_path / "one")), _maps(load_material(tmp_path / "tiles"))
    assert a.shape == b.shape and float((a - b).abs().max()) <= 1e-5
