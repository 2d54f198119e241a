"""Rectification: the sample square of a photo resampled onto the capture layout's square image.

Output pixel (i, j) of an N x N image covers the plane square ``[x_j, x_j+1] x [y_i+1, y_i]`` of the
sample (side ``S`` cm, centred at the cut-out centre; columns along +x, rows along -y, the convention of
:mod:`tilegen_mi.capture.views`): the photo is warped through the sheet -> photo homography onto a grid
``k`` times finer (bilinear), then each k x k block is averaged, a box filter over the output pixel's
footprint. ``k`` follows the photo's resolution on the sample (photo pixels per output pixel, at most
:data:`MAX_SUPERSAMPLE`). Everything happens in linear radiance; the photo is decoded from sRGB before and
the result encoded after (:mod:`tilegen_mi.maps.color`).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .detect import Detection
from .sheet import cv2_module

__all__ = ["sample_corners", "photo_pixels_per_output_pixel", "rectify_linear", "MAX_SUPERSAMPLE"]

MAX_SUPERSAMPLE = 8


def sample_corners(side_cm: float) -> np.ndarray:
    """(4, 2) corners of the sample square (cm, sheet frame): top-left, top-right, bottom-right, bottom-left."""
    h = side_cm / 2
    return np.array([[-h, h], [h, h], [h, -h], [-h, -h]], np.float64)


def photo_pixels_per_output_pixel(det: Detection, side_cm: float, size: int) -> float:
    """The photo's linear resolution on the sample square, in photo pixels per output pixel (the smallest
    side of the projected square over ``size``)."""
    c = det.project(sample_corners(side_cm))
    sides = np.linalg.norm(c - np.roll(c, 1, 0), axis=1)
    return float(sides.min() / size)


def rectify_linear(linear: np.ndarray, det: Detection, side_cm: float, size: int, name: str = "photo") -> np.ndarray:
    """The (size, size, 3) linear sample square of a linear (H, W, 3) photo (see the module docstring).

    Raises:
        InputError: the sample square runs out of the photo.
    """
    cv2 = cv2_module()
    w, h = det.image_size
    corners = det.project(sample_corners(side_cm))
    if not ((corners >= -0.5).all() and (corners[:, 0] <= w - 0.5).all() and (corners[:, 1] <= h - 0.5).all()):
        raise InputError(f"{name}: the sample square runs out of the frame (corners at "
                         f"{np.round(corners).astype(int).tolist()} in a {w}x{h} photo); use a photo with the whole "
                         f"square and a margin of sheet around it in the frame")
    k = int(min(MAX_SUPERSAMPLE, max(1, math.ceil(photo_pixels_per_output_pixel(det, side_cm, size)))))
    m = size * k
    px = side_cm / m
    # fine-grid pixel (u, v) (centre at integers, as OpenCV) -> sheet point (x, y) cm
    grid_to_sheet = np.array([[px, 0.0, (0.5 - m / 2) * px], [0.0, -px, (m / 2 - 0.5) * px], [0.0, 0.0, 1.0]])
    mapping = det.homography @ grid_to_sheet
    fine = cv2.warpPerspective(np.ascontiguousarray(linear, np.float32), mapping, (m, m),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    return fine.reshape(size, k, size, k, -1).mean((1, 3))
