"""Phone photos of the marker sheet -> the capture layout: per photo the sheet (:mod:`.detect`), the camera
(:mod:`.camera`) and the rectified sample square (:mod:`.warp`); for the set, the folder ``00.png, 01.png,
...`` + ``parameters.json`` that ``tilegen capture`` and ``tilegen validate`` read
(:func:`tilegen_mi.capture.views.write_capture_folder`), with ``rectify.json`` (what was found in every
photo) and ``detections.png`` (every photo with its markers and the sample square outlined).

Geometry written: ``image_size`` = the sample square's side in cm (the cut-out, from ``--marker-size``);
per photo ``camera_pos`` = the camera centre (cm; origin at the square's centre, x right, y toward the
sheet's top edge, z up) and ``light_pos`` = the same point (the flash at the camera); ``light_pow`` =
``--light-power`` (W/sr in the layout's cm units; the capture fits the overall level, so this is its start).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import torch

from ..capture.views import PARAMS_FILE, View, write_capture_folder
from ..jsonio import write_json
from ..maps import load_image, load_photo
from ..maps.color import linear_to_srgb, srgb_to_linear
from ..maps.exr import is_exr
from ..output import OutputFolder
from ..render.builtin import PLANE_SIZE
from .camera import Intrinsics, Pose, estimate_pose, intrinsics
from .detect import DETECT_SIDE, Detection, detect_sheet, to_grey8
from .sheet import DEFAULT_LAYOUT, DICTIONARY, SheetLayout, cv2_module
from .warp import photo_pixels_per_output_pixel, rectify_linear, sample_corners

__all__ = ["RectifiedPhoto", "rectify_photo", "rectify_photos", "write_layout", "RECORD_FILE", "DEFAULT_POWER"]

RECORD_FILE = "rectify.json"
#: the flash's radiant intensity written as ``light_pow`` (W/sr with lengths in cm: a phone flash)
DEFAULT_POWER = 1500.0
#: a reprojection error (rms, pixels at the detection size) above which the photo gets a notice
MAX_RMS_PX = 3.0
#: the height of the photos in ``detections.png``
PREVIEW_HEIGHT = 320


@dataclass
class RectifiedPhoto:
    """One photo: where it came from, what was found, and its rectified sample square."""

    source: Path
    image: torch.Tensor                   # (1, 3, N, N) sRGB-encoded in [0, 1]
    detection: Detection
    camera: Intrinsics
    pose: Pose
    density: float                        # photo pixels per output pixel
    preview: np.ndarray                   # the photo, display-encoded, :data:`PREVIEW_HEIGHT` pixels high
    notices: list = field(default_factory=list)

    def summary(self) -> dict:
        c = self.pose.camera_cm
        return {"source": str(self.source), "photo_size": list(self.detection.image_size),
                "markers": len(self.detection.ids), "ids": [int(i) for i in self.detection.ids],
                "dropped_ids": [int(i) for i in self.detection.dropped], "focal_px": self.camera.focal_px,
                "focal_source": self.camera.source, "reprojection_rms_px": self.pose.rms_px,
                "camera_cm": [float(v) for v in c], "distance_cm": float(np.linalg.norm(c)),
                "photo_pixels_per_output_pixel": self.density, "notices": self.notices}


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(linear (H, W, 3), display (H, W, 3)) float32 of a photo: PNG/JPEG are sRGB, EXR is linear."""
    if is_exr(path):
        lin = load_image(path, "rgb", crop="none")[0].permute(1, 2, 0).numpy()
        lin = lin / max(float(np.percentile(lin, 99.9)), 1e-12)
        return lin.astype(np.float32), linear_to_srgb(lin).astype(np.float32)
    disp = load_photo(path, crop="none")[0].permute(1, 2, 0).numpy()
    return srgb_to_linear(disp).astype(np.float32), disp


def rectify_photo(path, marker_cm: float, size: int, fov: Optional[float] = None,
                  layout: SheetLayout = DEFAULT_LAYOUT) -> RectifiedPhoto:
    """Find the sheet in one photo, its camera, and the (size x size) rectified sample square.

    Raises:
        InputFileNotFound, InputError: naming the photo and the fix (unreadable file, too few markers, the
            sample square out of the frame).
    """
    path = Path(path)
    name = str(path)
    lin, disp = _load(path)
    h, w = lin.shape[:2]
    det = detect_sheet(to_grey8(disp), marker_cm, name, layout)
    cam = intrinsics(path, w, h, fov)
    pose = estimate_pose(det, cam, name)
    side = layout.sample_side_cm(marker_cm)
    rect = rectify_linear(lin, det, side, size, name)
    img = torch.from_numpy(np.ascontiguousarray(linear_to_srgb(rect).transpose(2, 0, 1))).float()[None]
    density = photo_pixels_per_output_pixel(det, side, size)
    notes = []
    if density < 1:
        notes.append(f"{name}: the sample square spans only {density * size:.0f} photo pixels, upscaled to {size}; "
                     f"take the photo closer or at a higher resolution, or use a smaller --size")
    if pose.rms_px > MAX_RMS_PX * max(1.0, max(w, h) / DETECT_SIDE):
        notes.append(f"{name}: the markers fit the flat sheet only to {pose.rms_px:.1f} px (rms); check that the "
                     f"sheet lies flat and that the marker sizes are even (printed at one scale)")
    if det.dropped:
        notes.append(f"{name}: markers {det.dropped} not used (outliers, repeated or not on this sheet)")
    cv2 = cv2_module()
    pw = max(1, int(round(w * PREVIEW_HEIGHT / h)))
    preview = cv2.resize(disp, (pw, PREVIEW_HEIGHT), interpolation=cv2.INTER_AREA)
    return RectifiedPhoto(path, img, det, cam, pose, density, preview, notes)


def rectify_photos(paths: Sequence, marker_cm: float, size: int, fov: Optional[float] = None,
                   layout: SheetLayout = DEFAULT_LAYOUT, notice: Callable = print) -> list[RectifiedPhoto]:
    """:func:`rectify_photo` for every photo, in order (the first bad photo raises)."""
    out = []
    for p in paths:
        r = rectify_photo(p, marker_cm, size, fov, layout)
        for n in r.notices:
            notice(f"notice: {n}")
        out.append(r)
    return out


def _overview(photos: Sequence[RectifiedPhoto], side_cm: float) -> np.ndarray:
    """Every photo's preview with its markers (blue) and the sample square (green) outlined, side by side."""
    cv2 = cv2_module()
    tiles = []
    for r in photos:
        img = np.ascontiguousarray(r.preview.copy())
        s = img.shape[0] / r.detection.image_size[1]

        def draw(q, colour, width):
            cv2.polylines(img, [np.rint((q + 0.5) * s - 0.5).astype(np.int32)], True, colour, width, cv2.LINE_AA)

        for q in r.detection.image_pts.reshape(-1, 4, 2):
            draw(q, (0.1, 0.3, 1.0), 1)
        draw(r.detection.project(sample_corners(side_cm)), (0.1, 0.9, 0.2), 2)
        tiles.append(img)
    return np.concatenate(tiles, 1)


def write_layout(out: OutputFolder, photos: Sequence[RectifiedPhoto], marker_cm: float,
                 light_power: float = DEFAULT_POWER, layout: SheetLayout = DEFAULT_LAYOUT) -> Path:
    """Write the capture layout (see the module docstring) into ``out`` in one atomic swap."""
    from ..maps import save_image

    side = layout.sample_side_cm(marker_cm)
    s = PLANE_SIZE / side  # cm -> plane units (write_capture_folder converts back)
    views = [View(tuple(float(v) * s for v in r.pose.camera_cm), None, float(light_power) * s * s,
                  name=r.source.name) for r in photos]
    record = {"sheet": {"dictionary": DICTIONARY, "marker_cm": float(marker_cm), "sample_side_cm": side,
                        "marker_mm_nominal": layout.marker_mm, "cutout_mm_nominal": layout.cutout_mm},
              "size": int(photos[0].image.shape[-1]), "light_power": float(light_power), "parameters": PARAMS_FILE,
              "photos": [dict(r.summary(), image=f"{k:02d}.png") for k, r in enumerate(photos)]}
    with out.write() as d:
        write_capture_folder(d, [r.image for r in photos], views, image_size_cm=side)
        save_image(d / "detections.png", _overview(photos, side))
        write_json(d / RECORD_FILE, record)
    return out.path

