"""Renderers: built-in flash model, Mitsuba bridge (dr.wrap), scenes, cross-check and tileability."""
import math
import subprocess
import sys

import pytest
import torch

from tilegen_mi.tiling import seam_score

from tilegen_mi.maps.material import Material, height_to_normal
from tilegen_mi.render import FlashRenderer, get_renderer, render_flash
from tilegen_mi.render.crosscheck import (gradient_check, image_check, periodic_field, seam_check,
                                          smooth_test_material)

torch.set_num_threads(1)


# ------------------------------------------------------------------------------------------------
# built-in renderer
# ------------------------------------------------------------------------------------------------
def _ggx_centre(albedo, rough, metal, intensity=16 * math.pi, dist=4.0):
    """Independent closed form for the centre pixel (n = l = v = +z, so n.h = v.h = 1, G = 1)."""
    a = max(rough * rough, 1e-3)
    D = 1.0 / (math.pi * a * a)
    f0 = 0.04 + (albedo - 0.04) * metal
    f = (1 - metal) * albedo / math.pi + D * f0 / 4.0
    return f * intensity / dist ** 2


@pytest.mark.parametrize("albedo,rough,metal", [(0.5, 0.5, 0.0), (0.2, 0.3, 0.0), (0.8, 0.7, 1.0), (0.6, 1.0, 0.4)])
def test_builtin_centre_pixel_closed_form(albedo, rough, metal):
    m = Material.constant((33, 33), albedo=(albedo,) * 3, roughness=rough, metallic=metal)
    img = render_flash(m)
    assert img.shape == (1, 3, 33, 33)
    assert float(img[0, 0, 16, 16]) == pytest.approx(_ggx_centre(albedo, rough, metal), rel=1e-5)


def test_builtin_lambert_white_centre_is_albedo():
    # roughness 1 specular is tiny but not zero: subtract the analytic specular part
    m = Material.constant((33, 33), albedo=(1.0, 1.0, 1.0), roughness=1.0)
    spec = _ggx_centre(1.0, 1.0, 0.0) - 1.0
    assert float(render_flash(m)[0, 0, 16, 16]) - spec == pytest.approx(1.0, rel=1e-5)


def test_builtin_rows_map_to_minus_y():
    m = Material.constant((32, 32), roughness=0.8)
    img = render_flash(m, light_pos=(0.0, 1.5, 4.0)).mean(dim=(0, 1, 3))  # light above the top rows
    assert img[:4].mean() > img[-4:].mean() * 1.2
    img = render_flash(m, light_pos=(1.5, 0.0, 4.0)).mean(dim=(0, 1, 2))  # light to the right
    assert img[-4:].mean() > img[:4].mean() * 1.2


def test_builtin_symmetric_for_flat_material():
    img = render_flash(Material.constant((32, 32), roughness=0.4))
    assert torch.allclose(img, img.flip(2), rtol=1e-5) and torch.allclose(img, img.flip(3), rtol=1e-5)


def test_builtin_batch_light_scale_and_module():
    m = smooth_test_material(16, seed=1)
    mb = m.map_tensors(lambda t: torch.cat([t, t.flip(3)]))
    ls = torch.tensor([1.0, 2.0])
    img = render_flash(mb, ls)
    assert img.shape == (2, 3, 16, 16)
    assert torch.allclose(img[0], render_flash(m)[0], atol=1e-6)
    assert torch.allclose(img[1], 2.0 * render_flash(m.map_tensors(lambda t: t.flip(3)))[0], atol=1e-5)
    r = get_renderer("builtin")
    assert isinstance(r, FlashRenderer)
    assert torch.equal(r(m, seed=3, light_scale=1.0), render_flash(m))
    with pytest.raises(ValueError):
        render_flash(m, torch.ones(3))


def test_builtin_gradcheck_float64():
    g = torch.Generator().manual_seed(0)
    m = Material(torch.rand(1, 3, 5, 5, generator=g, dtype=torch.float64) * 0.8 + 0.1,
                 torch.rand(1, 1, 5, 5, generator=g, dtype=torch.float64),
                 torch.rand(1, 1, 5, 5, generator=g, dtype=torch.float64) * 0.6 + 0.3,
                 torch.rand(1, 1, 5, 5, generator=g, dtype=torch.float64), height_scale=2.0)
    leaves = [t.clone().requires_grad_(True) for t in (m.albedo, m.height, m.roughness, m.metallic)]
    hs = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    ls = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)

    def f(a, h, r, mt, hs, ls):
        return render_flash(Material(a, h, r, mt, height_scale=hs), ls)

    assert torch.autograd.gradcheck(f, (*leaves, hs, ls), eps=1e-6, atol=1e-5)


def test_schlick_geometry_option_differs_only_in_specular():
    m = smooth_test_material(16, seed=2)
    a = render_flash(m, geometry="smith_ggx")
    b = render_flash(m, geometry="schlick")
    assert not torch.allclose(a, b) and float((a - b).abs().max()) < 0.2 * float(a.max())
    with pytest.raises(ValueError):
        render_flash(m, geometry="beckmann")


# ------------------------------------------------------------------------------------------------
# tileability
# ------------------------------------------------------------------------------------------------
def test_periodic_height_gives_exactly_periodic_normal():
    g = torch.Generator().manual_seed(0)
    h = periodic_field(32, g)
    n = height_to_normal(h, 10.0)
    for dy, dx in [(5, 0), (0, 7), (13, 29)]:
        assert torch.equal(height_to_normal(torch.roll(h, (dy, dx), (2, 3)), 10.0), torch.roll(n, (dy, dx), (2, 3)))
    assert torch.equal(height_to_normal(h.repeat(1, 1, 2, 2), 10.0), n.repeat(1, 1, 2, 2))
    # the same holds for arbitrary (non-smooth) maps: wrap-around differences
    r = torch.rand(1, 1, 16, 16, generator=g)
    assert torch.equal(height_to_normal(r.repeat(1, 1, 3, 3), 4.0), height_to_normal(r, 4.0).repeat(1, 1, 3, 3))


def test_test_material_is_periodic():
    m = smooth_test_material(32, seed=4)
    m.validate()
    big = smooth_test_material(64, seed=4)  # same trigonometric polynomial at twice the sampling
    for a, b in ((big.albedo[..., ::2, ::2], m.albedo), (big.height[..., ::2, ::2], m.height)):
        a, b = a.flatten() - a.mean(), b.flatten() - b.mean()
        assert float((a * b).sum() / (a.norm() * b.norm())) > 0.9999   # equal up to the [0, 1] rescaling
    assert seam_score(m.albedo.repeat(1, 1, 2, 2), 2) < 1.5


def test_seam_score_detects_a_seam():
    g = torch.Generator().manual_seed(0)
    f = periodic_field(48, g).expand(1, 3, 48, 48)
    assert seam_score(f.repeat(1, 1, 2, 2), 2) < 1.5
    bad = periodic_field(60, g)[..., :48, :48].expand(1, 3, 48, 48)
    assert seam_score(bad.repeat(1, 1, 2, 2), 2) > 3.0


# ------------------------------------------------------------------------------------------------
# Mitsuba bridge
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def flash64(mi_module):
    from tilegen_mi.render import MitsubaRenderer

    return MitsubaRenderer("flash", res=64, spp=16)


def test_register_is_idempotent(mi):
    from tilegen_mi.render import mitsuba_bsdf

    mitsuba_bsdf.register(mi)
    mitsuba_bsdf.register(mi)
    bsdf = mi.load_dict({"type": "lambert_ggx", "albedo": {"type": "rgb", "value": [0.3, 0.4, 0.5]}})
    assert "LambertGGX" in str(bsdf)


@pytest.mark.parametrize("rough,metal", [(0.2, 0.0), (0.5, 0.5), (0.9, 1.0)])
def test_lambert_ggx_sampling_is_consistent(mi, rough, metal):
    """E[sample weight] = directional albedo = uniform-hemisphere estimate; sample().pdf == pdf()."""
    import drjit as dr

    b = mi.load_dict({"type": "lambert_ggx", "albedo": {"type": "rgb", "value": [0.6, 0.5, 0.4]},
                      "roughness": rough, "metallic": metal})
    n = 200_000
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = dr.normalize(mi.Vector3f(0.3, 0.1, 0.9))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    ctx = mi.BSDFContext()
    bs, w = b.sample(ctx, si, sampler.next_1d(), sampler.next_2d())
    f = b.eval(ctx, si, mi.warp.square_to_uniform_hemisphere(sampler.next_2d()))
    for c in range(3):
        by_sampling = dr.mean(w[c])[0]
        by_uniform = dr.mean(f[c])[0] * 2 * math.pi
        assert by_sampling == pytest.approx(by_uniform, rel=0.02)
    assert dr.max(dr.abs(b.pdf(ctx, si, bs.wo) - bs.pdf))[0] < 1e-4


def test_mitsuba_matches_builtin_image(mi):
    rep = image_check(res=64, spp=64, seed=0)
    assert rep["mean"] <= 0.01, rep
    assert abs(rep["mean_img"] / rep["mean_ref"] - 1) < 0.005


def test_mitsuba_gradients_match_builtin(mi):
    rep = gradient_check(res=64, spp=16, seed=0)
    for k, c in rep["cosine"].items():
        assert c >= 0.9, (k, rep)
    for k, r in rep["norm_ratio"].items():
        assert 0.7 < r < 1.3, (k, rep)
    assert rep["scalar_grad_ratio"]["light_scale"] == pytest.approx(1.0, abs=0.02)
    assert rep["scalar_grad_ratio"]["height_scale"] == pytest.approx(1.0, abs=0.1)


def test_mitsuba_light_scale_gradient_is_exact(mi, flash64):
    m = smooth_test_material(64, seed=3)
    ls = torch.tensor([1.5], requires_grad=True)
    img = flash64(m, seed=5, light_scale=ls)
    img.sum().backward()
    with torch.no_grad():
        base = flash64(m, seed=5)
    assert float(ls.grad) == pytest.approx(float(base.sum()), rel=1e-4)
    assert torch.allclose(img.detach(), 1.5 * base, rtol=1e-5, atol=1e-6)


def test_mitsuba_seed_handling_and_no_recompile(mi, flash64):
    import drjit as dr

    m = smooth_test_material(64, seed=3)
    with torch.no_grad():
        a, b = flash64(m, seed=1), flash64(m, seed=1)
        assert torch.equal(a, b)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        c, d = flash64(m), flash64(m)      # automatic seeds: fresh noise every call
        hist = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert not torch.equal(c, d) and not torch.equal(a, c)
    jit = [k for k in hist if k.get("type") == dr.KernelType.JIT]
    assert jit, "kernel history recorded no JIT launches"
    assert [k for k in jit if not k.get("cache_hit", True)] == []    # new seeds reuse the compiled kernels


def test_mitsuba_batch_and_resolution_follow_material(mi):
    from tilegen_mi.render import MitsubaRenderer

    r = MitsubaRenderer("flash", res=None, spp=4)
    m = smooth_test_material(32, seed=1)
    mb = m.map_tensors(lambda t: torch.cat([t, t]))
    with torch.no_grad():
        one = r(m, seed=7)
        two = r(mb, seed=7)
        big = r(smooth_test_material(48, seed=1), seed=7)
    assert one.shape == (1, 3, 32, 32) and two.shape == (2, 3, 32, 32) and big.shape == (1, 3, 48, 48)
    assert torch.equal(two[0], one[0])
    assert not torch.equal(two[0], two[1])          # independent noise per batch item
    assert float((two[0] - two[1]).mean().abs()) < 0.02 * float(two.mean())   # same expectation


def test_texture_validation_rejects_bad_layouts_without_crashing(mi, flash64):
    from tilegen_mi.render.mitsuba import check_texture

    good = torch.rand(8, 8, 3)
    assert check_texture("t", good.double(), 3).dtype == torch.float32
    for bad in (torch.rand(3, 8, 8), torch.rand(8, 8, 4), torch.rand(8, 8), torch.rand(8, 8, 2)):
        with pytest.raises(ValueError):
            check_texture("t", bad)
    with pytest.raises(ValueError, match="channel"):
        check_texture("t", torch.rand(8, 8, 1), 3)
    nan = good.clone()
    nan[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        check_texture("t", nan)
    m = smooth_test_material(64, seed=0)
    broken = m.replace(albedo=m.albedo.clone().index_fill_(3, torch.tensor([0]), float("inf")))
    with pytest.raises(ValueError):
        flash64(broken)
    with torch.no_grad():   # the renderer is still usable afterwards
        assert torch.isfinite(flash64(m, seed=0)).all()


def test_mitsuba_errors_are_clear(mi, tmp_path):
    from tilegen_mi.render import MitsubaRenderer

    with pytest.raises(FileNotFoundError, match="nope.xml"):
        MitsubaRenderer(tmp_path / "nope.xml")
    with pytest.raises(ValueError, match="available"):
        MitsubaRenderer("flash", res=16, light="candle")
    with pytest.raises(ValueError, match="declares no parameter"):
        MitsubaRenderer("flash", res=16, colour="red")
    with pytest.raises(ValueError, match="prb_basic"):
        MitsubaRenderer("flash", res=16, integrator="prb_basic")
    with pytest.raises(ValueError):
        get_renderer("raytracer")


@pytest.mark.parametrize("bsdf,light", [("principled", "point"), ("roughconductor", "point"),
                                        ("lambert_ggx", "area"), ("lambert_ggx", "envmap")])
def test_scene_variants_render(mi, bsdf, light):
    from tilegen_mi.render import MitsubaRenderer

    m = smooth_test_material(32, seed=0)
    leaf = m.albedo.clone().requires_grad_(True)
    r = MitsubaRenderer("flash", res=32, spp=4, bsdf=bsdf, light=light)
    img = r(m.replace(albedo=leaf), seed=0)
    assert img.shape == (1, 3, 32, 32) and torch.isfinite(img).all() and float(img.detach().mean()) > 0.05
    img.mean().backward()
    assert leaf.grad is not None and float(leaf.grad.abs().sum()) > 0


def test_principled_and_conductor_match_lambert_ggx_in_flash_geometry(mi):
    """Co-located flash: h = wi = wo, so Fresnel is F0 exactly and Burley diffuse ~ Lambert."""
    from tilegen_mi.render import MitsubaRenderer

    m = smooth_test_material(32, seed=0)
    metal = m.replace(metallic=torch.ones_like(m.roughness))
    renders = {}
    with torch.no_grad():
        for bsdf in ("lambert_ggx", "principled", "roughconductor"):
            r = MitsubaRenderer("flash", res=32, spp=16, bsdf=bsdf)
            renders[bsdf] = (r(m, seed=3), r(metal, seed=3))     # same seed: same camera samples

    def rel(a, b):
        return float(((a - b).abs() / b.clamp_min(1e-3)).mean())

    assert rel(renders["principled"][0], renders["lambert_ggx"][0]) < 0.005
    assert rel(renders["principled"][1], renders["lambert_ggx"][1]) < 0.005
    assert rel(renders["roughconductor"][1], renders["lambert_ggx"][1]) < 0.005
    assert rel(renders["roughconductor"][0], renders["lambert_ggx"][0]) > 0.05   # it ignores metallic


def test_envmap_is_generated_and_oriented(mi):
    import numpy as np

    from tilegen_mi.render import MitsubaRenderer
    from tilegen_mi.render.scenes import procedural_sky, sky_envmap_path

    sky = procedural_sky(64, 32)
    assert sky.shape == (32, 64, 3) and sky.dtype == np.float32 and (sky > 0).all()
    assert sky[:16].mean() > 2 * sky[16:].mean()       # zenith half brighter than the ground half
    assert sky_envmap_path().is_file()
    # a white Lambertian plane under the sky (zenith turned onto the plane normal) renders as ~1
    r = MitsubaRenderer("flash", res=16, spp=64, light="envmap")
    with torch.no_grad():
        img = r(Material.constant((16, 16), albedo=(1.0, 1.0, 1.0), roughness=1.0), seed=0)
    assert float(img.mean()) == pytest.approx(1.0, abs=0.08)


def test_user_scene_following_the_naming_works(mi, tmp_path):
    from tilegen_mi.render import MitsubaRenderer
    from tilegen_mi.render.scenes import write_placeholder_textures

    write_placeholder_textures(tmp_path / "tex")
    xml = tmp_path / "mine.xml"
    xml.write_text("""<scene version="3.0.0">
  <default name="res" value="24"/>
  <integrator type="direct"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.5, -0.5, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <string name="pixel_format" value="rgb"/></film>
  </sensor>
  <shape type="rectangle">
    <transform name="to_world"><scale value="2"/></transform>
    <bsdf type="principled">
      <texture type="bitmap" name="base_color"><string name="filename" value="tex/albedo.exr"/></texture>
      <texture type="bitmap" name="roughness"><string name="filename" value="tex/roughness.exr"/>
        <boolean name="raw" value="true"/></texture>
    </bsdf>
  </shape>
  <emitter type="point"><point name="position" x="0" y="0" z="4"/><rgb name="intensity" value="50"/></emitter>
</scene>""")
    r = MitsubaRenderer(xml, res=24, spp=4)
    assert sorted(role for role, _ in r.texture_keys.values()) == ["albedo", "roughness"]
    m = smooth_test_material(32, seed=0)
    leaf = m.roughness.clone().requires_grad_(True)
    img = r(m.replace(roughness=leaf), seed=1)
    assert img.shape == (1, 3, 24, 24)
    img.sum().backward()
    assert float(leaf.grad.abs().sum()) > 0

    empty = tmp_path / "empty.xml"
    empty.write_text(xml.read_text().replace('name="base_color"', 'name="sheen_tint"')
                     .replace('name="roughness"', 'name="anisotropic"'))
    with pytest.raises(ValueError, match="docs/scenes.md"):
        MitsubaRenderer(empty, res=24)


def test_tiled_preview_has_no_seam(mi):
    rep = seam_check(tex_res=64, n=2, spp=16, seed=0)
    assert rep["seam_score"] < 1.5, rep
    assert rep["seam_score_nontileable_control"] > 4.0, rep
    assert rep["boundary_rel_err"] < 2 * rep["interior_rel_err"] + 0.005, rep


def test_render_cli_writes_png_and_exr(mi, tmp_path):
    from tilegen_mi.cli import main
    from tilegen_mi.maps.images import load_image
    from tilegen_mi.maps.io import save_material

    save_material(smooth_test_material(32, seed=2), tmp_path / "mat")
    assert main(["render", str(tmp_path / "mat"), "--spp", "4", "--out", str(tmp_path / "a.png")]) == 0
    assert main(["render", str(tmp_path / "mat"), "--spp", "4", "--tile", "2", "--light", "area",
                 "--out", str(tmp_path / "b.exr")]) == 0
    a = load_image(tmp_path / "a.png")
    b = load_image(tmp_path / "b.exr")
    assert a.shape == (1, 3, 32, 32) and b.shape == (1, 3, 64, 64)
    assert 0.05 < float(a.mean()) < 1.0 and float(b.max()) > 0


@pytest.mark.slow
def test_crosscheck_full_size():
    out = subprocess.run([sys.executable, "-m", "tilegen_mi", "crosscheck", "--json", "--no-models"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    import json

    rep = json.loads(out.stdout)
    assert rep["image"]["mean"] <= 0.01 and min(rep["gradient"]["cosine"].values()) >= 0.9
