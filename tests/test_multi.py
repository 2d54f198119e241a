"""Multi-photo capture: photo geometries, rectified rendering (Mitsuba vs built-in), the capture views hook,
``tilegen validate`` and a MaterialGAN-layout round trip."""
from __future__ import annotations

import json
import math

import pytest
import torch

from tilegen_mi.capture.views import (View, flash_view, load_capture_folder, view_from_scene, views_from_params,
                                      write_capture_folder)
from tilegen_mi.errors import InputError, InputFileNotFound
from tilegen_mi.maps.color import tonemap
from tilegen_mi.render.builtin import render_flash
from tilegen_mi.render.crosscheck import GRAD_MAPS, periodic_field, relative_difference, smooth_test_material
from tilegen_mi.render.rectified import RectifiedMitsubaRenderer, RectifiedRenderer

I0 = 16 * math.pi
VIEWS = [flash_view(), View((1.2, 0.4, 3.6), (1.5, 0.4, 3.6), I0, name="b"),
         View((-0.8, -1.0, 3.8), (-0.5, -1.0, 3.8), 40.0, name="c")]


def test_materialgan_params_are_converted_to_plane_units(tmp_path):
    p = tmp_path / "parameters.json"
    p.write_text(json.dumps({"image_size": 20.0, "camera_pos": [0, 0, 20.0],
                             "light_pos": [[0, 0, 20.0], [5.0, 0, 20.0]], "light_pow": 1000.0}))
    v = views_from_params(p)
    assert len(v) == 2 and v[0].camera_pos == (0.0, 0.0, 4.0) and v[1].light == (1.0, 0.0, 4.0)
    assert v[0].intensity == pytest.approx(1000.0 * (4 / 20) ** 2)  # I / d^2 unchanged
    p.write_text(json.dumps({"image_size": 20.0, "light_pos": [[0, 0, 20.0]], "camera_pos": [[0, 0, 1], [0, 0, 2]]}))
    with pytest.raises(InputError, match="camera_pos"):
        views_from_params(p)
    p.write_text(json.dumps({"light_pos": [[0, 0, 20.0]]}))
    with pytest.raises(InputError, match="image_size"):
        views_from_params(p)
    with pytest.raises(InputFileNotFound):
        views_from_params(tmp_path / "nope.json")


def test_capture_folder_round_trip(tmp_path):
    imgs = [torch.full((1, 3, 8, 8), 0.1 * (k + 1)) for k in range(3)]
    write_capture_folder(tmp_path / "f", imgs, VIEWS, image_size_cm=17.0)
    paths, views = load_capture_folder(tmp_path / "f")
    assert [p.name for p in paths] == ["00.png", "01.png", "02.png"]
    for a, b in zip(views, VIEWS):
        assert a.camera_pos == pytest.approx(b.camera_pos) and a.light == pytest.approx(b.light)
        assert a.intensity == pytest.approx(b.intensity)


def test_view_from_scene_reads_camera_and_point_light(mi):
    from tilegen_mi.render.scenes import resolve_scene

    v = view_from_scene(resolve_scene("flash"), light="moved")
    assert v.camera_pos == pytest.approx((0, 0, 4)) and v.light == pytest.approx((1, 1, 4))
    assert v.intensity == pytest.approx((I0,) * 3, rel=1e-5)


def test_rectified_mitsuba_matches_builtin_images_and_gradients(mi):
    """Mean relative difference <= 1 % per view and gradient cosine >= 0.9 per map (as tilegen crosscheck)."""
    res = 32
    base = smooth_test_material(res, 0)
    rb, rm = RectifiedRenderer(VIEWS), RectifiedMitsubaRenderer(VIEWS)
    with torch.no_grad():
        a, b = rb(base), rm(base)
    for v in range(len(VIEWS)):
        assert relative_difference(b[v:v + 1], a[v:v + 1])["mean"] <= 0.01
    g = torch.Generator().manual_seed(1)
    w = torch.cat([periodic_field(res, g) for _ in range(3 * len(VIEWS))], 1).view(len(VIEWS), 3, res, res) + 0.5

    def grads(r):
        leaves = {k: v.detach().clone().requires_grad_(True) for k, v in base.maps().items()}
        ls = torch.ones(len(VIEWS), requires_grad=True)
        (r(base.replace(**leaves), light_scale=ls) * w).sum().backward()
        return {**{k: t.grad for k, t in leaves.items()}, "light_scale": ls.grad}

    ga, gm = grads(rb), grads(rm)
    for k in GRAD_MAPS:
        cos = torch.nn.functional.cosine_similarity(ga[k].flatten(), gm[k].flatten(), dim=0)
        assert cos >= 0.9, (k, float(cos))
    assert torch.allclose(gm["light_scale"], ga["light_scale"], rtol=1e-3)


def test_colocated_view_reproduces_the_flash_renderer(mi):
    from tilegen_mi.render import MitsubaRenderer

    m = smooth_test_material(64, 2)  # the flash scene integrates each pixel's footprint: <1 % at 64 px
    with torch.no_grad():
        rect_b = RectifiedRenderer(flash_view())(m)
        rect_m = RectifiedMitsubaRenderer(flash_view())(m)
        flash_m = MitsubaRenderer("flash", res=64, spp=64)(m)
    assert torch.equal(rect_b, render_flash(m))
    assert relative_difference(rect_m, flash_m)["mean"] <= 0.01


def test_multi_capture_sums_over_photos_and_fits_exposure(one_thread):
    from tilegen_mi.capture.multi import capture_multi

    m = smooth_test_material(32, 3, metallic=False)
    with torch.no_grad():
        photos = tonemap(RectifiedRenderer(VIEWS[:2])(m) * torch.tensor([1.0, 0.7]).view(2, 1, 1, 1))
    res = capture_multi(photos, VIEWS[:2], "stone", method="pixel", size=32, steps=5, lr=0.05, renderer="builtin",
                        progress=False)
    assert res.render.shape == (2, 3, 32, 32) and res.target.shape == (2, 3, 32, 32)
    assert res.history[-1]["total"] < res.history[0]["total"]
    gains = res.material.meta["exposure_gains"]
    assert gains[0] == 1.0 and gains[1] < 1.0  # the darker second photo pulls its gain down
    assert len(res.final["per_photo_style"]) == 2


@pytest.fixture()
def one_thread():
    """One torch thread: on a loaded 2-core machine the capture steps are many times faster than with two."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _flat(mat):
    return mat.replace(albedo=torch.full_like(mat.albedo, 0.5), roughness=torch.full_like(mat.roughness, 0.5),
                       height=torch.zeros_like(mat.height))


def test_materialgan_folder_capture_recovers_material_on_left_out_image(mi, tmp_path, capsys, one_thread):
    """A procedural stone rendered (principled BSDF) in a 3-image MaterialGAN folder; capture images 0 and 1
    (per-pixel, Mitsuba rectified renderer in the loop), validate on image 2: mean-colour error <= 0.05 and
    below that of a flat grey material, style distance below the flat material's."""
    from tilegen_mi.cli import main
    from tilegen_mi.data import sample_material
    from tilegen_mi.capture.validate import compare_images

    gt, _ = sample_material("stone", 9001, 32)
    with torch.no_grad():
        photos = tonemap(RectifiedMitsubaRenderer(VIEWS, bsdf="principled")(gt))
    write_capture_folder(tmp_path / "mgan", [photos[k:k + 1] for k in range(3)], VIEWS)
    out = tmp_path / "cap"
    rc = main(["capture", str(tmp_path / "mgan"), "--class", "stone", "--method", "pixel", "--size", "32",
               "--steps", "15", "--lr", "0.1", "--leave-out", "2", "--no-tiled", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "validation" / "validate.json").read_text())
    assert (out / "validation" / "validate.png").is_file() and (out / "views.png").is_file()
    with torch.no_grad():
        flat = compare_images(tonemap(RectifiedRenderer(VIEWS[2])(_flat(gt))), photos[2:3])
    assert rep["pixel_aligned"] and rep["mean_colour_error"] <= 0.05
    assert rep["mean_colour_error"] < flat["mean_colour_error"] and rep["style_distance"] < flat["style_distance"]
    # the same check through `tilegen validate`
    rc = main(["validate", str(out), str(tmp_path / "mgan" / "02.png"), "--params",
               str(tmp_path / "mgan" / "parameters.json"), "--index", "2", "--out", str(tmp_path / "val")])
    assert rc == 0
    rep2 = json.loads((tmp_path / "val" / "validate.json").read_text())
    assert rep2["style_distance"] == pytest.approx(rep["style_distance"], rel=1e-3)


def test_cli_geometry_errors_are_one_line(tmp_path, capsys):
    from tilegen_mi.cli import main
    from tilegen_mi.maps import save_image

    for k in range(2):
        save_image(tmp_path / f"{k}.png", torch.full((1, 3, 16, 16), 0.5))
    base = ["capture", str(tmp_path / "0.png"), str(tmp_path / "1.png"), "--class", "stone", "--method", "pixel",
            "--size", "16", "--steps", "1", "--out", str(tmp_path / "o")]
    assert main(base + ["--scene", str(tmp_path / "a.xml")]) == 2
    assert "one scene per photo" in capsys.readouterr().err
    assert main(base + ["--params", str(tmp_path / "missing.json")]) == 2
    assert "--params" in capsys.readouterr().err
    assert main(["validate", str(tmp_path), str(tmp_path / "0.png"), "--params", str(tmp_path / "p.json")]) == 2
    assert "--index" in capsys.readouterr().err


def test_pattern_contrast_finds_the_shift_and_the_ratio():
    from tilegen_mi.capture.validate import contrast_kept, pattern_contrast
    from tilegen_mi.data import sample_material

    _, pat = sample_material("tile", 3, res=64)
    img = (0.2 + 0.6 * torch.roll(pat, (3, -5), (2, 3))).repeat(1, 3, 1, 1)
    c = pattern_contrast(img, pat)
    assert c["shift"] == [3, -5] and c["contrast"] == pytest.approx(0.8 / 0.2, rel=1e-4)
    inv = pattern_contrast(1.0 - img, pat)  # dark bricks, light grout: contrast below 1, same shift
    assert inv["shift"] == [3, -5] and inv["contrast"] < 1
    assert contrast_kept(0.66, 0.5) and not contrast_kept(0.66, 1.93) and not contrast_kept(2.0, 3.5)


def test_multi_photo_tile_capture_starts_from_the_best_latent_scored_over_every_photo(one_thread):
    """The tile default (best-of start) scores each candidate against all photos; the region term, a one-photo
    term, stays off without a notice."""
    from tilegen_mi.capture.multi import capture_multi
    from tilegen_mi.data import sample_material
    from tilegen_mi.nets import GeneratorConfig, TileGenerator

    torch.manual_seed(0)
    G = TileGenerator(GeneratorConfig(res=32, start_res=8, enc_bottom=4, z_dim=16, w_dim=16, map_layers=2,
                                      channel_base=256, channel_max=16, conditional=True, out_channels=5,
                                      material_class="tile", height_scale=0.6)).eval()
    m, pat = sample_material("tile", 5, res=32)
    with torch.no_grad():
        photos = tonemap(RectifiedRenderer(VIEWS[:2])(m))
    res = capture_multi(photos, VIEWS[:2], "tile", pattern=pat, generator=G, size=32, steps=0, refine=0,
                        renderer="builtin", progress=False, init_candidates=3)
    sel = res.final["init_selection"]
    assert sel["candidates"] == 4 and sel["chosen"] == min(range(4), key=sel["losses"].__getitem__)
    assert res.final["total"] == pytest.approx(sel["losses"][sel["chosen"]], rel=1e-3)
    assert "region_term" not in res.final and not any("region_weight ignored" in e for e in res.events)
