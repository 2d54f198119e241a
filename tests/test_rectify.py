"""``tilegen rectify``: marker sheet, detection, camera pose and rectification, on Mitsuba renders of the
sheet with a material in the cut-out, seen from known phone-like camera poses (16-19 cm above the 6.85 cm
sample square, up to 3 cm off-centre, rolled, the flash at the camera, 800x600 photos, 8-bit sRGB).

Ground truth for the rectified images: the *same photo's radiance re-projected*. A rectified flash photo
holds, at pixel (i, j), the radiance that plane point x_ij sends toward the camera under the flash at the
camera; the highlight moves with the viewpoint, so a top view from (0, 0, h) would not be what an ideal
rectification gives. The ground truth is therefore the rectified render (``RectifiedMitsubaRenderer``) of
the material from the photo's true camera position with the same flash and BSDF, 8-bit sRGB as the photo:
what is left is the rectification's own error (marker corners, homography, resampling, 8-bit). The
material is drawn in the photo's scene as texel blocks (:mod:`tilegen_mi.rectify.synth`), so its value at
a texel centre (what the ground truth samples) is its value over the whole texel.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from tilegen_mi.cli import main  # noqa: E402
from tilegen_mi.rectify.sheet import DEFAULT_LAYOUT  # noqa: E402

N = 64                      # rectified side (pixels) and the material's resolution
MARKER_CM = 1.6
FOV = 70.0                  # diagonal field of view of the rendered photos
SIZE = (800, 600)
POWER = 1500.0
#: (camera, look-at target, image up) in cm, sheet frame
POSES = [((0.0, 0.0, 17.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
         ((3.0, 0.0, 16.0), (0.5, 0.0, 0.0), (0.34, 0.94, 0.0)),
         ((-2.0, -2.0, 18.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
         ((1.5, 2.5, 19.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))]


def _srgb8(linear: np.ndarray) -> np.ndarray:
    from tilegen_mi.maps.color import linear_to_srgb

    return np.rint(linear_to_srgb(np.clip(linear, 0, 1)) * 255) / 255


def _true_views(side_cm: float):
    from tilegen_mi.capture.views import View

    s = 4.0 / side_cm
    return [View(tuple(v * s for v in cam), None, POWER * s * s, name=f"{k:02d}") for k, (cam, _, _) in enumerate(POSES)]


@pytest.fixture(scope="module")
def rendered(mi_module, tmp_path_factory):
    """The photos (PNG files), the material and the ground-truth rectified views (8-bit sRGB, (N, N, 3))."""
    from tilegen_mi.data import sample_material
    from tilegen_mi.maps import save_image
    from tilegen_mi.render.rectified import RectifiedMitsubaRenderer
    from tilegen_mi.rectify.synth import PhonePose, render_marker_photo

    t0 = time.perf_counter()
    d = tmp_path_factory.mktemp("marker_photos")
    mat, _ = sample_material("tile", 9001, N)
    paths = []
    for k, (cam, target, up) in enumerate(POSES):
        lin = render_marker_photo(mat, PhonePose(cam, target, up), MARKER_CM, size=SIZE, fov_deg=FOV,
                                  intensity=POWER, spp=16)
        paths.append(save_image(d / f"photo{k}.png", _srgb8(lin)))
    side = DEFAULT_LAYOUT.sample_side_cm(MARKER_CM)
    with torch.no_grad():
        gt = RectifiedMitsubaRenderer(_true_views(side))(mat)
    truth = [_srgb8(g.permute(1, 2, 0).numpy()) for g in gt]
    print(f"rendered {len(POSES)} photos and the ground truth in {time.perf_counter() - t0:.1f} s")
    return {"paths": paths, "material": mat, "truth": truth, "side": side, "dir": d}


@pytest.fixture(scope="module")
def rectified(rendered):
    from tilegen_mi.rectify.photos import rectify_photos

    return rectify_photos(rendered["paths"], MARKER_CM, N, fov=FOV, notice=lambda m: None)


# -- the sheet ----------------------------------------------------------------------------------------
def test_sheet_layout_has_40_separate_markers_around_the_cutout():
    lay = DEFAULT_LAYOUT
    c = lay.centres()
    assert [i for i, _, _ in c] == list(range(40))
    xy = np.array([(x, y) for _, x, y in c])
    d = np.abs(xy[:, None] - xy[None]).max(-1) + np.eye(len(xy)) * 1e9
    assert d.min() >= lay.marker_mm + lay.gap_mm - 1e-9        # at least one gap between markers
    assert (np.abs(xy).max(1) - lay.marker_mm / 2 >= lay.cutout_mm / 2 + lay.gap_mm - 1e-9).all()
    assert lay.sample_side_cm(1.6) == pytest.approx(6.85)


def test_shipped_sheet_is_the_layout(tmp_path):
    """The shipped PNG is what the code draws (no drift between the print and the layout), the PDF is A4."""
    from PIL import Image

    from tilegen_mi.rectify.sheet import PAGE_MM, page_image, shipped_sheet, write_sheet

    shipped = np.array(Image.open(shipped_sheet(".png")).convert("L"))
    fresh = write_sheet(tmp_path / "s.png")
    assert np.array_equal(shipped, np.array(Image.open(fresh).convert("L")))
    assert shipped.shape == page_image().shape
    pdf = shipped_sheet(".pdf").read_bytes()
    box = [float(v) for v in pdf.split(b"/MediaBox [")[1].split(b"]")[0].split()]
    assert box[2] / 72 * 25.4 == pytest.approx(PAGE_MM[0], abs=0.2)
    assert box[3] / 72 * 25.4 == pytest.approx(PAGE_MM[1], abs=0.2)
    # every marker of the printed page is found, at 300 dpi
    from tilegen_mi.rectify.detect import detect_sheet

    det = detect_sheet(shipped, 1.6, "sheet")
    assert sorted(det.ids.tolist()) == list(range(40))


def test_sheet_command_copies_the_shipped_pdf_and_png(tmp_path, capsys):
    from tilegen_mi.rectify.sheet import shipped_sheet

    for suffix in (".pdf", ".png"):
        assert main(["rectify", "--sheet", str(tmp_path / f"m{suffix}")]) == 0
        assert (tmp_path / f"m{suffix}").read_bytes() == shipped_sheet(suffix).read_bytes()
    assert "print at 100 %" in capsys.readouterr().out


# -- pose and rectification ---------------------------------------------------------------------------
@pytest.mark.usefixtures("mi")
def test_recovered_camera_positions_within_2_percent(rectified):
    errs = []
    for r, (cam, _, _) in zip(rectified, POSES):
        c = np.array(cam)
        errs.append(float(np.linalg.norm(r.pose.camera_cm - c) / np.linalg.norm(c)))
    print("camera position error, % of the camera distance:", [round(100 * e, 3) for e in errs],
          "reprojection rms px:", [round(r.pose.rms_px, 2) for r in rectified])
    assert max(errs) < 0.02


@pytest.mark.usefixtures("mi")
def test_rectified_images_match_the_reprojected_radiance(rendered, rectified):
    b = max(1, round(0.02 * N))
    maes = []
    for r, gt in zip(rectified, rendered["truth"]):
        img = r.image[0].permute(1, 2, 0).numpy()
        assert img.shape == gt.shape == (N, N, 3)
        maes.append(float(np.abs(np.rint(img * 255) / 255 - gt)[b:-b, b:-b].mean()))
    print("rectified vs ground truth, mean absolute error:", [round(m, 4) for m in maes])
    assert max(maes) < 0.02


@pytest.mark.usefixtures("mi")
def test_exif_focal_length_is_used(rendered, tmp_path):
    """A JPEG carrying the 35 mm-equivalent focal length of the render's field of view gives its focal length
    (to EXIF's whole millimetres) and a camera position within 2 %."""
    from PIL import ExifTags, Image

    from tilegen_mi.rectify.camera import FULL_FRAME_DIAGONAL_MM, fov_to_focal
    from tilegen_mi.rectify.photos import rectify_photo

    f35 = round(FULL_FRAME_DIAGONAL_MM / 2 / math.tan(math.radians(FOV) / 2))
    exif = Image.Exif()
    exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] = f35
    p = tmp_path / "phone.jpg"
    Image.open(rendered["paths"][1]).save(p, quality=95, exif=exif)
    r = rectify_photo(p, MARKER_CM, N)
    assert "EXIF" in r.camera.source
    assert r.camera.focal_px == pytest.approx(fov_to_focal(*SIZE, FOV), rel=0.01)
    c = np.array(POSES[1][0])
    assert np.linalg.norm(r.pose.camera_cm - c) / np.linalg.norm(c) < 0.02
    # without EXIF (the PNG) and without --fov: the documented default
    from tilegen_mi.rectify.camera import DEFAULT_FOV, intrinsics

    assert intrinsics(rendered["paths"][0], *SIZE).focal_px == pytest.approx(fov_to_focal(*SIZE, DEFAULT_FOV))


def test_exif_focal_length_from_the_sensor_resolution(tmp_path):
    """Without the 35 mm equivalent: FocalLength x FocalPlaneXResolution, scaled to a resized photo."""
    from PIL import ExifTags, Image

    from tilegen_mi.rectify.camera import exif_focal_px

    exif = Image.Exif()
    ifd = exif.get_ifd(ExifTags.IFD.Exif)
    ifd[ExifTags.Base.FocalLength] = 4.2                  # mm
    ifd[ExifTags.Base.FocalPlaneXResolution] = 4032 / 0.5644  # pixels per cm: a 5.644 mm wide sensor
    ifd[ExifTags.Base.FocalPlaneResolutionUnit] = 3          # cm
    ifd[ExifTags.Base.ExifImageWidth] = 4032
    p = tmp_path / "resized.jpg"
    Image.new("RGB", (1008, 756), "grey").save(p, exif=exif)
    f, src = exif_focal_px(p, 1008, 756)
    assert f == pytest.approx(4.2 / 5.644 * 4032 / 4, rel=1e-3) and "4.2 mm" in src
    Image.new("RGB", (64, 48), "grey").save(tmp_path / "plain.jpg")
    assert exif_focal_px(tmp_path / "plain.jpg", 64, 48) is None


# -- the command and the round trip -------------------------------------------------------------------
def _rectify_cli(rendered, out: Path) -> None:
    argv = ["rectify", *map(str, rendered["paths"]), "--marker-size", str(MARKER_CM), "--fov", str(FOV),
            "--size", str(N), "--out", str(out)]
    assert main(argv) == 0


@pytest.mark.usefixtures("mi")
def test_layout_is_what_capture_reads(rendered, tmp_path):
    from tilegen_mi.capture.views import load_capture_folder

    out = tmp_path / "layout"
    _rectify_cli(rendered, out)
    imgs, views = load_capture_folder(out)
    assert [p.name for p in imgs] == ["00.png", "01.png", "02.png", "03.png"]
    params = json.loads((out / "parameters.json").read_text())
    assert params["image_size"] == pytest.approx(rendered["side"])
    for v, t in zip(views, _true_views(rendered["side"])):
        d = np.linalg.norm(np.array(t.camera_pos))
        assert np.linalg.norm(np.array(v.camera_pos) - t.camera_pos) / d < 0.02
        assert v.colocated
        assert float(v.intensity) == pytest.approx(float(t.intensity))
    rec = json.loads((out / "rectify.json").read_text())
    assert len(rec["photos"]) == 4 and rec["sheet"]["marker_cm"] == MARKER_CM
    assert (out / "detections.png").is_file()
    # a second run replaces its own output
    _rectify_cli(rendered, out)


def _round_trip(rendered, tmp_path, renderer: str, steps: int) -> dict:
    layout, cap = tmp_path / "layout", tmp_path / "cap"
    _rectify_cli(rendered, layout)
    assert main(["capture", str(layout), "--class", "stone", "--method", "pixel", "--size", "32", "--steps",
                 str(steps), "--lr", "0.1", "--renderer", renderer, "--no-tiled", "--leave-out", "3",
                 "--out", str(cap)]) == 0
    assert main(["validate", str(cap), str(layout / "03.png"), "--params", str(layout / "parameters.json"),
                 "--index", "3", "--renderer", renderer, "--out", str(tmp_path / "val")]) == 0
    rep = json.loads((tmp_path / "val" / "validate.json").read_text())
    true = _true_views(rendered["side"])[3]
    assert np.linalg.norm(np.array(rep["view"]["camera_pos"]) - true.camera_pos) / np.linalg.norm(true.camera_pos) \
        < 0.02
    return rep


@pytest.mark.usefixtures("mi")
def test_round_trip_rectify_capture_validate(rendered, tmp_path):
    """rectify -> capture (3 photos, the 4th held out) -> validate on the held-out photo, in a few steps."""
    t0 = time.perf_counter()
    rep = _round_trip(rendered, tmp_path, "builtin", 2)
    print(f"round trip (builtin, 2 steps) in {time.perf_counter() - t0:.1f} s: style {rep['style_distance']:.4f}, "
          f"colour error {rep['mean_colour_error']:.4f}")
    assert all(math.isfinite(rep[k]) for k in ("style_distance", "mean_colour_error", "pixel_error"))


@pytest.mark.slow
def test_round_trip_with_mitsuba_beats_a_flat_material(rendered, tmp_path, mi):
    """The same round trip with Mitsuba in the loop and 15 steps: on the held-out photo the capture's
    colour error and style distance are below those of a flat grey material."""
    from tilegen_mi.capture.validate import validate
    from tilegen_mi.capture.views import views_from_params
    from tilegen_mi.maps import Material, save_material

    rep = _round_trip(rendered, tmp_path, "mitsuba", 15)
    flat = tmp_path / "flat"
    save_material(Material(albedo=torch.full((1, 3, 32, 32), 0.5), height=torch.full((1, 1, 32, 32), 0.5),
                           roughness=torch.full((1, 1, 32, 32), 0.5), material_class="stone"), flat)
    view = views_from_params(tmp_path / "layout" / "parameters.json")[3]
    ref = validate(flat, tmp_path / "layout" / "03.png", view)
    print(f"held out: capture style {rep['style_distance']:.4f} colour {rep['mean_colour_error']:.4f}; flat grey "
          f"style {ref['style_distance']:.4f} colour {ref['mean_colour_error']:.4f}")
    assert rep["mean_colour_error"] < ref["mean_colour_error"]
    assert rep["style_distance"] < ref["style_distance"]


@pytest.mark.usefixtures("mi")
def test_without_opencv_the_command_names_the_pip_command(rendered, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "cv2", None)
    code = main(["rectify", str(rendered["paths"][0]), "--marker-size", "1.6", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "pip install" in err[0] and "opencv-python-headless" in err[0]
    assert not (tmp_path / "o").exists()
    # the sheet needs no OpenCV: it is copied from the package
    assert main(["rectify", "--sheet", str(tmp_path / "sheet.pdf")]) == 0
