"""Several photos that the capture fits: the pixel-aligned multi-photo loss, the coarse-to-fine refinement
(tileable and aligned outputs), its record in run.json and what `tilegen edit` says about it."""
import json

import pytest
import torch

from tilegen_mi.capture.multi import MultiPhotoLoss, capture_multi
from tilegen_mi.capture.options import REFINE_LR, REFINE_MULTI
from tilegen_mi.capture.params import CoarseToFine, torus_upsample
from tilegen_mi.features import get_extractor
from tilegen_mi.maps.color import tonemap
from tilegen_mi.render.rectified import RectifiedRenderer

from test_edit_scenes import _capture, files  # noqa: F401  (the module fixture of tiny generators and a photo)
from test_multi import VIEWS, one_thread, smooth_test_material  # noqa: F401  (one_thread: a fixture)
from test_capture import _tiny


@pytest.fixture(scope="module")
def photos3():
    m = smooth_test_material(32, 3, metallic=False)
    with torch.no_grad():
        return tonemap(RectifiedRenderer(VIEWS[:3])(m))


def test_aligned_multi_photo_loss_sees_pixels_the_style_loss_does_not(photos3):
    ex = get_extractor()
    moved = torch.roll(photos3, (5, 7), (2, 3))  # the same statistics, other pixels
    aligned = MultiPhotoLoss(photos3, ex, 0.1, aligned=True)
    style = MultiPhotoLoss(photos3, ex, 0.1)
    assert float(aligned(photos3)["total"].max()) == 0.0
    a, s = aligned(moved)["total"], style(moved)["total"]
    assert (a > 0.02).all() and (a > 3 * s).all()  # per pixel, a moved image is far off; in style, it is not


@pytest.mark.parametrize("factor", [2, 4])
def test_torus_upsampling_keeps_maps_periodic(factor):
    x = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(factor))
    up = torus_upsample(x, factor)
    assert up.shape[-1] == 8 * factor
    # shifting the coarse map by one texel shifts the fine one by `factor` pixels, wrap-around included
    assert torch.allclose(torus_upsample(torch.roll(x, (1, 3), (2, 3)), factor),
                          torch.roll(up, (factor, 3 * factor), (2, 3)), atol=1e-6)
    assert torch.allclose(up.mean((2, 3)), x.mean((2, 3)), atol=1e-5)


def test_coarse_to_fine_levels_start_where_the_previous_level_ended():
    maps = torch.rand(1, 5, 16, 16, generator=torch.Generator().manual_seed(0)) * 0.9 + 0.05
    p = CoarseToFine(maps)
    assert torch.allclose(p.maps(), maps, atol=1e-5)
    p.level(4)
    with torch.no_grad():
        p.delta += torch.randn(p.delta.shape)
    before = p.maps().detach()
    p.level(8)
    assert p.delta.shape[-1] == 8 and float(p.delta.detach().abs().max()) == 0.0
    assert torch.allclose(p.maps(), before, atol=1e-6)


@pytest.mark.parametrize("output", ["tileable", "aligned"])
def test_several_photos_refine_by_default_and_record_it(photos3, output, one_thread):
    res = capture_multi(photos3, VIEWS[:3], "stone", generator=_tiny("stone"), size=32, steps=2, refine=6,
                        renderer="builtin", progress=False, output=output)
    stages = [h["stage"] for h in res.history]
    assert stages == ["gan"] * 2 + ["refine"] * 6
    shifted = [h["shifted"] for h in res.history if h["stage"] == "refine"]
    assert all(shifted) if output == "tileable" else not any(shifted)  # aligned: registered, never rolled
    ref = res.final["refinement"]
    assert ref["output"] == output and ref["levels"] == [8, 16, 32] and ref["tileable"] == (output == "tileable")
    assert ref["lr"] == REFINE_LR[output] == res.options.refine_lr  # the output's default, resolved and recorded
    assert res.material.meta["refinement"] == ref and max(ref["mean_change"].values()) > 0
    default = capture_multi(photos3[:2], VIEWS[:2], "stone", generator=_tiny("stone"), size=32, steps=5,
                            renderer="builtin", progress=False, options=None, refine_levels=1)
    n = round(REFINE_MULTI * 5)
    assert n > 0 and default.options.refine == n and default.final["refinement"]["steps"] == n


def test_edit_of_a_refined_capture_says_it_regenerates_the_gan_material(files, tmp_path, capsys):  # noqa: F811
    from tilegen_mi.cli import main

    plain = _capture(files, tmp_path / "plain", "stone")
    refined = _capture(files, tmp_path / "refined", "stone", "--refine", "3")
    run = json.loads((refined / "run.json").read_text())
    assert run["final"]["refinement"]["steps"] == 3 and run["options"]["refine"] == 3
    assert json.loads((plain / "run.json").read_text())["final"].get("refinement") is None
    capsys.readouterr()
    assert main(["edit", str(refined), "--no-tiled", "--out", str(tmp_path / "e_ref")]) == 0
    err = capsys.readouterr().err
    assert "without that refinement" in err
    assert "without" in json.loads((tmp_path / "e_ref" / "edit.json").read_text())["regenerates"]
    assert main(["edit", str(plain), "--no-tiled", "--out", str(tmp_path / "e_plain")]) == 0
    assert "refinement" not in capsys.readouterr().err
    assert json.loads((tmp_path / "e_plain" / "edit.json").read_text())["regenerates"] == "the captured material"


@pytest.mark.parametrize("aligned", [False, True])
def test_batched_multi_photo_loss_equals_each_photos_own_loss(photos3, aligned):
    from tilegen_mi.capture.losses import CaptureLoss, pixel_loss

    ex = get_extractor()
    imgs = (photos3 + 0.1 * torch.rand(photos3.shape, generator=torch.Generator().manual_seed(1))).clamp(0, 1)
    got = MultiPhotoLoss(photos3, ex, 0.1, aligned=aligned)(imgs)
    for v in range(3):
        t = photos3[v:v + 1]
        own = (pixel_loss(t, ex) if aligned else CaptureLoss(t, ex, l1_weight=0.1))(imgs[v:v + 1])
        for k in ("total", "style", "l1"):
            assert torch.allclose(got[k][v], own[k][0], rtol=1e-4, atol=1e-7), (k, v)
