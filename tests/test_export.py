"""tilegen export: every format checked by its real consumer (Khronos glTF validator, MaterialX, OpenUSD's
checker, the standalone mitsuba renderer, Blender); each check skips with a reason when its tool is absent."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tilegen_mi.errors import InputError, InputFileNotFound, OutputError

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
RES, SPP = 64, 256          # 256 spp: the Monte Carlo noise floor between two seeds is ~0.9 % at 64^2
GLTF_VALIDATOR_VERSION = "2.0.0-dev.3.10"


@pytest.fixture(scope="module")
def material_dir(tmp_path_factory):
    from tilegen_mi.data import sample_material
    from tilegen_mi.maps.io import save_material

    m, _ = sample_material("tile", 0, res=RES)
    return save_material(m, tmp_path_factory.mktemp("mat") / "tile0")


@pytest.fixture(scope="module")
def exported(material_dir, tmp_path_factory):
    from tilegen_mi.export import export_material

    out = tmp_path_factory.mktemp("export") / "tile0_export"
    return export_material(material_dir, "all", out)


def _exr_rgb(path) -> np.ndarray:
    from tilegen_mi.maps.exr import read_exr

    ch, _ = read_exr(path)
    return np.stack([ch[c] for c in "RGB"], -1).astype(np.float64)


def _mean_rel(img: np.ndarray, ref: np.ndarray, floor: float = 1e-3) -> float:
    return float((np.abs(img - ref) / np.maximum(np.abs(ref), floor)).mean())


# ------------------------------------------------------------------------------------------------
# files and conventions
# ------------------------------------------------------------------------------------------------
def test_export_writes_every_format(exported):
    assert set(exported) == {"gltf", "mtlx", "usd", "mitsuba"}
    folder = exported["gltf"].parent
    for f in ("albedo.png", "orm.png", "normal.png", "height.png", "tile0.bin",
              "albedo.exr", "roughness.exr", "alpha.exr", "metallic.exr", "normal.exr", "height.exr"):
        assert (folder / f).is_file(), f
    assert [p.suffix for p in exported.values()] == [".gltf", ".mtlx", ".usda", ".xml"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")], "staging folder left behind"


def test_gltf_structure(exported):
    g = json.loads(exported["gltf"].read_text())
    mat = g["materials"][0]
    pbr = mat["pbrMetallicRoughness"]
    uris = [im["uri"] for im in g["images"]]
    assert uris[g["textures"][pbr["baseColorTexture"]["index"]]["source"]] == "albedo.png"
    assert uris[g["textures"][pbr["metallicRoughnessTexture"]["index"]]["source"]] == "orm.png"
    assert uris[g["textures"][mat["normalTexture"]["index"]]["source"]] == "normal.png"
    h = mat["extras"]["tilegen_mi"]["height"]
    assert h["file"] == "height.png" and h["depth_scene_units"] == pytest.approx(4 * 1.25 / RES)
    attrs = g["meshes"][0]["primitives"][0]["attributes"]
    assert set(attrs) == {"POSITION", "NORMAL", "TANGENT", "TEXCOORD_0"}
    assert g["accessors"][attrs["TEXCOORD_0"]]["max"] == [1.0, 1.0]
    assert g["buffers"][0]["byteLength"] == (exported["gltf"].parent / g["buffers"][0]["uri"]).stat().st_size


def test_tile_repeats_through_texture_coordinates(material_dir, tmp_path):
    from tilegen_mi.export import export_material

    out = export_material(material_dir, ["gltf", "mitsuba"], tmp_path / "t3", tile=3)
    g = json.loads(out["gltf"].read_text())
    uv = g["accessors"][g["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]]
    assert uv["min"] == [0.0, 0.0] and uv["max"] == [3.0, 3.0]
    assert g["samplers"][0]["wrapS"] == g["samplers"][0]["wrapT"] == 10497
    from tilegen_mi.render.mitsuba import scene_defaults

    d = scene_defaults(out["mitsuba"])
    assert d["tile"] == "3" and d["wrap"] == "repeat" and d["res"] == str(3 * RES)


def test_texdir_exrs_are_what_tilegen_render_feeds(material_dir, exported):
    from tilegen_mi.maps.io import load_material
    from tilegen_mi.maps.exr import read_exr

    m = load_material(material_dir)
    folder = exported["mitsuba"].parent
    alb = _exr_rgb(folder / "albedo.exr")
    assert np.allclose(alb, m.albedo[0].permute(1, 2, 0).numpy(), atol=1e-6)
    n = _exr_rgb(folder / "normal.exr")
    assert np.allclose(n, (m.normal()[0].permute(1, 2, 0).numpy() * 0.5 + 0.5), atol=1e-6)
    ch, _ = read_exr(folder / "alpha.exr")
    assert list(ch) == ["Y"]
    assert np.allclose(ch["Y"], np.maximum(m.roughness[0, 0].numpy() ** 2, 1e-3), atol=1e-6)


# ------------------------------------------------------------------------------------------------
# real consumers
# ------------------------------------------------------------------------------------------------
def _gltf_validator():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (needed for the Khronos glTF validator)")
    for d in (os.environ.get("TILEGEN_NODE_MODULES"), TESTS / ".node" / "node_modules",
              Path.home() / ".cache" / "tilegen_mi" / "node" / "node_modules"):
        if d and (Path(d) / "gltf-validator" / "package.json").is_file():
            return node, Path(d)
    pytest.skip(f"npm package gltf-validator is not installed: npm install --prefix tests/.node "
                f"gltf-validator@{GLTF_VALIDATOR_VERSION} (.ci/run does it)")


def test_gltf_khronos_validator(exported):
    node, modules = _gltf_validator()
    r = subprocess.run([node, str(TESTS / "gltf_validate.js"), str(modules), str(exported["gltf"])],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    issues = report["issues"]
    print(f"glTF validator {report['validatorVersion']}: {issues['numErrors']} errors, {issues['numWarnings']} "
          f"warnings, {issues['numInfos']} infos, {issues['numHints']} hints")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    loaded = {res["uri"] for res in report["info"]["resources"]}
    assert loaded == {"tile0.bin", "albedo.png", "orm.png", "normal.png"}


def test_materialx_document_validates(exported):
    mx = pytest.importorskip("MaterialX", reason="pip install materialx")
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(exported["mtlx"]))
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc.setDataLibrary(lib)
    ok, msg = doc.validate()
    assert ok, msg
    g = doc.getNodeGraph("NG_tile0")
    assert g.getNode("base_color_image").getInput("file").getColorSpace() == "srgb_texture"
    for name in ("orm_image", "normal_image", "height_image"):
        assert g.getNode(name).getType() in ("vector3", "float")     # data images: no colour transform
        assert not g.getNode(name).getInput("file").getColorSpace()
    assert doc.getNodes("surfacematerial") and doc.getNodes("standard_surface")


def test_usd_compliance_checker(exported):
    pytest.importorskip("pxr", reason="pip install usd-core")
    from pxr import Sdf, Usd, UsdShade

    from tilegen_mi.export.usd import compliance_errors

    assert compliance_errors(exported["usd"]) == []
    stage = Usd.Stage.Open(str(exported["usd"]))
    mesh = stage.GetDefaultPrim().GetChild("Plane")
    assert mesh.GetAttribute("primvars:st").Get() is not None
    mat, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
    assert mat and mat.GetPrim().GetName() == "Material"
    base = UsdShade.Shader(mat.GetPrim().GetChild("BaseColorTexture"))
    assert base.GetInput("sourceColorSpace").Get() == "sRGB"
    # the checker is live: a normal map read as sRGB without scale/bias must be reported
    bad = exported["usd"].with_name("broken.usda")
    layer = Sdf.Layer.FindOrOpen(str(exported["usd"]))
    stage = Usd.Stage.Open(layer.identifier)
    normal = UsdShade.Shader(stage.GetDefaultPrim().GetChild("Looks").GetChild("Material").GetChild("NormalTexture"))
    normal.GetInput("sourceColorSpace").Set("sRGB")
    stage.GetRootLayer().Export(str(bad))
    stage.Reload()
    assert compliance_errors(bad), "the compliance checker did not catch an sRGB normal map"


def _standalone(args, tmp_path):
    from tilegen_mi.export.mitsuba_cli import run_mitsuba

    r = run_mitsuba(args, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, (r.stdout + r.stderr)[-2000:]


def test_standalone_mitsuba_matches_tilegen_render(mi, material_dir, exported, tmp_path):
    from tilegen_mi.cli import main

    ref = tmp_path / "tilegen_render.exr"
    assert main(["render", str(material_dir), "--res", str(RES), "--spp", str(SPP), "--seed", "0",
                 "--out", str(ref)]) == 0
    out = tmp_path / "standalone.exr"
    _standalone(["-m", "llvm_ad_rgb", str(exported["mitsuba"]), f"-Dres={RES}", f"-Dspp={SPP}", "-o", str(out)],
                tmp_path)
    a, b = _exr_rgb(out), _exr_rgb(ref)
    d = _mean_rel(a, b)
    print(f"standalone mitsuba vs tilegen render: mean relative difference {d:.4f}")
    assert d <= 0.02
    # the shipped scene takes the export folder as texdir
    out2 = tmp_path / "shipped.exr"
    _standalone(["-m", "scalar_rgb", str(ROOT / "scenes" / "flash.xml"), f"-Dtexdir={exported['mitsuba'].parent}",
                 "-Dbsdf=principled", f"-Dres={RES}", f"-Dspp={SPP}", "-o", str(out2)], tmp_path)
    d2 = _mean_rel(_exr_rgb(out2), b)
    print(f"scenes/flash.xml with texdir=export vs tilegen render: mean relative difference {d2:.4f}")
    assert d2 <= 0.02


def test_tilegen_mitsuba_passes_arguments_through():
    from tilegen_mi.cli import build_parser

    args = build_parser().parse_args(["mitsuba", "-m", "scalar_rgb", "-h", "a.xml", "-Dres=8"])
    assert args.args == ["-m", "scalar_rgb", "-h", "a.xml", "-Dres=8"]
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", "mitsuba", "--help"], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0 and "Usage: mitsuba" in r.stdout


# ------------------------------------------------------------------------------------------------
# errors: one line naming the file and the fix, exit status 2, nothing written
# ------------------------------------------------------------------------------------------------
def test_bad_input_and_output(material_dir, tmp_path, capsys):
    from tilegen_mi.cli import main
    from tilegen_mi.export import export_material

    with pytest.raises(InputFileNotFound, match="no such material folder"):
        export_material(tmp_path / "missing", "gltf", tmp_path / "o1")
    (tmp_path / "notmat").mkdir()
    (tmp_path / "notmat" / "readme.txt").write_text("x")
    with pytest.raises(InputError, match="not a material folder"):
        export_material(tmp_path / "notmat", "gltf", tmp_path / "o2")
    with pytest.raises(InputError, match="unknown export format 'fbx'"):
        export_material(material_dir, "fbx", tmp_path / "o3")
    with pytest.raises(InputError, match="--tile"):
        export_material(material_dir, "gltf", tmp_path / "o4", tile=0)
    f = tmp_path / "file.txt"
    f.write_text("keep")
    with pytest.raises(OutputError, match="a file is in the way"):
        export_material(material_dir, "all", f)
    with pytest.raises(OutputError, match="input folder itself"):
        export_material(material_dir, "gltf", material_dir)
    assert f.read_text() == "keep"
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 5))
    capsys.readouterr()
    assert main(["export", str(tmp_path / "missing"), "--format", "usd", "--out", str(tmp_path / "o5")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("tilegen export: error:") and "missing" in err
    assert main(["export", str(material_dir), "--format", "obj", "--out", str(tmp_path / "o6")]) == 2
    assert "unknown export format" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# Blender (slow; bpy is large and pins numpy < 2, so it runs in a child from its own folder)
# ------------------------------------------------------------------------------------------------
def _bpy_path():
    """A PYTHONPATH under which ``import bpy`` works: $TILEGEN_BPY_PATH, ~/.cache/tilegen_mi/bpy
    (``pip install --target ~/.cache/tilegen_mi/bpy bpy``) or the current environment."""
    for d in (os.environ.get("TILEGEN_BPY_PATH"), str(Path.home() / ".cache" / "tilegen_mi" / "bpy"), ""):
        if d is None or (d and not Path(d, "bpy").is_dir()):
            continue
        env = {**os.environ, "PYTHONPATH": d}
        r = subprocess.run([sys.executable, "-s", "-c", "import bpy"], capture_output=True, env=env, timeout=120)
        if r.returncode == 0:
            return env
    pytest.skip("bpy is not installed: pip install --target ~/.cache/tilegen_mi/bpy bpy (Blender as a module)")


@pytest.mark.slow
def test_blender_renders_gltf_like_mitsuba(exported, tmp_path):
    env = _bpy_path()
    out = tmp_path / "blender.json"
    r = subprocess.run([sys.executable, "-s", str(TESTS / "blender_render.py"), str(exported["gltf"]), str(RES), "16",
                        str(out)], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-2000:]
    bl = json.loads(out.read_text())
    mi_img = tmp_path / "mitsuba.exr"
    _standalone([str(exported["mitsuba"]), f"-Dres={RES}", f"-Dspp={SPP}", "-o", str(mi_img)], tmp_path)
    ref = _exr_rgb(mi_img)
    mean = ref.reshape(-1, 3).mean(0)
    h = RES // 2
    quads = np.array([ref[:h, :h].mean(), ref[:h, h:].mean(), ref[h:, :h].mean(), ref[h:, h:].mean()])
    # white Lambertian plane under the flash: L = (1/pi) * 16 pi * 4 / r^3, averaged over the plane
    x = ((np.arange(512) + 0.5) / 512 - 0.5) * 4
    X, Y = np.meshgrid(x, x)
    white = float((64 / (X ** 2 + Y ** 2 + 16) ** 1.5).mean())
    rel = np.array(bl["mean_rgb"]) / mean - 1
    print(f"Blender {bl['version']} (Cycles CPU, {bl['samples']} samples, {RES}^2): mean RGB {bl['mean_rgb']} vs "
          f"Mitsuba {mean.tolist()} -> relative {rel.round(4).tolist()}; white plane {bl['white_mean']:.4f} vs "
          f"analytic {white:.4f}; quadrants {np.round(bl['quadrants'], 4).tolist()} vs {quads.round(4).tolist()}")
    assert abs(bl["white_mean"] / white - 1) < 0.05            # light units and camera agree
    assert np.all(np.abs(rel) <= 0.10)
    assert np.all(np.abs(np.array(bl["quadrants"]) / quads - 1) <= 0.10)   # orientation: the same layout
