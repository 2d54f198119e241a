"""``tilegen view``: the self-contained viewer page, checked in a real headless Chromium (Debian's ``chromium``,
driven by Playwright, WebGL through SwiftShader) against the physically based render, and its file handling.

The browser tests skip, with the reason, when Playwright or chromium is missing (``tests/browser.py``).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from browser import (FLASH_VIEW, MOVED_VIEW, Browser, bright_centre, canvas, compare_flash, missing_reason,
                     mitsuba_render, srgb_to_linear)

ROOT = Path(__file__).resolve().parents[1]
SEAM_TOOL = ROOT.parent / "shared" / "tools" / "seam.py"
CLASSES = ("tile", "leather", "stone", "metal")


def _procedural(path: Path, cls: str = "tile", res: int = 128, seed: int = 3) -> Path:
    from tilegen_mi.data import sample_material
    from tilegen_mi.maps import save_material

    mat, _ = sample_material(cls, seed, res=res)
    return save_material(mat, path)


@pytest.fixture(scope="module")
def material(tmp_path_factory) -> Path:
    return _procedural(tmp_path_factory.mktemp("viewer") / "tile_mat")


@pytest.fixture(scope="module")
def browser():
    reason = missing_reason()
    if reason:
        pytest.skip(f"no headless browser: {reason}")
    b = Browser()
    yield b
    b.close()


@pytest.fixture(scope="module")
def page(browser, material):
    from tilegen_mi.view import write_viewer

    pg = browser.open(write_viewer(material), "size=256&dpr=1")
    pg.requests = []
    yield pg
    pg.close()


# ------------------------------------------------------------------------------------------------
# the page in the browser
# ------------------------------------------------------------------------------------------------
def test_page_loads_from_file_without_console_errors(browser, material):
    from tilegen_mi.view import write_viewer

    urls = []
    pg = browser.browser.new_page()
    pg.on("request", lambda r: urls.append(r.url))
    errors = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(write_viewer(material).resolve().as_uri())
    pg.wait_for_function("document.body.dataset.ready === '1' || window.tilegenViewerFailed", timeout=60000)
    assert pg.evaluate("document.body.dataset.ready") == "1" and errors == []
    assert urls and all(u.startswith(("file:", "data:")) for u in urls), urls  # nothing from the network
    img = canvas(pg)
    assert img.std() > 0.02 and 0.02 < img.mean() < 0.98, (img.mean(), img.std())  # not blank
    pg.close()


def test_every_light_map_camera_and_model_draws(page):
    for state in ({"light": "sun", "elevation": 20}, {"light": "flash"},
                  {"camera": "orthographic"}, {"model": "stock"}, *({"map": m} for m in
                  ("albedo", "normal", "height", "roughness", "metallic")), {"tile": 8}, {"zoom": 3, "panX": 0.7}):
        img = canvas(page, **dict(FLASH_VIEW, size=128, **state))
        want_blank = state.get("map") == "metallic"  # a dielectric: metallic is 0 everywhere
        assert (img.max() < 0.01) if want_blank else img.std() > 0.01, state
    assert page.errors == []


@pytest.mark.slow
def test_environment_light_draws(page):
    """The room environment (prefiltered on first use: about 15 s on a software GPU, instant on a real one)."""
    img = canvas(page, **dict(FLASH_VIEW, size=128, light="environment"))
    assert img.std() > 0.01 and page.errors == []


def test_map_views_show_the_stored_maps(page, material):
    """A map view, one tile seen orthographically at the material's size, is the PNG as stored (albedo in sRGB
    as in albedo.png, the linear maps as their raw values)."""
    from PIL import Image

    for name, file in (("albedo", "albedo.png"), ("normal", "normal.png"), ("roughness", "roughness.png")):
        img = canvas(page, **dict(FLASH_VIEW, size=128, camera="orthographic", map=name))
        ref = np.asarray(Image.open(material / file).convert("RGB"), np.float64) / 255
        assert np.abs(img - ref).mean() < 0.01, name


def test_flash_view_matches_tilegen_render(page, material, tmp_path, mi):
    """The viewer's flash view (camera and co-located light of scenes/flash.xml) against `tilegen render`: mean
    colour per channel within 5 %, highlight peak within 2 % of the side, for the flash and a moved light."""
    for light, view in (("point", FLASH_VIEW), ("moved", MOVED_VIEW)):
        ref = mitsuba_render(material, tmp_path / f"{light}.exr", 128, light)
        page.evaluate("s => tilegenViewer.set(s)", {"size": 128})
        r = compare_flash(page, ref, view)
        assert np.abs(r["mean_rel"]).max() < 0.05, (light, r["mean_rel"])
        assert r["peak_offset"] <= 0.02, (light, r["peak_offset"])


def test_pointer_moves_the_highlight(page):
    """Real pointer events: the point light follows the pointer, and so does the brightest region."""
    canvas(page, **dict(FLASH_VIEW, light="pointer", tile=4, height=1.5, size=256))
    box = page.locator("#tg-canvas").bounding_box()
    centres = {}
    for fx, fy in ((0.2, 0.5), (0.8, 0.5), (0.5, 0.2), (0.5, 0.8)):
        page.mouse.move(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
        centres[(fx, fy)] = bright_centre(canvas(page))
    (xl, _), (xr, _) = centres[(0.2, 0.5)], centres[(0.8, 0.5)]
    (_, yt), (_, yb) = centres[(0.5, 0.2)], centres[(0.5, 0.8)]
    assert xl < 0.4 and xr > 0.6 and xr - xl > 0.3, centres
    assert yt < 0.4 and yb > 0.6 and yb - yt > 0.3, centres
    page.mouse.move(0, 0)


def _seam_score(img: np.ndarray, path: Path) -> float:
    from PIL import Image

    Image.fromarray(np.round(img * 255).astype(np.uint8)).save(path)
    out = subprocess.run([sys.executable, str(SEAM_TOOL), str(path)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)[str(path)]


def test_tiled_view_has_no_visible_seam(page, tmp_path):
    """A top-down, evenly lit orthographic 4x4 view, cropped to whole tiles, scores <= 1.2 with seam.py."""
    if not SEAM_TOOL.is_file():
        pytest.skip(f"{SEAM_TOOL} is not present")
    img = canvas(page, **dict(FLASH_VIEW, camera="orthographic", light="sun", elevation=90, tile=4, size=512))
    t = img.shape[0] // 4
    scores = {"4x4": _seam_score(img, tmp_path / "full.png"),
              "3x3 from tile (1, 1)": _seam_score(img[t:, t:], tmp_path / "crop.png")}
    assert max(scores.values()) <= 1.2, scores


def test_capture_page_shows_the_photo_beside_the_rerender_with_its_light_scale(browser, tmp_path):
    """A capture folder: the photo and the re-render under the capture light, the light scale applied (the
    re-render's mean is that of the built-in flash renderer at that light scale)."""
    from tilegen_mi.maps import load_material, save_image
    from tilegen_mi.maps.color import tonemap
    from tilegen_mi.render import render_flash
    from tilegen_mi.view import write_viewer

    cap = tmp_path / "cap"
    _procedural(cap / "material", "stone", 64)
    mat = load_material(cap / "material")
    save_image(cap / "target.png", tonemap(render_flash(mat, 0.5)))
    (cap / "run.json").write_text(json.dumps({"light_scale": 0.5, "capture_size": 64}))
    pg = browser.open(write_viewer(cap), "size=128&dpr=1")
    assert pg.errors == [] and pg.evaluate("document.querySelector('#tg-capture img').naturalWidth") == 64
    shown = srgb_to_linear(canvas(pg, "capture"))
    with torch.no_grad():
        want = render_flash(mat, 0.5).clamp(0, 1)[0].permute(1, 2, 0).numpy()
    assert abs(shown.mean() / want.mean() - 1) < 0.05, (shown.mean(), want.mean())
    pg.close()


@pytest.mark.slow
@pytest.mark.parametrize("cls", CLASSES)
def test_flash_view_matches_tilegen_render_per_class(browser, cls, tmp_path, mi):
    """One material per class from the shipped models (256 px), flash and moved light, both limits."""
    from tilegen_mi.generate import generate
    from tilegen_mi.maps import save_material
    from tilegen_mi.nets import load_generator
    from tilegen_mi.view import write_viewer

    G, _ = load_generator(cls)
    _, x, _ = next(generate(G, [0], size=256, procedural_class=cls))
    folder = save_material(G.to_material(x), tmp_path / cls)
    pg = browser.open(write_viewer(folder), "size=256&dpr=1")
    for light, view in (("point", FLASH_VIEW), ("moved", MOVED_VIEW)):
        r = compare_flash(pg, mitsuba_render(folder, tmp_path / f"{light}.exr", 256, light), view)
        assert np.abs(r["mean_rel"]).max() < 0.05 and r["peak_offset"] <= 0.02, (cls, light, r["mean_rel"])
    assert pg.errors == []
    pg.close()


# ------------------------------------------------------------------------------------------------
# the files (no browser)
# ------------------------------------------------------------------------------------------------
def test_page_is_self_contained(material, tmp_path):
    from tilegen_mi.view import BUNDLE, write_viewer

    text = write_viewer(material, tmp_path / "v.html", tile=2).read_text()
    assert "<script src" not in text and "<link" not in text and 'type="module"' not in text
    data = json.loads(text.split('<script type="application/json" id="tilegen-data">', 1)[1].split("</script>")[0])
    assert data["tile"] == 2 and set(data["maps"]) == {"albedo", "orm", "normal", "height"}
    assert all(v.startswith("data:image/png;base64,") for v in data["maps"].values())
    assert (BUNDLE.parent / "three.LICENSE").is_file() and "three 0.187.0" in (BUNDLE.parent / "VERSIONS").read_text()


def test_view_command_writes_beside_the_material(material, capsys):
    from tilegen_mi.cli import main

    assert main(["view", str(material)]) == 0
    assert Path(capsys.readouterr().out.strip()) == (material / "viewer.html").resolve()


def test_material_folder_rewrite_keeps_no_stale_page_owner(material):
    """viewer.html is a preview file the generate/edit/capture outputs own (replaced with them)."""
    from tilegen_mi.output import KINDS

    assert KINDS["edit"].owned("viewer.html") and KINDS["capture"].owned("viewer.html")
