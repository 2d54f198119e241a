"""Finding the sheet in a photo: AprilTag 36h11 markers (OpenCV ``aruco``), their corners matched to the
sheet's layout, and the homography from the sheet plane (cm) to the photo (pixels).

Large photos are searched at a reduced size (longer side :data:`DETECT_SIDE` pixels, where the detector's
thresholds suit the markers' size) and the corners are then refined to sub-pixel accuracy on the full
photo. Corners that disagree with the homography of the others (RANSAC, :data:`RANSAC_PX` photo pixels at
the detection size) drop their marker; at least :data:`MIN_MARKERS` markers must remain.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .sheet import DEFAULT_LAYOUT, DICTIONARY, SheetLayout, cv2_module

__all__ = ["Detection", "detect_sheet", "MIN_MARKERS", "DETECT_SIDE", "to_grey8"]

#: the fewest markers a photo must show (16 corners spread around the sample square)
MIN_MARKERS = 4
#: the longer side (pixels) photos are searched at
DETECT_SIDE = 1600
#: corners farther than this (pixels at the detection size) from the homography of the others are outliers
RANSAC_PX = 2.0


@dataclass
class Detection:
    """The sheet found in one photo.

    Attributes:
        ids: (K,) marker ids used.
        image_pts: (4K, 2) their corners in the photo (pixels; OpenCV's convention: pixel centres at integers).
        sheet_pts: (4K, 2) the same corners on the sheet (cm, sheet frame).
        homography: (3, 3) sheet cm -> photo pixels (homogeneous).
        image_size: (width, height) of the photo.
        dropped: ids found but not used (outliers, duplicates, not on this sheet).
    """

    ids: np.ndarray
    image_pts: np.ndarray
    sheet_pts: np.ndarray
    homography: np.ndarray
    image_size: tuple
    dropped: list = field(default_factory=list)

    def project(self, pts_cm: np.ndarray) -> np.ndarray:
        """(N, 2) sheet points (cm) -> (N, 2) photo pixels."""
        p = np.c_[np.asarray(pts_cm, np.float64), np.ones(len(pts_cm))] @ self.homography.T
        return p[:, :2] / p[:, 2:]


def to_grey8(display: np.ndarray) -> np.ndarray:
    """(H, W, 3) display-encoded [0, 1] -> (H, W) uint8 luma (what the detector reads)."""
    g = display[..., 0] * 0.299 + display[..., 1] * 0.587 + display[..., 2] * 0.114
    return np.clip(np.rint(g * 255), 0, 255).astype(np.uint8)


def _detector(cv2):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refined below, on the full photo
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY)), params)


def _find(cv2, grey: np.ndarray) -> tuple[list, list]:
    """(corners (4, 2) per marker at full resolution, ids) of every marker the detector decodes."""
    h, w = grey.shape
    s = min(1.0, DETECT_SIDE / max(h, w))
    small = grey if s == 1.0 else cv2.resize(grey, (int(round(w * s)), int(round(h * s))), interpolation=cv2.INTER_AREA)
    corners, ids, _ = _detector(cv2).detectMarkers(small)
    if ids is None or not len(ids):
        return [], []
    found = []
    for c in corners:
        c = np.asarray(c, np.float64).reshape(4, 2)
        c = (c + 0.5) / s - 0.5 if s != 1.0 else c  # pixel-centre convention kept across the resize
        side = float(np.mean(np.linalg.norm(c - np.roll(c, 1, 0), axis=1)))
        win = int(max(2, min(side / 16, 25)))  # half a cell either side of the corner
        ref = cv2.cornerSubPix(grey, c.astype(np.float32).reshape(-1, 1, 2), (win, win), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.01))
        found.append(ref.reshape(4, 2).astype(np.float64))
    return found, [int(i) for i in np.asarray(ids).reshape(-1)]


def detect_sheet(grey: np.ndarray, marker_cm: float, name: str = "photo",
                 layout: SheetLayout = DEFAULT_LAYOUT) -> Detection:
    """Find the sheet's markers in a photo and the sheet -> photo homography.

    Args:
        grey: (H, W) uint8 photo (:func:`to_grey8`).
        marker_cm: the printed marker side in cm (scales the layout).
        name: the photo's name, for messages.

    Raises:
        InputError: fewer than :data:`MIN_MARKERS` usable markers (the message names the photo, the count and
            the fix).
    """
    cv2 = cv2_module()
    h, w = grey.shape
    found, ids = _find(cv2, grey)
    layout_corners = layout.corners(layout.scale_to(marker_cm))
    dropped = [i for i in ids if i not in layout_corners or ids.count(i) > 1]
    keep = [(c, i) for c, i in zip(found, ids) if i not in dropped]
    hint = ("photograph the printed sheet (tilegen rectify --sheet sheet.pdf) flat, in focus and without glare on "
            "the markers, with the whole sample square and the markers around it in the frame")
    if len(keep) < MIN_MARKERS:
        what = "no markers of the sheet" if not keep else f"only {len(keep)} of the sheet's markers (ids " \
                                                          f"{sorted(i for _, i in keep)})"
        raise InputError(f"{name}: found {what}; needs at least {MIN_MARKERS}: {hint}")
    img = np.concatenate([c for c, _ in keep])
    sheet = np.concatenate([layout_corners[i] for _, i in keep])
    s = max(1.0, max(h, w) / DETECT_SIDE)
    hmat, inl = cv2.findHomography(sheet, img, cv2.RANSAC, RANSAC_PX * s)
    if hmat is None:
        raise InputError(f"{name}: the {len(keep)} markers found do not fit one flat sheet; {hint}")
    ok = np.asarray(inl).reshape(len(keep), 4).all(1)
    dropped += [i for (_, i), good in zip(keep, ok) if not good]
    keep = [k for k, good in zip(keep, ok) if good]
    if len(keep) < MIN_MARKERS:
        raise InputError(f"{name}: only {len(keep)} markers agree on the sheet's position (needs {MIN_MARKERS}); is "
                         f"the sheet flat? {hint}")
    img = np.concatenate([c for c, _ in keep])
    sheet = np.concatenate([layout_corners[i] for _, i in keep])
    hmat, _ = cv2.findHomography(sheet, img, 0)
    return Detection(np.array([i for _, i in keep]), img, sheet, hmat / hmat[2, 2], (int(w), int(h)), sorted(dropped))
