"""Material folders, image files and the photo/pattern loader."""
import json
import struct
import warnings
import zlib

import numpy as np
import pytest
import torch
from PIL import Image

from tilegen_mi.maps import Material
from tilegen_mi.maps import io as mio
from tilegen_mi.maps import exr, images, png
from tilegen_mi.maps.color import linear_to_srgb, luminance

torch.set_num_threads(1)


def _material(rng, size=(24, 32), metallic=True, cls="metal", scale=7.5, batch=1):
    h, w = size
    r = lambda c: torch.rand(batch, c, h, w, generator=rng)
    return Material(r(3), r(1), r(1), r(1) if metallic else None, height_scale=scale, material_class=cls,
                    meta={"seed": 3, "model": "unit-test"})


def _png_with_filters(arr16: np.ndarray, filters) -> bytes:
    """A 16-bit PNG whose rows use the given filter types (0-4), built independently of the package."""
    h, w, c = arr16.shape
    bpp = 2 * c
    rows = arr16.astype(">u2").view(np.uint8).reshape(h, w * bpp).astype(np.int64)
    out = []
    prev = np.zeros(w * bpp, np.int64)
    for y in range(h):
        ft, cur = filters[y % len(filters)], rows[y]
        left = np.concatenate([np.zeros(bpp, np.int64), cur[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int64), prev[:-bpp]])
        if ft == 0:
            f = cur
        elif ft == 1:
            f = cur - left
        elif ft == 2:
            f = cur - prev
        elif ft == 3:
            f = cur - (left + prev) // 2
        else:
            p = left + prev - upleft
            pa, pb, pc = abs(p - left), abs(p - prev), abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
            f = cur - pred
        out.append(bytes([ft]) + (f % 256).astype(np.uint8).tobytes())
        prev = cur

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"".join(out))) + chunk(b"IEND", b""))


# ------------------------------------------------------------------------------------------------
# PNG decoding / encoding
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_16bit_png_all_filters_decode_exactly(tmp_path, channels):
    arr = np.random.default_rng(channels).integers(0, 65536, (9, 7, channels), dtype=np.uint16)
    f = tmp_path / "f.png"
    f.write_bytes(_png_with_filters(arr, [0, 1, 2, 3, 4]))
    got, info = images.decode_image(f)
    assert info["bits"] == 16
    np.testing.assert_array_equal(np.rint(got * 65535).astype(np.uint16), arr)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_encode_png_round_trip(tmp_path, dtype, channels):
    top = np.iinfo(dtype).max
    arr = np.random.default_rng(0).integers(0, top + 1, (5, 6, channels)).astype(dtype)
    f = tmp_path / "e.png"
    f.write_bytes(png.encode_png(arr))
    got, _ = images.decode_image(f)
    np.testing.assert_array_equal(np.rint(got * top).astype(dtype), arr)


def test_our_pngs_open_unchanged_in_pillow(tmp_path):
    g16 = np.random.default_rng(1).integers(0, 65536, (6, 5), dtype=np.uint16)
    rgb8 = np.random.default_rng(2).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    (tmp_path / "g16.png").write_bytes(png.encode_png(g16))
    (tmp_path / "rgb8.png").write_bytes(png.encode_png(rgb8))
    with Image.open(tmp_path / "g16.png") as im:
        assert im.mode.startswith("I;16")
        np.testing.assert_array_equal(np.asarray(im), g16)
    with Image.open(tmp_path / "rgb8.png") as im:
        assert im.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(im), rgb8)


def test_pillow_16bit_grey_is_not_truncated(tmp_path):
    a = (np.arange(64 * 64).reshape(64, 64) * 16 + 3).astype(np.uint16)  # many values between 8-bit codes
    Image.fromarray(a).save(tmp_path / "p16.png")
    x = images.load_pattern(tmp_path / "p16.png")
    assert x.shape == (1, 1, 64, 64)
    np.testing.assert_allclose(x[0, 0].numpy(), a / 65535.0, atol=1e-7)
    assert len(torch.unique(x)) == a.size  # 8-bit decoding would give at most 256 values


def test_16bit_rgb_decoded_beyond_pillow(tmp_path):
    a = np.random.default_rng(3).integers(0, 65536, (8, 8, 3), dtype=np.uint16)
    (tmp_path / "rgb16.png").write_bytes(png.encode_png(a))
    x = images.load_image(tmp_path / "rgb16.png")
    np.testing.assert_allclose(x[0].permute(1, 2, 0).numpy(), a / 65535.0, atol=1e-7)


def test_modes_grey_rgba_palette_bilevel(tmp_path):
    rgba = np.random.default_rng(4).integers(0, 256, (6, 6, 4), dtype=np.uint8)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    x = images.load_image(tmp_path / "rgba.png", "rgb")
    np.testing.assert_allclose(x[0].permute(1, 2, 0).numpy(), rgba[..., :3] / 255.0, atol=1e-7)
    xa = images.load_image(tmp_path / "rgba.png", "rgba")
    np.testing.assert_allclose(xa[0, 3].numpy(), rgba[..., 3] / 255.0, atol=1e-7)
    g = rgba[..., 0]
    Image.fromarray(g, "L").save(tmp_path / "g.png")
    xg = images.load_image(tmp_path / "g.png", "rgb")
    assert xg.shape == (1, 3, 6, 6) and torch.equal(xg[:, 0], xg[:, 2])
    gray = images.load_image(tmp_path / "rgba.png", "gray")
    want = (rgba[..., :3] / 255.0 * np.array(images.LUMA)).sum(-1)
    np.testing.assert_allclose(gray[0, 0].numpy(), want, atol=1e-6)
    pal = Image.fromarray(rgba[..., :3], "RGB").convert("P", palette=Image.Palette.ADAPTIVE, colors=8)
    pal.save(tmp_path / "p.png")
    xp = images.load_image(tmp_path / "p.png")
    np.testing.assert_allclose(xp[0].permute(1, 2, 0).numpy(), np.asarray(pal.convert("RGB")) / 255.0, atol=1e-7)
    Image.fromarray(g > 127).save(tmp_path / "b.png")
    xb = images.load_image(tmp_path / "b.png", "gray")
    assert set(torch.unique(xb).tolist()) <= {0.0, 1.0}


# ------------------------------------------------------------------------------------------------
# crop / resize
# ------------------------------------------------------------------------------------------------
def test_non_square_crop_policies(tmp_path):
    a = np.random.default_rng(5).integers(0, 256, (10, 16, 3), dtype=np.uint8)
    Image.fromarray(a).save(tmp_path / "wide.png")
    with pytest.warns(UserWarning, match="not square"):
        x = images.load_image(tmp_path / "wide.png")
    np.testing.assert_allclose(x[0].permute(1, 2, 0).numpy(), a[:, 3:13] / 255.0, atol=1e-7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert images.load_image(tmp_path / "wide.png", crop="none").shape == (1, 3, 10, 16)
    with pytest.raises(ValueError, match="wide.png.*not square"):
        images.load_image(tmp_path / "wide.png", crop="error")


def test_resize_area_is_box_mean_and_bicubic_stays_in_range(tmp_path):
    a = np.random.default_rng(6).integers(0, 256, (8, 8), dtype=np.uint8)
    Image.fromarray(a).save(tmp_path / "g.png")
    x = images.load_image(tmp_path / "g.png", "gray", size=4)
    want = (a / 255.0).reshape(4, 2, 4, 2).mean((1, 3))
    np.testing.assert_allclose(x[0, 0].numpy(), want, atol=1e-6)
    up = images.load_image(tmp_path / "g.png", "gray", size=(16, 12))
    assert up.shape == (1, 1, 16, 12) and 0.0 <= float(up.min()) and float(up.max()) <= 1.0


# ------------------------------------------------------------------------------------------------
# bad files
# ------------------------------------------------------------------------------------------------
def test_bad_files_name_the_file_and_problem(tmp_path):
    Image.fromarray(np.random.default_rng(7).integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "ok.png")
    Image.fromarray(np.random.default_rng(8).integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "ok.jpg")
    data = (tmp_path / "ok.png").read_bytes()
    with pytest.raises(FileNotFoundError, match=r"okk\.png.*Did you mean: ok\.png"):
        images.load_image(tmp_path / "okk.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.png.*empty \(0 bytes\)"):
        images.load_image(tmp_path / "empty.png")
    (tmp_path / "text.png").write_text("hello, not an image")
    with pytest.raises(ValueError, match=r"text\.png.*not an image"):
        images.load_image(tmp_path / "text.png")
    for n in (len(data) // 2, len(data) - 5):  # Pillow alone loads the second one silently
        (tmp_path / "cut.png").write_bytes(data[:n])
        with pytest.raises(ValueError, match=r"cut\.png.*truncated"):
            images.load_image(tmp_path / "cut.png")
    bad = bytearray(data)
    bad[60] ^= 0xFF
    (tmp_path / "crc.png").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match=r"crc\.png.*(CRC|corrupt)"):
        images.load_image(tmp_path / "crc.png")
    jpg = (tmp_path / "ok.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(jpg[: len(jpg) // 2])
    with pytest.raises(ValueError, match=r"cut\.jpg.*truncated"):
        images.load_image(tmp_path / "cut.jpg")
    with pytest.raises(ValueError, match="is a folder"):
        images.load_image(tmp_path)
    with pytest.raises(ValueError, match="mode"):
        images.load_image(tmp_path / "ok.png", mode="cmyk")


def test_exr_round_trip_and_nan_rejected(tmp_path):
    a = torch.rand(1, 3, 5, 7, generator=torch.Generator().manual_seed(1)) * 3.0  # HDR values
    images.save_image(tmp_path / "r.exr", a)
    assert torch.equal(images.load_image(tmp_path / "r.exr", crop="none"), a)
    g = torch.rand(1, 1, 5, 7)
    images.save_image(tmp_path / "g.exr", g)
    assert torch.equal(images.load_image(tmp_path / "g.exr", "gray", crop="none"), g)
    assert images.load_photo(tmp_path / "r.exr", crop="none").max() <= 1.0
    a[0, 1, 2, 3] = float("nan")
    exr.write_exr(tmp_path / "nan.exr", {"R": a[0, 0].numpy(), "G": a[0, 1].numpy(), "B": a[0, 2].numpy()})
    with pytest.raises(ValueError, match=r"nan\.exr.*NaN"):
        images.load_image(tmp_path / "nan.exr", crop="none")
    (tmp_path / "fake.exr").write_bytes(b"v/1\x01" + b"\x00" * 40)
    with pytest.raises(ValueError, match=r"fake\.exr.*OpenEXR"):
        images.load_image(tmp_path / "fake.exr")


def test_save_image_png_8_16_jpg_and_errors(tmp_path):
    x = torch.rand(1, 3, 6, 6, generator=torch.Generator().manual_seed(2))
    images.save_image(tmp_path / "a.png", x)
    assert (images.load_image(tmp_path / "a.png") - x).abs().max() <= 0.5 / 255 + 1e-6
    images.save_image(tmp_path / "a16.png", x, bits=16)
    assert (images.load_image(tmp_path / "a16.png") - x).abs().max() <= 0.5 / 65535 + 1e-7
    images.save_image(tmp_path / "lin.png", x, linear=True)
    assert (images.load_image(tmp_path / "lin.png") - x.clamp(1e-6, 1) ** (1 / 2.2)).abs().max() <= 0.5 / 255 + 1e-6
    images.save_image(tmp_path / "a.jpg", x)
    assert images.load_image(tmp_path / "a.jpg").shape == (1, 3, 6, 6)
    images.save_image(tmp_path / "g.png", x[0, 0])  # (H, W)
    assert images.load_image(tmp_path / "g.png", "gray").shape == (1, 1, 6, 6)
    with pytest.raises(ValueError, match="batch of 2"):
        images.save_image(tmp_path / "b.png", torch.rand(2, 3, 4, 4))
    with pytest.raises(ValueError, match="NaN"):
        images.save_image(tmp_path / "n.png", torch.full((1, 3, 2, 2), float("nan")))


def test_save_image_is_atomic(tmp_path, monkeypatch):
    f = tmp_path / "keep.png"
    images.save_image(f, torch.zeros(1, 3, 4, 4))
    before = f.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(images, "encode_png", boom)
    with pytest.raises(RuntimeError):
        images.save_image(f, torch.ones(1, 3, 4, 4))
    assert f.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]


# ------------------------------------------------------------------------------------------------
# material folders
# ------------------------------------------------------------------------------------------------
def test_material_folder_files_and_json(tmp_path, rng):
    m = _material(rng)
    out = mio.save_material(m, tmp_path / "mat", extra_meta={"note": "x"})
    names = sorted(p.name for p in out.iterdir())
    assert names == ["albedo.png", "height.png", "maps.exr", "material.json", "metallic.png", "normal.png",
                     "orm.png", "roughness.png"]
    info = json.loads((out / "material.json").read_text())
    assert info["class"] == "metal" and info["height_scale"] == 7.5 and info["resolution"] == [24, 32]
    assert info["relief"]["depth_tile_widths"] == pytest.approx(7.5 / 32)
    assert info["normal_convention"] == "gl" and info["maps"]["albedo"]["encoding"] == "sRGB"
    assert info["meta"] == {"seed": 3, "model": "unit-test", "note": "x"}
    assert info["package"]["name"] == "tilegen_mi" and info["package"]["version"]
    with Image.open(out / "height.png") as im:  # another tool sees a real 16-bit grey file
        assert im.mode.startswith("I;16")
        np.testing.assert_array_equal(np.asarray(im), np.rint(m.height[0, 0].numpy() * 65535))
    with Image.open(out / "orm.png") as im:
        orm = np.asarray(im)
    assert (orm[..., 0] == 255).all()
    np.testing.assert_array_equal(orm[..., 1], np.rint(m.roughness[0, 0].numpy() * 255))
    np.testing.assert_array_equal(orm[..., 2], np.rint(m.metallic[0, 0].numpy() * 255))
    import OpenEXR

    with OpenEXR.File(str(out / "maps.exr"), separate_channels=True) as f:
        assert set(f.channels()) == {"albedo.R", "albedo.G", "albedo.B", "height", "roughness", "metallic",
                                     "normal.X", "normal.Y", "normal.Z"}
        np.testing.assert_array_equal(f.channels()["normal.Z"].pixels, m.normal()[0, 2].numpy())


def test_material_round_trip_exr_exact_png_quantised(tmp_path, rng):
    m = _material(rng)
    mio.save_material(m, tmp_path / "m")
    a = mio.load_material(tmp_path / "m")
    for k in ("albedo", "height", "roughness", "metallic"):
        assert torch.equal(getattr(a, k), getattr(m, k)), k
    assert a.height_scale == 7.5 and a.material_class == "metal" and a.meta["seed"] == 3
    b = mio.load_material(tmp_path / "m", prefer="png")
    assert (linear_to_srgb(b.albedo) - linear_to_srgb(m.albedo)).abs().max() <= 0.5 / 255 + 1e-6
    assert (b.height - m.height).abs().max() <= 0.5 / 65535 + 1e-7
    assert (b.roughness - m.roughness).abs().max() <= 0.5 / 255 + 1e-6
    assert (b.metallic - m.metallic).abs().max() <= 0.5 / 255 + 1e-6


def test_dielectric_has_no_metallic_and_dx_normals_flip_green(tmp_path, rng):
    m = _material(rng, metallic=False, cls="tile", scale=10.0)
    gl = mio.save_material(m, tmp_path / "gl")
    dx = mio.save_material(m, tmp_path / "dx", normal_convention="dx")
    assert not (gl / "metallic.png").exists()
    assert mio.load_material(gl).metallic is None
    n_gl = np.asarray(Image.open(gl / "normal.png")).astype(int)
    n_dx = np.asarray(Image.open(dx / "normal.png")).astype(int)
    np.testing.assert_array_equal(n_gl[..., [0, 2]], n_dx[..., [0, 2]])
    assert np.abs(n_gl[..., 1] + n_dx[..., 1] - 255).max() <= 1
    assert json.loads((dx / "material.json").read_text())["normal_convention"] == "dx"
    want = np.rint((m.normal("gl")[0].permute(1, 2, 0).numpy() * 0.5 + 0.5) * 255)
    np.testing.assert_array_equal(n_gl, want)


def test_saved_normal_map_is_periodic(tmp_path, rng):
    """Rolling the material before saving equals rolling the saved normal map (wrap-around differences)."""
    m = _material(rng, size=(16, 16), metallic=False, cls="stone")
    mio.save_material(m, tmp_path / "a", exr=False)
    mio.save_material(m.roll(5, 11), tmp_path / "b", exr=False)
    na = np.asarray(Image.open(tmp_path / "a" / "normal.png"))
    nb = np.asarray(Image.open(tmp_path / "b" / "normal.png"))
    np.testing.assert_array_equal(np.roll(na, (5, 11), axis=(0, 1)), nb)


def test_batches_and_save_materials(tmp_path, rng):
    m = _material(rng, batch=2, cls="tile", metallic=False)
    m = m.replace(height_scale=torch.tensor([4.0, 9.0]), meta={"seed": [10, 11], "model": "g"})
    with pytest.raises(ValueError, match="save_materials"):
        mio.save_material(m, tmp_path / "x")
    outs = mio.save_materials(m, str(tmp_path / "tile_{:02d}"))
    assert [p.name for p in outs] == ["tile_00", "tile_01"]
    one = mio.load_material(outs[1])
    assert one.height_scale == 9.0 and one.meta["seed"] == 11 and one.meta["model"] == "g"
    assert torch.equal(one.albedo, m.albedo[1:2])


def test_save_material_atomic_and_safe(tmp_path, rng, monkeypatch):
    d = tmp_path / "mat"
    mio.save_material(_material(rng), d)
    before = {p.name: p.read_bytes() for p in d.iterdir()}

    def boom(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(mio, "write_exr", boom)
    with pytest.raises(RuntimeError, match="interrupted"):
        mio.save_material(_material(rng), d)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before  # old folder intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mat"]  # no half-written litter
    monkeypatch.undo()
    new = _material(rng, cls="leather", metallic=False)
    mio.save_material(new, d)  # replacing a material folder works
    assert mio.load_material(d).material_class == "leather" and not (d / "metallic.png").exists()
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a material folder"):
        mio.save_material(new, other)
    assert (other / "keep.txt").read_text() == "mine"


def test_load_material_errors(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match="no such material folder"):
        mio.load_material(tmp_path / "nope")
    d = mio.save_material(_material(rng, metallic=False, cls="tile"), tmp_path / "m")
    (d / "roughness.png").unlink()
    assert mio.load_material(d).roughness.shape == (1, 1, 24, 32)  # the EXR has everything
    with pytest.raises(FileNotFoundError, match="roughness.png"):
        mio.load_material(d, prefer="png")
    images.save_image(d / "roughness.png", torch.rand(1, 1, 8, 8))
    with pytest.raises(ValueError, match="different sizes"):
        mio.load_material(d, prefer="png")
    bare = tmp_path / "bare"
    bare.mkdir()
    m = _material(rng, metallic=False, cls="tile")
    images.save_image(bare / "albedo.png", linear_to_srgb(m.albedo))
    images.save_image(bare / "height.png", m.height, bits=16)
    images.save_image(bare / "roughness.png", m.roughness)
    with pytest.warns(UserWarning, match="no material.json"):
        got = mio.load_material(bare)
    assert got.height_scale == mio.DEFAULT_HEIGHT_SCALE and got.material_class is None


# ------------------------------------------------------------------------------------------------
# the real patterns and photos (read from ../shared, never copied)
# ------------------------------------------------------------------------------------------------
def test_real_tile_patterns_load(photos_dir):
    files = sorted((photos_dir / "patterns" / "tile").glob("*.png"))
    if not files:
        pytest.skip("no tile patterns")
    bits = set()
    for f in files:
        _, info = images.decode_image(f)
        bits.add(info["bits"])
        p = images.load_pattern(f, size=128)
        assert p.shape == (1, 1, 128, 128), f
        assert 0.0 <= float(p.min()) and float(p.max()) <= 1.0, f
        assert 0.7 <= float(p.mean()) <= 0.94, (f, float(p.mean()))
    assert bits == {8, 16}


def test_real_photo_loads(photos_dir):
    manifest = json.loads((photos_dir / "manifest.json").read_text())
    entry = manifest["photos"][0]
    x = images.load_photo(photos_dir / entry["photo"], size=64)
    assert x.shape == (1, 3, 64, 64) and 0.0 <= float(x.min()) and float(x.max()) <= 1.0
    assert float(x.std()) > 0.01


def test_luminance_is_linear_grey_preserving_and_checks_shape():
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(2, 3, 5, 7, generator=g), torch.rand(2, 3, 5, 7, generator=g)
    assert luminance(a).shape == (2, 1, 5, 7)
    assert torch.allclose(luminance(2 * a + b), 2 * luminance(a) + luminance(b), atol=1e-6)
    grey = torch.rand(2, 1, 5, 7, generator=g)
    assert torch.allclose(luminance(grey.expand(-1, 3, -1, -1)), grey, atol=1e-6)
    green = torch.zeros(1, 3, 1, 1)
    green[:, 1] = 1
    assert float(luminance(green)) == pytest.approx(0.7152)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        luminance(torch.zeros(3, 4, 4))
