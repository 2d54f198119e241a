"""Where the phone was: its intrinsics (focal length from EXIF, else a default field of view) and its pose
from the marker corners (``cv2.solvePnP``), as the camera centre in the sheet frame (cm).

Focal length, in this order:

1. ``--fov DEG`` (the photo's *diagonal* field of view) when given;
2. EXIF ``FocalLengthIn35mmFilm`` (what phones write): ``f_px = f35 * diagonal_px / 43.27`` (43.27 mm is
   the diagonal of a 36 x 24 mm frame);
3. EXIF ``FocalLength`` with ``FocalPlaneXResolution`` (sensor pixels per unit), scaled by the photo's
   width over ``ExifImageWidth`` when the photo was resized;
4. :data:`DEFAULT_FOV`: 79.5 degrees diagonal, a phone's main camera (26 mm equivalent).

The principal point is the photo's centre; lens distortion is taken as corrected (phones do it in the
camera). The homography used to rectify the sample does not depend on the focal length; the camera
position (hence the flash distance the capture models) scales with it.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .detect import Detection
from .sheet import cv2_module

__all__ = ["DEFAULT_FOV", "FULL_FRAME_DIAGONAL_MM", "Intrinsics", "Pose", "intrinsics", "exif_focal_px",
           "estimate_pose", "fov_to_focal"]

#: diagonal field of view (degrees) assumed without EXIF or --fov: a phone's 26 mm-equivalent main camera
DEFAULT_FOV = 79.5
#: the diagonal of a 36 x 24 mm frame (what "35 mm equivalent" focal lengths refer to)
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal length and principal point in pixels, and where the focal length came from."""

    focal_px: float
    cx: float
    cy: float
    source: str

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.focal_px, 0, self.cx], [0, self.focal_px, self.cy], [0, 0, 1]], np.float64)


@dataclass(frozen=True)
class Pose:
    """A camera pose: ``x_cam = R x_sheet + t``; ``camera_cm`` its centre in the sheet frame."""

    rotation: np.ndarray
    translation: np.ndarray
    camera_cm: np.ndarray
    rms_px: float


def fov_to_focal(width: int, height: int, fov_deg: float) -> float:
    """Focal length (pixels) of a diagonal field of view."""
    return 0.5 * math.hypot(width, height) / math.tan(math.radians(fov_deg) / 2)


def _rational(v) -> float | None:
    try:
        x = float(v[0]) / float(v[1]) if isinstance(v, tuple) else float(v)
    except (TypeError, ValueError, ZeroDivisionError, IndexError):
        return None
    return x if math.isfinite(x) and x > 0 else None


def exif_focal_px(path: str | os.PathLike, width: int, height: int) -> tuple[float, str] | None:
    """(focal length in pixels, description) from the photo's EXIF, or None when it holds none usable."""
    from PIL import ExifTags, Image

    try:
        with Image.open(path) as im:
            ifd = im.getexif().get_ifd(ExifTags.IFD.Exif)
    except Exception:  # no EXIF or an unreadable block: fall back to the default field of view
        return None
    f35 = _rational(ifd.get(ExifTags.Base.FocalLengthIn35mmFilm))
    if f35:
        return f35 * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM, f"EXIF 35 mm-equivalent {f35:g} mm"
    f = _rational(ifd.get(ExifTags.Base.FocalLength))
    res = _rational(ifd.get(ExifTags.Base.FocalPlaneXResolution))
    unit = _UNIT_MM.get(ifd.get(ExifTags.Base.FocalPlaneResolutionUnit, 2))
    if f and res and unit:
        full_w = _rational(ifd.get(ExifTags.Base.ExifImageWidth)) or max(width, height)
        return f * res / unit * max(width, height) / full_w, f"EXIF focal length {f:g} mm"
    return None


def intrinsics(path, width: int, height: int, fov: float | None = None) -> Intrinsics:
    """The photo's intrinsics (see the module docstring for the order of sources)."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    if fov is not None:
        return Intrinsics(fov_to_focal(width, height, fov), cx, cy, f"--fov {fov:g} (diagonal)")
    ex = exif_focal_px(path, width, height) if path is not None else None
    if ex is not None:
        return Intrinsics(ex[0], cx, cy, ex[1])
    return Intrinsics(fov_to_focal(width, height, DEFAULT_FOV), cx, cy,
                      f"default {DEFAULT_FOV:g} degrees diagonal (no EXIF focal length; set --fov)")


def estimate_pose(det: Detection, cam: Intrinsics, name: str = "photo") -> Pose:
    """The camera pose from the detected corners (IPPE for the planar sheet, refined by Levenberg-Marquardt).

    Raises:
        InputError: the camera comes out below the sheet (a mirrored photo, e.g. from a front camera).
    """
    cv2 = cv2_module()
    obj = np.c_[det.sheet_pts, np.zeros(len(det.sheet_pts))].astype(np.float64)
    img = det.image_pts.astype(np.float64)
    k = cam.matrix
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise InputError(f"{name}: no camera pose fits the {len(det.ids)} markers found; use a photo with the "
                         f"sheet flat")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, None, rvec, tvec)
    r, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    centre = -r.T @ t
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, 1))))
    if centre[2] <= 0:
        raise InputError(f"{name}: the camera comes out below the sheet (a mirrored photo?); use the back camera's "
                         f"photo as it was taken")
    return Pose(r, t, centre, rms)
