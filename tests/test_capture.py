"""Capture: end-to-end runs on tiny models, bad inputs, NaN handling, atomic outputs."""
import json
import math
import warnings
from pathlib import Path

import pytest
import torch

from tilegen_mi.tiling import seam_ratio

from tilegen_mi import capture as opt
from tilegen_mi.capture.target import flash_falloff, highlight_leakage, photo_like_target
from tilegen_mi.errors import CaptureDiverged, OutputError
from tilegen_mi.maps.images import save_image
from tilegen_mi.nets import GeneratorConfig, TileGenerator, save_generator

SIZE = 32


def _tiny(cls):
    torch.manual_seed(0)
    cond = cls in ("tile", "leather")
    cfg = GeneratorConfig(res=32, start_res=8, enc_bottom=4, z_dim=16, w_dim=16, map_layers=2, channel_base=256,
                          channel_max=16, spatial_latent=0 if cond else 4, conditional=cond,
                          out_channels=6 if cls == "metal" else 5, material_class=cls, height_scale=0.6)
    return TileGenerator(cfg).eval()


@pytest.fixture(scope="module")
def tile_G():
    return _tiny("tile")


@pytest.fixture(scope="module")
def stone_G():
    return _tiny("stone")


@pytest.fixture(scope="module")
def tile_target():
    return photo_like_target("tile", 3, res=SIZE)


@pytest.fixture(scope="module")
def stone_target():
    return photo_like_target("stone", 4, res=SIZE)


def test_photo_like_target_is_deterministic_and_not_tileable():
    a = photo_like_target("stone", 11, res=64)
    b = photo_like_target("stone", 11, res=64)
    assert torch.equal(a.photo, b.photo)
    assert a.photo.shape == (1, 3, 64, 64) and 0 <= float(a.photo.min()) and float(a.photo.max()) <= 1
    assert torch.allclose(a.photo * 255, torch.round(a.photo * 255), atol=1e-4)  # 8-bit
    # a window of a larger periodic material (period 1.5x the photo): its opposite edges do not meet
    from tilegen_mi.data import sample_material

    big, _ = sample_material("stone", 11, res=a.meta["period"])
    assert a.meta["period"] == 96
    oy, ox = a.meta["offset"]
    assert torch.equal(a.material.albedo, big.roll(-oy, -ox).albedo[..., :64, :64])
    t = photo_like_target("tile", 11, res=64)
    assert t.pattern.shape == (1, 1, 64, 64)


def test_highlight_leakage_detects_baked_flash():
    f = flash_falloff(64)
    clean = torch.full((1, 3, 64, 64), 0.4) + 0.05 * torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    assert abs(highlight_leakage(clean, f)) < 0.2
    assert highlight_leakage(clean * (0.5 + f), f) > 0.8


def test_leakage_amplitude_is_the_size_of_the_baked_light():
    """An albedo brightened by a fraction ``a`` of itself toward the flash gives amplitude a / (1 + a * mean),
    whatever its scale; an albedo darkened toward the flash gives the opposite sign; an almost uniform albedo
    with an invisible gradient correlates strongly with the falloff but has an amplitude near 0."""
    from tilegen_mi.capture.target import leakage_amplitude

    f = flash_falloff(64)
    fn = (f - f.min()) / (f.max() - f.min())
    g = torch.Generator().manual_seed(2)
    base = 0.3 + 0.1 * torch.rand(1, 3, 64, 64, generator=g)
    for a in (0.2, 0.05):
        lit = 0.4 * (1 + a * fn).expand(1, 3, 64, 64)
        assert leakage_amplitude(lit, f) == pytest.approx(a / (1 + a * float(fn.mean())), rel=1e-5)
        assert leakage_amplitude(7.0 * lit, f) == pytest.approx(leakage_amplitude(lit, f), rel=1e-6)
    assert abs(leakage_amplitude(base, f)) < 0.02
    assert leakage_amplitude(base * (1 + 0.3 * fn), f) > 0.15 > -0.15 > leakage_amplitude(base * (1 - 0.3 * fn), f)
    faint = 0.4 * (1 + 1e-4 * fn).expand(1, 3, 64, 64)
    assert highlight_leakage(faint, f) > 0.9 and abs(leakage_amplitude(faint, f)) < 2e-4


def test_leakage_measures_give_the_placement_average_only_for_a_periodic_material_of_the_photos_size():
    """``leakage_measures`` rounds the correlation and amplitude of the photo's window and adds the placement
    average only where the material is periodic and exactly the photo's size (its shifts are its placements)."""
    from tilegen_mi.capture.target import leakage_amplitude, leakage_measures, placement_leakage, placement_leakage_z

    g = torch.Generator().manual_seed(3)
    albedo = 0.2 + 0.5 * torch.rand(1, 3, 64, 64, generator=g)
    m = leakage_measures(albedo, 64)
    assert m["leakage"] == round(highlight_leakage(albedo), 4)
    assert m["leakage_amplitude"] == round(leakage_amplitude(albedo), 4)
    assert m["leakage_placement"] == round(placement_leakage(albedo), 4)
    assert m["leakage_z"] == round(placement_leakage_z(albedo), 2)
    assert set(leakage_measures(albedo, 64, periodic=False)) == {"leakage", "leakage_amplitude"}
    larger = leakage_measures(albedo.repeat(1, 1, 2, 2), 64)
    assert "leakage_placement" not in larger and "leakage_z" not in larger and larger["leakage"] == m["leakage"]


def test_placement_leakage_ignores_where_a_periodic_albedo_sits():
    """The placement-averaged leakage is the same for every shift of the albedo on its grid, never below
    the smallest and never above the largest leakage of the shifts, and small for fine-grained albedo."""
    from tilegen_mi.capture.target import placement_leakage

    f = flash_falloff(64)
    g = torch.Generator().manual_seed(1)
    blobs = torch.nn.functional.interpolate(torch.rand(1, 3, 4, 4, generator=g), size=64, mode="bicubic",
                                            align_corners=False).clamp(0, 1)
    vals = [placement_leakage(torch.roll(blobs, (dy, dx), (2, 3)), f, step=16) for dy, dx in ((0, 0), (16, 48), (32, 16))]
    assert max(vals) - min(vals) < 1e-6
    each = [abs(highlight_leakage(torch.roll(blobs, (dy, dx), (2, 3)), f)) for dy in range(0, 64, 16) for dx in range(0, 64, 16)]
    assert min(each) - 1e-9 <= vals[0] <= max(each) + 1e-9 and max(each) > min(each)
    fine = 0.4 + 0.05 * torch.rand(1, 3, 64, 64, generator=g)
    assert placement_leakage(fine, f, step=16) < 0.5 * vals[0]
    with pytest.raises(ValueError, match="step"):
        placement_leakage(fine, f, step=0)


def test_placement_leakage_z_puts_baked_light_in_the_tail_and_chance_in_the_middle():
    """A pure bake (the falloff itself) scores about 2.1 among its shifts; light baked into a structured
    periodic albedo at its final placement scores toward it (positive when brightened toward the flash,
    negative when darkened); the scores of all shifts of an unbaked albedo have mean 0; the score ignores the
    albedo's scale; a uniform albedo scores 0."""
    from tilegen_mi.capture.target import placement_leakage_z

    f = flash_falloff(64)
    fn = (f - f.min()) / (f.max() - f.min())
    g = torch.Generator().manual_seed(4)
    blobs = 0.3 + 0.4 * torch.nn.functional.interpolate(torch.rand(1, 3, 4, 4, generator=g), size=64, mode="bicubic",
                                                        align_corners=False).clamp(0, 1)
    pure = placement_leakage_z(f.expand(1, 3, 64, 64), f, step=8)
    assert pure == pytest.approx(2.11, abs=0.02)
    assert pure > placement_leakage_z(blobs * (1 + fn), f, step=8) > 1.5
    assert -pure < placement_leakage_z(blobs * (1 - 0.4 * fn), f, step=8) < -1.5
    scores = [placement_leakage_z(torch.roll(blobs, (dy, dx), (2, 3)), f, step=16)
              for dy in range(0, 64, 16) for dx in range(0, 64, 16)]
    assert abs(sum(scores) / len(scores)) < 1e-6 and max(scores) > 0.5 > -0.5 > min(scores)
    assert placement_leakage_z(5.0 * blobs, f, step=16) == pytest.approx(scores[0], abs=1e-6)
    assert placement_leakage_z(torch.full((1, 3, 64, 64), 0.4), f) == 0.0
    with pytest.raises(ValueError, match="step"):
        placement_leakage_z(blobs, f, step=0)


def test_short_gan_capture_lowers_loss_mitsuba(mi, tile_G, tile_target):
    res = opt.capture(tile_target.photo, "tile", pattern=tile_target.pattern, generator=tile_G, steps=14, size=SIZE,
                      renderer="mitsuba", spp=4, progress=False, seed=1)
    first = res.history[0]["total"]
    assert res.final["total"] < first
    assert res.material.size == (SIZE, SIZE) and res.render.shape == (1, 3, SIZE, SIZE)
    assert all(h["shifted"] for h in res.history)  # translated on every step: the loss sees across the border
    assert res.latent["ws"].shape == (1, tile_G.num_ws, tile_G.w_dim)
    assert res.height_scale > 0 and res.light_scale > 0
    res.material.validate()
    # exactly tileable: the generator fed 2x2-tiled inputs reproduces the 2x2-tiled maps
    assert res.final["periodicity_error"] < 1e-5
    assert opt.periodicity_error(tile_G, res.latent, res.pattern) == pytest.approx(res.final["periodicity_error"])
    assert seam_ratio(res.material.albedo) < 1.6


@pytest.mark.parametrize("method", ["gan", "pixel"])
def test_short_capture_lowers_loss_builtin(stone_G, stone_target, method):
    res = opt.capture(stone_target.photo, "stone", generator=stone_G if method == "gan" else None, steps=12,
                      size=SIZE, renderer="builtin", method=method, progress=False, embed_steps=20)
    assert res.final["total"] < res.history[0]["total"]
    assert res.options.init == ("embed" if method == "gan" else None)
    assert res.material.metallic is None


def test_larger_pattern_gives_larger_material(tile_G):
    t = photo_like_target("tile", 5, res=SIZE, pattern_res=2 * SIZE)
    res = opt.capture(t.photo, "tile", pattern=t.pattern, generator=tile_G, steps=2, size=SIZE,
                      renderer="builtin", progress=False)
    assert res.material.size == (2 * SIZE, 2 * SIZE)
    assert res.render.shape[-1] == SIZE  # the photo-sized window is what is rendered
    res2 = opt.capture(photo_like_target("stone", 1, res=SIZE).photo, "stone", generator=_tiny("stone"),
                       steps=1, size=SIZE, scale=2, renderer="builtin", progress=False, init="mean")
    assert res2.material.size == (2 * SIZE, 2 * SIZE)


def test_capture_argument_errors(tile_G, stone_G, tile_target):
    p = tile_target.photo
    with pytest.raises(ValueError, match="conditional"):
        opt.capture(p, "tile", generator=tile_G, steps=1, size=SIZE, renderer="builtin", progress=False)
    with pytest.raises(ValueError, match="'stone' model"):
        opt.capture(p, "tile", pattern=tile_target.pattern, generator=stone_G, steps=1, size=SIZE,
                    renderer="builtin", progress=False)
    with pytest.raises(ValueError, match="square"):
        opt.capture(p[..., :, :20], "stone", generator=stone_G, steps=1, size=SIZE, renderer="builtin")
    with pytest.raises(ValueError, match="smaller"):
        opt.capture(p, "tile", pattern=tile_target.pattern[..., :16, :16], generator=tile_G, steps=1, size=SIZE,
                    renderer="builtin", progress=False)
    with pytest.raises(ValueError, match="method"):
        opt.capture(p, "stone", method="magic")
    with pytest.raises(ValueError, match="Mitsuba"):
        opt.capture(p, "stone", renderer="builtin", scene="my.xml")
    with pytest.raises(ValueError, match="l1_weight"):
        opt.capture(p, "stone", l1_weight=-1.0)
    with pytest.raises(ValueError, match="extractor must be one of"):
        opt.capture(p, "stone", extractor="vgg16")


class _NaNRenderer:
    """Built-in renderer that returns NaN on chosen calls (to exercise the roll-back)."""

    def __init__(self, bad_calls):
        from tilegen_mi.render import get_renderer

        self.inner = get_renderer("builtin")
        self.bad = set(bad_calls)
        self.calls = 0

    def __call__(self, material, seed=None, light_scale=1.0):
        img = self.inner(material, seed=seed, light_scale=light_scale)
        self.calls += 1
        return img * float("nan") if (self.calls - 1) in self.bad else img


def test_nan_rolls_back_and_halves_lr(stone_G, stone_target):
    r = _NaNRenderer({2})
    res = opt.capture(stone_target.photo, "stone", generator=stone_G, steps=5, size=SIZE, renderer=r,
                      progress=False, embed_steps=2)
    assert any("rolled back" in e for e in res.events)
    assert res.history[2]["ok"] is False and res.history[3]["lr"] == pytest.approx(0.01)
    assert torch.isfinite(res.material.albedo).all()


def test_persistent_nan_stops_with_clear_error(stone_G, stone_target):
    with pytest.raises(CaptureDiverged, match="diverged"):
        opt.capture(stone_target.photo, "stone", generator=stone_G, steps=10, size=SIZE,
                    renderer=_NaNRenderer(range(100)), progress=False, embed_steps=2, max_rollbacks=2)


# ---------------------------------------------------------------------------------------------
# files: inputs, CLI, atomic outputs
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory, tile_G, stone_G, tile_target):
    d = tmp_path_factory.mktemp("capfiles")
    save_image(d / "photo.png", tile_target.photo)
    save_image(d / "pattern.png", tile_target.pattern)
    save_image(d / "pattern2x.png", torch.nn.functional.interpolate(tile_target.pattern, scale_factor=2))
    save_image(d / "pattern_rect.png", tile_target.pattern[..., :, :24])
    save_image(d / "pattern_odd.png", torch.nn.functional.interpolate(tile_target.pattern, size=(48, 48)))
    wide = torch.cat([tile_target.photo, tile_target.photo[..., :16]], -1)  # 48 x 32
    save_image(d / "wide.png", wide)
    raw = (d / "photo.png").read_bytes()
    (d / "truncated.png").write_bytes(raw[: len(raw) // 2])
    save_generator(d / "tile.safetensors", tile_G)
    save_generator(d / "stone.safetensors", stone_G)
    return d


def test_load_inputs_checks(files):
    notes = []
    photo, pattern, info = opt.load_inputs(files / "photo.png", "tile", files / "pattern.png", size=SIZE,
                                           notice=notes.append)
    assert photo.shape == (1, 3, SIZE, SIZE) and pattern.shape == (1, 1, SIZE, SIZE) and not notes
    _, pattern2, info2 = opt.load_inputs(files / "photo.png", "tile", files / "pattern2x.png", size=SIZE)
    assert pattern2.shape[-1] == 2 * SIZE and info2["material_scale"] == 2
    with pytest.raises(ValueError, match="--pattern"):
        opt.load_inputs(files / "photo.png", "tile", None, size=SIZE)
    with pytest.raises(ValueError, match="pattern_rect.png.*square"):
        opt.load_inputs(files / "photo.png", "tile", files / "pattern_rect.png", size=SIZE)
    with pytest.raises(ValueError, match="pattern_odd.png.*integer multiple"):
        opt.load_inputs(files / "photo.png", "tile", files / "pattern_odd.png", size=SIZE)
    with pytest.raises(ValueError, match="truncated.png"):
        opt.load_inputs(files / "truncated.png", "stone", size=SIZE)
    with pytest.raises(FileNotFoundError, match="nope.png"):
        opt.load_inputs(files / "nope.png", "stone", size=SIZE)
    notes = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        photo, _, info = opt.load_inputs(files / "wide.png", "stone", size=SIZE, notice=notes.append)
    assert photo.shape == (1, 3, SIZE, SIZE) and info["cropped"] and "centred 32x32 crop" in notes[0]


def test_cli_capture_end_to_end(mi, files, tmp_path, capsys):
    from tilegen_mi.cli import main

    out = tmp_path / "cap"
    rc = main(["capture", str(files / "wide.png"), "--class", "stone", "--generator", str(files / "stone.safetensors"),
               "--size", str(SIZE), "--steps", "3", "--renderer", "builtin", "--init", "random", "--out", str(out),
               "--l1-weight", "0.25", "--fixed-scales", "--threads", "1"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "not square" in err
    for f in ("target.png", "render.png", "tiled_2x2.png", "loss.png", "report.html", "run.json",
              "material/material.json", "material/albedo.png"):
        assert (out / f).is_file(), f
    rec = json.loads((out / "run.json").read_text())
    assert rec["options"]["steps"] == 3 and rec["seed"] == 0 and len(rec["history"]) == 3
    assert rec["options"]["l1_weight"] == 0.25 and rec["options"]["optimize_scales"] is False
    assert len({h["height_scale"] for h in rec["history"]}) == 1  # fixed scales stay fixed
    assert {"total", "style", "l1", "style_distance"} <= set(rec["final"])
    assert rec["versions"]["mitsuba"] and rec["timings"]["per_step"] > 0
    html = (out / "report.html").read_text()
    assert 'src="tiled_2x2.png"' in html and 'src="material/albedo.png"' in html
    # missing pattern for a conditional class: a clear error, nothing written
    rc = main(["capture", str(files / "photo.png"), "--class", "tile", "--generator", str(files / "tile.safetensors"),
               "--size", str(SIZE), "--steps", "1", "--out", str(tmp_path / "nopat")])
    assert rc == 2 and "--pattern" in capsys.readouterr().err and not (tmp_path / "nopat").exists()


def test_cli_bad_option_or_divergence_is_one_error_line(files, tmp_path, capsys, monkeypatch):
    from tilegen_mi.capture import loop
    from tilegen_mi.cli import main

    base = ["capture", str(files / "photo.png"), "--class", "stone", "--generator", str(files / "stone.safetensors"),
            "--size", str(SIZE), "--renderer", "builtin", "--init", "random"]
    rc = main(base + ["--steps", "-1", "--out", str(tmp_path / "bad")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("tilegen capture: error: steps must be >= 0")
    monkeypatch.setattr(loop, "make_renderer", lambda options, res: _NaNRenderer(range(100)))
    rc = main(base + ["--steps", "6", "--out", str(tmp_path / "nan")])
    err = [e for e in capsys.readouterr().err.strip().splitlines() if "error" in e]
    assert rc == 2 and len(err) == 1 and err[0].startswith("tilegen capture: error: capture diverged")
    assert not (tmp_path / "nan").exists()


def test_run_json_records_the_generator_source(files, tmp_path, stone_target):
    from tilegen_mi.capture import report
    from tilegen_mi.nets import load_generator

    G, _ = load_generator(files / "stone.safetensors")
    assert G.source["path"] == str(files / "stone.safetensors") and len(G.source["sha256"]) == 64
    res = opt.capture(stone_target.photo, "stone", generator=G, steps=1, size=SIZE, renderer="builtin",
                      progress=False, init="mean")
    report.write_outputs(res, tmp_path / "out", tiled=False)
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["generator"] == G.source and res.material.meta["generator"] == G.source["path"]


def test_interrupted_capture_leaves_no_half_written_folder(files, tmp_path, monkeypatch, stone_G, stone_target):
    from tilegen_mi.capture import report

    res = opt.capture(stone_target.photo, "stone", generator=stone_G, steps=2, size=SIZE, renderer="builtin",
                      progress=False, embed_steps=2)
    out = tmp_path / "out"
    report.write_outputs(res, out, tiled=False)
    before = sorted(p.name for p in out.iterdir())

    import tilegen_mi.render as render

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(render, "render_tiled", boom)  # interrupt in the middle of writing
    with pytest.raises(KeyboardInterrupt):
        report.write_outputs(res, out, tiled=True)
    assert sorted(p.name for p in out.iterdir()) == before  # the previous folder is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary leftovers
    new = tmp_path / "new"
    with pytest.raises(KeyboardInterrupt):
        report.write_outputs(res, new, tiled=True)
    assert not new.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    # an interruption during the optimisation never reaches the writer
    def stop(step, rec):
        if step == 1:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        opt.capture(stone_target.photo, "stone", generator=stone_G, steps=5, size=SIZE, renderer="builtin",
                    progress=False, embed_steps=2, callback=stop)
    # a non-empty folder that is not a capture output is never replaced
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "notes.txt").write_text("keep")
    with pytest.raises(OutputError, match="not a previous capture output"):
        report.write_outputs(res, tmp_path / "precious", tiled=False)
    assert (tmp_path / "precious" / "notes.txt").read_text() == "keep"


def test_loss_plot_draws_png(tmp_path):
    from PIL import Image

    from tilegen_mi.capture.report import plot_losses

    hist = [{"step": i, "total": 1.0 / (i + 1), "style": 0.5 / (i + 1), "l1": 0.3, "shifted": i % 2 == 1}
            for i in range(50)]
    p = plot_losses(hist, tmp_path / "loss.png")
    im = Image.open(p)
    assert im.size == (720, 400)
    assert len(set(im.convert("RGB").tobytes())) > 5  # not blank


# ---------------------------------------------------------------------------------------------
# fair baseline, refinement, camera field, boundary band, progress lines
# ---------------------------------------------------------------------------------------------
def test_boundary_band_measures_the_lowest_frequency():
    from tilegen_mi.tiling import band_amplitudes, boundary_band

    flat = torch.full((1, 3, 64, 64), 0.4)
    assert boundary_band(flat) < 1e-4
    t = torch.arange(64) / 64
    ramp = flat * (1 + 0.1 * torch.cos(2 * torch.pi * t)).view(1, 1, 1, 64)  # one period across x
    assert boundary_band(ramp) == pytest.approx(0.1, rel=1e-3)
    a = band_amplitudes(ramp.transpose(2, 3))
    assert float(a[0, 1]) == pytest.approx(0.1, rel=1e-3) and float(a[0, 0]) < 1e-4
    fine = flat * (1 + 0.1 * torch.cos(2 * torch.pi * 4 * t)).view(1, 1, 1, 64)  # texture, not a band
    assert boundary_band(fine) < 1e-4


def test_camera_field_is_smooth_and_starts_at_one():
    from tilegen_mi.capture.params import CameraField

    f = CameraField(32, 2)
    assert f.terms == [(0, 1), (1, 0), (0, 2), (1, 1), (2, 0)] and torch.allclose(f(), torch.ones(1, 1, 32, 32))
    with torch.no_grad():
        f.coef[f.terms.index((2, 0))] = -0.3  # x^2: darker left and right edges
        g = f()
    assert float(g[0, 0, 16, 0]) == pytest.approx(math.exp(0.7 * math.tanh(-0.3 / 0.7)), rel=1e-5)
    assert float(g[0, 0, 16, 16]) > 0.99
    free = CameraField(32, 2, limit=None)
    with torch.no_grad():
        free.coef[free.terms.index((2, 0))] = -3.0
        assert float(free()[0, 0, 16, 0]) == pytest.approx(math.exp(-3.0), rel=1e-5)
        f.coef[f.terms.index((2, 0))] = -3.0
        assert float(f()[0, 0, 16, 0]) > math.exp(-0.7)  # the soft limit: gains stay within about 0.5-2
    assert CameraField(32, 0).tensors() == [] and torch.equal(CameraField(32, 0)(), torch.ones(1, 1, 32, 32))


def test_fair_pixel_baseline_is_pixel_aligned_and_pixel_style_is_not(stone_target):
    res = opt.capture(stone_target.photo, "stone", method="pixel", steps=4, size=SIZE, renderer="builtin",
                      progress=False)
    assert not any(h["shifted"] for h in res.history) and all(h["style"] == 0 for h in res.history)
    assert res.final["total"] < res.history[0]["total"] and "band" not in res.final
    assert res.final["style_distance"] > 0  # still reported, against the photo
    res2 = opt.capture(stone_target.photo, "stone", method="pixel-style", steps=3, size=SIZE, renderer="builtin",
                       progress=False)
    assert all(h["shifted"] for h in res2.history) and res2.history[0]["style"] > 0
    assert "band" in res2.history[0] and res2.latent is None
    with pytest.raises(ValueError, match="refine"):
        opt.capture(stone_target.photo, "stone", method="pixel", refine=2)
    with pytest.raises(ValueError, match="precision"):
        opt.capture(stone_target.photo, "stone", precision="fp8")


def test_refinement_stays_tileable_and_near_the_gan_maps(tile_G, tile_target):
    kw = dict(pattern=tile_target.pattern, generator=tile_G, steps=4, size=SIZE, renderer="builtin",
              progress=False, seed=2)
    gan = opt.capture(tile_target.photo, "tile", **kw)
    ref = opt.capture(tile_target.photo, "tile", refine=5, **kw)
    stages = [h["stage"] for h in ref.history]
    assert stages == ["gan"] * 4 + ["refine"] * 5 and [h["step"] for h in ref.history] == list(range(9))
    assert all("prior" in h for h in ref.history[4:])
    d = (ref.material.albedo - gan.material.albedo).abs()
    assert 0 < float(d.max()) and float(d.mean()) < 0.05  # refined, but near the GAN maps
    assert ref.material.size == (SIZE, SIZE) and ref.material.meta["refine"] == 5
    assert ref.final["periodicity_error"] < 1e-5  # of the GAN stage the refinement started from
    assert seam_ratio(ref.material.albedo) < 1.6 and "camera_field" in ref.final


def test_progress_lines_when_stderr_is_not_a_terminal(stone_G, stone_target, capsys, monkeypatch):
    monkeypatch.delenv("TILEGEN_PROGRESS", raising=False)
    res = opt.capture(stone_target.photo, "stone", generator=stone_G, steps=3, size=SIZE, renderer="builtin",
                      embed_steps=1, progress=True, progress_every=0.0)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("capture stone (gan)")]
    assert len(lines) == 3 and "step 3/3" in lines[-1] and "s/step" in lines[-1] and "ETA" in lines[-1]
    assert "style" in lines[-1] and "l1" in lines[-1]
    assert len(res.history) == 3 and all("seconds" in h for h in res.history)


def test_loss_plot_of_the_fair_baseline_without_style_term(tmp_path):
    from PIL import Image

    from tilegen_mi.capture.report import plot_losses

    hist = [{"step": i, "total": 0.1 / (i + 1), "style": 0.0, "l1": 0.1 / (i + 1), "shifted": False} for i in range(20)]
    import numpy as np

    im = np.asarray(Image.open(plot_losses(hist, tmp_path / "loss.png")).convert("RGB"))
    # curves are drawn (the all-zero style term is left out instead of emptying the plot)
    assert int((im != 255).any(-1).sum()) > 2000


def _smooth_material(n: int):
    """A material that varies slowly across an n x n tile (one period of low-order sinusoids)."""
    from tilegen_mi.maps.material import Material

    t = torch.arange(n) * (2 * math.pi / n)
    yy, xx = torch.meshgrid(t, t, indexing="ij")
    wave = (0.5 + 0.25 * torch.sin(xx) * torch.cos(2 * yy))[None, None]
    return Material(albedo=torch.cat([wave, 0.6 * wave, 0.3 + 0 * wave], 1), height=wave,
                    roughness=0.3 + 0.4 * wave, height_scale=4.0, material_class="stone")


def test_coarse_objective_renders_what_the_full_objective_renders_downsampled(stone_target):
    """The coarse steps' render is the full render at half resolution: the maps are 2x2-averaged and the
    height's per-pixel intensity halved, so a smooth relief keeps its slopes (without the halving the normals
    would be twice as steep)."""
    import dataclasses

    import torch.nn.functional as F

    from tilegen_mi.capture.params import CameraField
    from tilegen_mi.capture.stage import Objective
    from tilegen_mi.render import get_renderer

    n = 64
    mat = _smooth_material(n)
    x = mat.stack_channels()
    log_h = torch.tensor(math.log(mat.height_scale))
    r = get_renderer("builtin")
    loss = lambda img: {"total": img.mean((1, 2, 3))}  # noqa: E731
    full = Objective("stone", n, r, loss, CameraField(n, 0), log_h, torch.tensor(0.0))
    coarse = Objective("stone", n // 2, r, loss, CameraField(n // 2, 0), log_h, torch.tensor(0.0), pool=2)
    _, img_full = full(x, 0, 5, 7)
    _, img_coarse = coarse(x, 0, 5, 7)
    assert img_coarse.shape[-1] == n // 2
    want = F.avg_pool2d(img_full, 2)
    assert float((img_coarse - want).abs().mean() / want.abs().mean()) < 0.02
    steep = dataclasses.replace(full, log_h=log_h + math.log(2.0))  # what an unhalved intensity would give
    _, img_steep = steep(x, 0, 5, 7)
    assert float((F.avg_pool2d(img_steep, 2) - want).abs().mean()) > 3 * float((img_coarse - want).abs().mean())


def test_camera_field_resized_shares_its_coefficients():
    from tilegen_mi.capture.params import CameraField

    f = CameraField(32, 2)
    g = f.resized(16)
    with torch.no_grad():
        f.coef[0] = 0.2
        a, b = f(), g()
    assert g.coef is f.coef and b.shape[-1] == 16 and float(b.max()) > 1.0
    assert float(b[0, 0, 0, 0]) == pytest.approx(float(a[0, 0, 0, 0]), rel=1e-6)  # the same corners
    assert float(b[0, 0, -1, -1]) == pytest.approx(float(a[0, 0, -1, -1]), rel=1e-6)


def test_coarse_to_fine_schedule(tile_G, tile_target, stone_target):
    kw = dict(pattern=tile_target.pattern, generator=tile_G, steps=6, size=SIZE, renderer="builtin",
              progress=False, seed=3)
    res = opt.capture(tile_target.photo, "tile", coarse=0.5, **kw)
    assert [h["render_size"] for h in res.history] == [SIZE // 2] * 3 + [SIZE] * 3
    assert [h["step"] for h in res.history] == list(range(6)) and {h["stage"] for h in res.history} == {"gan"}
    assert res.final["coarse"] == {"steps": 3, "render_size": SIZE // 2}
    assert res.material.size == (SIZE, SIZE) and res.render.shape[-1] == SIZE
    assert res.final["periodicity_error"] < 1e-5
    off = opt.capture(tile_target.photo, "tile", coarse=0, **kw)
    assert [h["render_size"] for h in off.history] == [SIZE] * 6 and off.final["coarse"]["steps"] == 0
    # the pixel-aligned baseline and a renderer object passed in are never coarse
    px = opt.capture(stone_target.photo, "stone", method="pixel", steps=4, size=SIZE, renderer="builtin",
                     progress=False, coarse=0.5)
    assert {h["render_size"] for h in px.history} == {SIZE} and px.final["coarse"]["steps"] == 0
    from tilegen_mi.render import get_renderer

    obj = opt.capture(tile_target.photo, "tile", coarse=0.5, **{**kw, "renderer": get_renderer("builtin")})
    assert {h["render_size"] for h in obj.history} == {SIZE}
    for bad in (1.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="coarse"):
            opt.capture(tile_target.photo, "tile", coarse=bad, **kw)


def test_final_rerender_takes_at_least_four_samples_per_pixel(mi, stone_G, stone_target):
    """The loop's 1 spp default does not reach the final re-render, which people look at; the renderer's
    scene is shared, not reloaded."""
    from tilegen_mi.capture.options import FINAL_SPP
    from tilegen_mi.render import get_renderer

    res = opt.capture(stone_target.photo, "stone", generator=stone_G, steps=2, size=SIZE, progress=False,
                      embed_steps=2, coarse=0)
    assert res.options.spp == 1 and res.final["spp"] == {"steps": 1, "final": FINAL_SPP}
    res8 = opt.capture(stone_target.photo, "stone", generator=stone_G, steps=1, size=SIZE, progress=False,
                       embed_steps=2, spp=8)
    assert res8.final["spp"] == {"steps": 8, "final": 8}
    r = get_renderer("mitsuba", res=SIZE, spp=1)
    r4 = r.with_spp(4)
    assert r4.spp == 4 and r.spp == 1 and r4.scene is r.scene


def test_region_loss_pins_each_region_colour_and_follows_the_maps(tile_G, tile_target):
    """The region term is 0 for the photo itself (the pattern aligned to it at its shift), sees an inverted
    brick/grout contrast that the style term cannot place, has a gradient, and in a capture its pattern moves
    with the maps (the same material rolled with its pattern scores the same)."""
    from tilegen_mi.capture.losses import RegionLoss
    from tilegen_mi.data import sample_material

    _, pat = sample_material("tile", 3, res=64)
    faces = torch.roll(pat, (3, -5), (2, 3))
    brick, grout = torch.tensor([0.55, 0.25, 0.18]).view(1, 3, 1, 1), torch.tensor([0.7, 0.7, 0.68]).view(1, 3, 1, 1)
    photo = faces * brick + (1 - faces) * grout
    term = RegionLoss(photo, pat, weight=0.1)
    assert term.shift == [3, -5] and term.weight == 0.1
    mask = (faces > 0.5).float()
    assert float(term(photo, mask)) < 1e-6
    inverted = faces * grout + (1 - faces) * brick  # the same colours, each in the other region
    want = 2 * float((brick - grout).abs().mean())
    assert float(term(inverted, mask)) == pytest.approx(want, rel=0.05)
    x = inverted.clone().requires_grad_(True)
    term(x, mask).sum().backward()
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="no faces or no grout"):
        RegionLoss(photo, torch.ones_like(pat), weight=0.1)
    # in a capture: recorded per step, the alignment in the notices, off without a pattern's photo
    kw = dict(pattern=tile_target.pattern, generator=tile_G, steps=3, size=SIZE, renderer="builtin",
              progress=False, seed=3)
    res = opt.capture(tile_target.photo, "tile", region_weight=0.1, **kw)
    assert all(h["region"] > 0 for h in res.history) and any("region term" in e for e in res.events)
    assert res.final["region_term"]["weight"] == 0.1 and len(res.final["region_term"]["photo_faces"]) == 3
    assert "region" not in opt.capture(tile_target.photo, "tile", region_weight=0.0, **kw).history[0]
    # the class default: on for tile with a pattern (recorded as the weight used), silent where it cannot apply
    from tilegen_mi.capture.options import CLASS_REGION_WEIGHT

    default = opt.capture(tile_target.photo, "tile", **kw)
    assert default.options.region_weight == CLASS_REGION_WEIGHT["tile"] > 0 and "region" in default.history[0]
    px = opt.capture(tile_target.photo, "tile", method="pixel-style", steps=1, size=SIZE, renderer="builtin",
                     progress=False)
    assert not any("region_weight ignored" in e for e in px.events) and "region" not in px.history[0]
    px = opt.capture(tile_target.photo, "tile", method="pixel-style", steps=1, size=SIZE, renderer="builtin",
                     progress=False, region_weight=0.2)
    assert any("region_weight ignored" in e for e in px.events)
    with pytest.raises(ValueError, match="region_weight"):
        opt.capture(tile_target.photo, "tile", region_weight=-1.0, **kw)


def test_region_term_moves_with_the_maps():
    """A material whose albedo follows its pattern scores the same region term under any translation of the
    maps (the pattern is rolled with them), under an image-fixed uniform light."""
    from tilegen_mi.capture.losses import RegionLoss
    from tilegen_mi.capture.params import CameraField
    from tilegen_mi.capture.stage import Objective
    from tilegen_mi.data import sample_material
    from tilegen_mi.maps.material import Material

    n = 64
    _, pat = sample_material("tile", 5, res=n)
    alb = pat * torch.tensor([0.4, 0.15, 0.1]).view(1, 3, 1, 1) + (1 - pat) * 0.5
    mat = Material(alb, torch.zeros(1, 1, n, n), torch.full((1, 1, n, n), 0.8), height_scale=1.0)
    flat = lambda m, seed=None, light_scale=1.0: m.albedo * light_scale  # noqa: E731  (uniform light)
    photo = alb.clamp(0, 1) ** (1 / 2.2)
    term = RegionLoss(photo, pat, weight=1.0)
    zero = lambda img: {"total": img.new_zeros(img.shape[0])}  # noqa: E731
    obj = Objective("tile", n, flat, zero, CameraField(n, 0), torch.tensor(0.0), torch.tensor(0.0), region=term)
    x = mat.stack_channels()
    base = float(obj(x, 0)[0]["region"])
    moved = [float(obj(x, 0, dy, dx)[0]["region"]) for dy, dx in ((5, 7), (31, 2), (-9, 40))]
    assert base < 1e-3 and max(moved) < 1e-3
    # a translation of the maps without their pattern would mix the regions
    detached = Objective("tile", n, lambda m, seed=None, light_scale=1.0: torch.roll(m.albedo, (-5, -7), (2, 3)),
                         zero, CameraField(n, 0), torch.tensor(0.0), torch.tensor(0.0), region=term)
    assert float(detached(x, 0, 5, 7)[0]["region"]) > 10 * max(base, 1e-4)


def test_best_init_starts_from_the_lowest_loss_candidate(tile_G, tile_target):
    """``init="best"`` scores w_avg and the random candidates with the capture's objective, exposure matched,
    and starts from the lowest: with no steps the final maps are that start, scored as it was scored."""
    kw = dict(pattern=tile_target.pattern, generator=tile_G, size=SIZE, renderer="builtin", progress=False,
              seed=4, coarse=0, camera_field=0, band_weight=0.0)
    res = opt.capture(tile_target.photo, "tile", init="best", init_candidates=5, steps=0, **kw)
    sel = res.final["init_selection"]
    assert sel["candidates"] == 6 and len(sel["losses"]) == len(sel["light_scales"]) == 6
    assert sel["chosen"] == min(range(6), key=sel["losses"].__getitem__) and len(set(sel["losses"])) > 1
    assert res.final["total"] == pytest.approx(sel["losses"][sel["chosen"]], rel=1e-4)
    assert res.light_scale == pytest.approx(sel["light_scales"][sel["chosen"]], rel=1e-4)
    assert any(e.startswith("init best: candidate") for e in res.events)
    # the exposure match: the chosen start's render has the photo's mean linear luminance
    lum = lambda x: float((0.2126 * x[:, 0] + 0.7152 * x[:, 1] + 0.0722 * x[:, 2]).mean())  # noqa: E731
    assert lum(res.render.clamp(0, 1)) == pytest.approx(lum(tile_target.photo.clamp(0, 1) ** 2.2), rel=0.02)
    # deterministic in the seed; w_avg (candidate 0) is what init="mean" starts from
    again = opt.capture(tile_target.photo, "tile", init="best", init_candidates=5, steps=0, **kw)
    assert again.final["init_selection"] == sel
    mean = opt.capture(tile_target.photo, "tile", init="mean", steps=0, light_scale=sel["light_scales"][0], **kw)
    assert mean.final["total"] == pytest.approx(sel["losses"][0], rel=1e-4) and "init_selection" not in mean.final
    for bad in (0, 257, 2.5):
        with pytest.raises(ValueError, match="init_candidates"):
            opt.capture(tile_target.photo, "tile", init="best", init_candidates=bad, steps=0, **kw)


@pytest.mark.parametrize("coarse", [0.0, 0.5])
def test_race_init_continues_the_lower_loss_start_exactly(stone_G, stone_target, coarse):
    """``init="race"``: embed and best each run ``race_steps`` paired steps; the winner goes on as if it had
    been the only start (same history, same final maps), and each start's recorded loss is the mean of the
    last of the first ``race_steps`` steps of that start run alone (the loser's steps change nothing)."""
    from tilegen_mi.capture.start import RACE_WINDOW

    kw = dict(generator=stone_G, size=SIZE, renderer="builtin", progress=False, seed=3, coarse=coarse,
              init_candidates=4, embed_steps=20, steps=10)
    res = opt.capture(stone_target.photo, "stone", init="race", race_steps=4, **kw)
    race = res.final["init_race"]
    assert race["starts"] == ["embed", "best"] and race["steps"] == 4
    assert race["chosen"] == race["starts"][min(range(2), key=race["losses"].__getitem__)]
    assert len(set(race["losses"])) == 2 and res.final["init_selection"]["candidates"] == 5
    assert [h["step"] for h in res.history] == list(range(10))
    assert any(e.startswith(f"init race: {race['chosen']} goes on") for e in res.events)
    runs = {name: opt.capture(stone_target.photo, "stone", init=name, **kw) for name in race["starts"]}
    for name, loss in zip(race["starts"], race["losses"]):
        first = runs[name].history[:4][-RACE_WINDOW:]
        assert loss == pytest.approx(sum(h["total"] for h in first) / len(first), abs=1e-5)  # 5 decimals
    alone = runs[race["chosen"]]
    assert [h["total"] for h in res.history] == pytest.approx([h["total"] for h in alone.history], rel=1e-5)
    assert res.final["total"] == pytest.approx(alone.final["total"], rel=1e-5)
    assert torch.allclose(res.latent["ws"], alone.latent["ws"], atol=1e-6)
    assert res.final["periodicity_error"] < 1e-4
    with pytest.raises(ValueError, match="race_steps"):
        opt.capture(stone_target.photo, "stone", init="race", race_steps=0, **kw)


def test_stage_ends_with_the_lowest_window_after_a_late_runaway():
    """A stage whose last window of full-resolution steps is far worse than its lowest window ends with that
    window's variables (recorded, with a notice); one that keeps improving ends where it is."""
    from tilegen_mi.capture.stage import KEEP_RATIO, KEEP_WINDOW, Stage

    class Drifting:  # loss (x - t)^2 whose target jumps away after `jump` evaluations
        cls, n = "stone", 2

        def __init__(self, jump):
            self.jump, self.calls = jump, 0
            self.log_h, self.log_l = torch.tensor(0.0), torch.tensor(0.0)

        def __call__(self, x, seed, dy=0, dx=0):
            self.calls += 1
            t = 0.0 if self.calls <= self.jump else 3.0
            return {"total": ((x - t) ** 2).mean().view(1)}, x

    for jump, restored in ((3 * KEEP_WINDOW, True), (10 ** 6, False)):
        v = torch.full((1, 1, 2, 2), 0.5, requires_grad=True)
        stage = Stage(Drifting(jump), opt.CaptureOptions(progress=False), 2, aligned=True)
        stage.run("gan", 5 * KEEP_WINDOW, lambda: v * 1.0, [v], 0.05)
        assert bool(stage.restorations) == restored
        if restored:
            r = stage.restorations[0]
            assert r["last_window_loss"] > KEEP_RATIO * r["window_loss"] and r["window_end_step"] < jump
            assert float(v.detach().abs().max()) < 0.1  # back near the first target, where the lowest window was
            assert any("ending with that window's variables" in e for e in stage.events)
        else:
            assert float(v.detach().abs().max()) < 0.1 and not stage.events


def test_capture_real_compares_with_a_baseline(tmp_path, capsys):
    """scripts/capture_real.py --baseline: per-photo ratios, the gate's verdict per class, one-line bad input."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import capture_real as cr

    def row(photo, sd, leak, kept=None, cls="stone"):
        r = {"class": cls, "photo": photo, "finished": True, "style_distance": sd, "leakage": leak}
        if kept is not None:
            r["contrast_kept"] = kept
        return r

    base = {"rows": [row("a", 0.010, 0.004), row("b", 0.002, -0.006), row("t", 0.005, 0.0, True, "tile")]}
    res = {"summary": {"stone": {}, "tile": {}, "metal": {}},
           "rows": [row("a", 0.011, -0.004), row("b", 0.002, 0.007), row("c", 0.5, 0.5),
                    row("t", 0.004, 0.0, False, "tile")]}
    cr.compare_to_baseline(res, base)
    a = res["rows"][0]["vs_baseline"]
    assert a["style_distance_ratio"] == pytest.approx(1.1) and a["leakage_abs_change"] == pytest.approx(0.0)
    assert "vs_baseline" not in res["rows"][2]  # a photo the baseline did not capture is not compared
    s = res["summary"]["stone"]["vs_baseline"]
    assert s["matched"] == 2 and s["style_distance_mean_ratio"] == pytest.approx(0.013 / 0.012, abs=1e-4)
    assert s["leakage_abs_mean_ratio"] == pytest.approx(1.1, abs=1e-4) and s["within_10pct"]
    t = res["summary"]["tile"]["vs_baseline"]
    assert t["contrast_kept_all"] is False and t["baseline_contrast_kept"] == 1
    assert res["summary"]["metal"]["vs_baseline"] == {"matched": 0}
    assert "leakage_placement_mean_ratio" not in s  # older records have no placement-averaged leakage
    res["rows"][1]["style_distance"] = 0.004  # worse by more than 10 %: the verdict flips
    assert not cr.compare_to_baseline(res, base)["summary"]["stone"]["vs_baseline"]["within_10pct"]
    # the placement-averaged leakage is reported beside the verdict and does not change it
    for r, v in zip(base["rows"][:2] + res["rows"][:2], (0.01, 0.03, 0.02, 0.06)):
        r["leakage_placement"] = v
    s = cr.compare_to_baseline(res, base)["summary"]["stone"]["vs_baseline"]
    assert s["leakage_placement_mean_ratio"] == pytest.approx(2.0) and not s["within_10pct"]
    full = [{**r, "seam_ratio": {"x": 1.0}, "boundary_band": 0.0} for r in res["rows"]]
    assert cr.summarise(full, ["stone"])["stone"]["leakage_placement_mean"] == pytest.approx(0.04)
    # the placement score is signed: its means are reported side by side, beside the verdict
    assert "leakage_z_mean" not in s
    for r, v in zip(base["rows"][:2] + res["rows"][:2], (0.5, -0.3, -1.0, -0.6)):
        r["leakage_z"] = v
    s = cr.compare_to_baseline(res, base)["summary"]["stone"]["vs_baseline"]
    assert s["leakage_z_mean"] == pytest.approx(-0.8) and s["baseline_leakage_z_mean"] == pytest.approx(0.1)
    assert not s["within_10pct"]  # unchanged by the score
    full = [{**r, "seam_ratio": {"x": 1.0}, "boundary_band": 0.0} for r in res["rows"]]
    assert cr.summarise(full, ["stone"])["stone"]["leakage_z_mean"] == pytest.approx(-0.8)

    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert cr.main(["--baseline", str(bad), "--photos", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0] and "--json" in err[0]
    good = tmp_path / "good.json"
    good.write_text(json.dumps(base))
    assert cr.main(["--baseline", str(good), "--photos", str(tmp_path / "none")]) == 0  # no photos: skipped


def test_capture_real_lattice_roll(tmp_path, capsys):
    """scripts/capture_real.py --lattice-roll: the generator's maps move by the roll and stay exactly periodic;
    conditional classes and shifts outside the material are refused with one line before any work."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import capture_real as cr

    G = _tiny("metal")
    z = torch.randn(1, G.z_dim, generator=torch.Generator().manual_seed(3))
    noise = G.make_noise(1, 64, generator=torch.Generator().manual_seed(4))
    big = [n.repeat(1, 1, 2, 2) for n in noise]
    with torch.no_grad():
        plain = G(z, None, noise=noise, size=64)
        cr.roll_maps(G, 24)
        rolled, tiled = G(z, None, noise=noise, size=64), G(z, None, noise=big, size=128)
    assert torch.equal(rolled, torch.roll(plain, (24, 24), (2, 3))) and not torch.equal(rolled, plain)
    assert torch.allclose(tiled, rolled.repeat(1, 1, 2, 2), atol=1e-5)  # still one exact tile
    for argv, words in ((["--classes", "metal,tile", "--lattice-roll", "8"], ("--lattice-roll 8", "tile", "metal")),
                        (["--classes", "metal", "--size", "64", "--lattice-roll", "64"], ("1..63", "--size 64"))):
        assert cr.main(argv + ["--photos", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and all(w in err[0] for w in words)


def test_capture_real_contact_sheet_of_earlier_runs(tmp_path, capsys):
    """scripts/capture_real.py --no-capture --contact: one column per selected photo, one row per run; a photo
    a run did not capture stays a grey gap; bad rows fail in one line before anything runs."""
    import sys

    from PIL import Image

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import capture_real as cr

    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "manifest.json").write_text(json.dumps({"photos": [
        {"class": "stone", "photo": "stone/a.jpg"}, {"class": "stone", "photo": "stone/b.jpg"},
        {"class": "metal", "photo": "metal/c.jpg"}]}))
    colours = {("r1", "a"): (255, 0, 0), ("r1", "b"): (0, 255, 0), ("r2", "a"): (0, 0, 255)}
    for (run, name), rgb in colours.items():
        (tmp_path / run / f"stone_{name}").mkdir(parents=True)
        Image.new("RGB", (32, 32), rgb).save(tmp_path / run / f"stone_{name}" / "render.png")
    out = tmp_path / "contact.png"
    argv = ["--photos", str(photos), "--classes", "stone", "--no-capture", "--contact", str(out),
            "--contact-row", f"one={tmp_path / 'r1'}", "--contact-row", f"two={tmp_path / 'r2'}"]
    assert cr.main(argv) == 0
    im = Image.open(out).convert("RGB")
    cell, top = 160, 14
    lw = im.width - 2 * cell  # two photos selected (the metal one is not)
    assert im.height == top + 2 * cell and lw >= 120
    px = lambda i, j: im.getpixel((lw + j * cell + cell // 2, top + i * cell + cell // 2))
    assert px(0, 0) == (255, 0, 0) and px(0, 1) == (0, 255, 0) and px(1, 0) == (0, 0, 255)
    assert px(1, 1) != (0, 255, 0) and max(px(1, 1)) - min(px(1, 1)) < 10  # grey gap: run two lacks photo b
    todo = [({"class": "stone", "photo": f"stone/{n}.jpg"}, None) for n in ("a", "b")]
    cr.write_contact(out, todo, [], ("this run", {"stone/b.jpg": str(tmp_path / "r1" / "stone_b")}))
    im = Image.open(out).convert("RGB")  # the run's own row: only the folders its rows name
    lw = im.width - 2 * cell
    own = [im.getpixel((lw + j * cell + cell // 2, top + cell // 2)) for j in (0, 1)]
    assert max(own[0]) - min(own[0]) < 10 and own[1] == (0, 255, 0)
    capsys.readouterr()
    for bad in (["--contact-row", "no-equals-sign"], ["--contact-row", f"x={tmp_path / 'missing'}"],
                ["--contact", str(tmp_path / "no" / "dir.png"), "--contact-row", f"x={tmp_path / 'r1'}"]):
        assert cr.main(["--photos", str(photos), "--no-capture", "--contact", str(out), *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--contact" in err[0]
    with pytest.raises(ValueError, match="2 files for 1 columns"):
        from tilegen_mi.sheets import contact_grid
        contact_grid(out, [("x", [None, None])], ["a"])


def test_capture_real_merges_the_parts_of_one_run(tmp_path, capsys):
    """scripts/capture_real.py --merge: the parts' rows, one summary over all photos, the baseline's verdict
    over all of them; parts of different runs or overlapping parts fail in one line."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import capture_real as cr

    def row(photo, sd, leak):
        return {"class": "stone", "photo": photo, "finished": True, "style_distance": sd, "leakage": leak,
                "tileable": True, "periodicity_error": 0.0, "seam_ratio": {"albedo": 1.0}, "boundary_band": 0.01}

    settings = {"size": 256, "steps": 500, "generators": {"stone": "cand.safetensors"}}
    parts = [{"settings": settings, "rows": [row("a", 0.002, 0.004), row("b", 0.004, 0.002)]},
             {"settings": settings, "rows": [row("c", 0.006, -0.006)], "skipped": []}]
    base = {"rows": [row("a", 0.002, 0.004), row("b", 0.002, 0.002), row("c", 0.002, 0.006)]}
    files = []
    for i, p in enumerate(parts + [base]):
        files.append(tmp_path / f"{i}.json")
        files[-1].write_text(json.dumps(p))
    assert cr.main(["--merge", str(files[0]), str(files[1]), "--baseline", str(files[2])]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["summary"]["stone"]
    assert [r["photo"] for r in out["rows"]] == ["a", "b", "c"] and s["captures"] == 3 and s["tileable"] == 3
    assert s["style_distance_mean"] == pytest.approx(0.004) and s["leakage_mean"] == pytest.approx(0.004)
    assert s["vs_baseline"]["style_distance_mean_ratio"] == pytest.approx(2.0) and not s["vs_baseline"]["within_10pct"]
    assert "leakage_amplitude_abs_mean_ratio" not in s["vs_baseline"]  # older records have no amplitude

    # --remeasure: the leakage measures come back from each capture's saved maps (relative folders under ROOT)
    from tilegen_mi.capture.target import flash_falloff as falloff, highlight_leakage as corr, leakage_amplitude
    from tilegen_mi.maps.io import save_material
    from tilegen_mi.maps.material import Material

    fn = falloff(32)
    fn = (fn - fn.min()) / (fn.max() - fn.min())
    mats = {}
    for name, a in (("a", 0.2), ("b", -0.1), ("c", 0.0)):
        m = Material.constant((32, 32), albedo=(0.5, 0.4, 0.3), roughness=0.5, height=0.5)
        mats[name] = m = Material(albedo=m.albedo * (1 + a * fn), height=m.height, roughness=m.roughness)
        save_material(m, tmp_path / "caps" / f"stone_{name}" / "material")
    small = {**settings, "size": 32}
    for i, names in enumerate((("a", "b"), ("c",))):
        files[i].write_text(json.dumps({"settings": small, "rows": [
            {**row(n, 0.002, 0.0), "folder": f"stone_{n}"} for n in names]}))
    assert cr.main(["--merge", str(files[0]), str(files[1]), "--remeasure", str(tmp_path / "caps"),
                    "--baseline", str(files[2])]) == 0
    out = json.loads(capsys.readouterr().out)
    for r in out["rows"]:
        al = mats[r["photo"]].albedo
        assert r["leakage_amplitude"] == pytest.approx(leakage_amplitude(al), abs=1e-4)
        assert r["leakage"] == pytest.approx(corr(al), abs=1e-4) and "leakage_placement" in r
    assert out["rows"][0]["leakage_amplitude"] > 0.1 > 0.0 > out["rows"][1]["leakage_amplitude"]
    assert out["summary"]["stone"]["leakage_amplitude_abs_mean"] == pytest.approx(
        sum(abs(r["leakage_amplitude"]) for r in out["rows"]) / 3)
    for bad_args, needle in ((["--remeasure", str(tmp_path / "nowhere")], "stone_a"),
                             (["--remeasure", str(tmp_path)], "stone_a")):
        assert cr.main(["--merge", str(files[0]), *bad_args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]
    assert cr.main(["--remeasure", str(tmp_path)]) == 2
    assert "--merge" in capsys.readouterr().err

    other = tmp_path / "other.json"
    other.write_text(json.dumps({**parts[1], "settings": {**settings, "steps": 150}}))
    for bad, needle in (([files[0], other], "settings"), ([files[0], files[0]], "more than one part"),
                        ([files[0], tmp_path / "missing.json"], "missing.json")):
        assert cr.main(["--merge", *map(str, bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]


def test_one_thread_capture_is_bit_reproducible():
    """With threads=1 (torch, and Dr.Jit while it optimises) a Mitsuba capture repeated with the same seed gives
    the same maps to the bit; its scene is parsed on the one-thread pool without deadlock, and the pool has its
    own count again afterwards. In a fresh process with a time limit: the counts are process-wide, and a
    deadlock would otherwise hang the suite."""
    import subprocess
    import sys

    code = """
import torch, tilegen_mi.capture as cap
from tilegen_mi.system.backend import mitsuba
dr = __import__("drjit") if mitsuba() else None
own, seen = dr.thread_count(), set()
g = torch.Generator().manual_seed(3)
photo = torch.nn.functional.interpolate(torch.rand(1, 3, 8, 8, generator=g), size=128, mode="bilinear")
runs = [cap.capture(photo, "stone", steps=4, size=128, renderer="mitsuba", spp=1, threads=1, seed=5, init="mean",
                    progress=False, callback=lambda step, rec: seen.add(dr.thread_count())) for _ in range(2)]
a, b = (r.material for r in runs)
same = all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("albedo", "height", "roughness"))
print(same, runs[0].final["total"] == runs[1].final["total"], sorted(seen), dr.thread_count() == own)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "True True [1] True"
