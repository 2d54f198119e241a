"""The printed marker sheet: its layout (where every marker is), its rasterisation, and the printable page.

The sheet is a square window (the *cut-out*, the sample square) surrounded by two rings of AprilTag 36h11
markers (``cv2.aruco.DICT_APRILTAG_36h11``, ids 0-39). AprilTag 36h11 is chosen over the small ArUco
dictionaries because its 587 codes keep a minimum Hamming distance of 11 bits: a phone photo of a glossy,
textured sample beside the sheet practically never decodes as a false marker, and a partly covered or
blurred marker is rejected rather than misread. Its 8x8-cell markers (6x6 data bits plus the black border)
stay readable at the sizes used here (16 mm markers, 60+ pixels wide in a photo from 20 cm).

Coordinates: the *sheet frame* has its origin at the centre of the cut-out, x to the right and y toward the
top edge of the printed page, z out of the paper (toward the camera); lengths are millimetres of the nominal
print (the layout's ``marker_mm`` = 16 mm markers). A print at another scale is handled by measuring a
marker: :meth:`SheetLayout.scale_to` gives the layout in centimetres for the measured marker side.

The printable page (:func:`page_image`, :func:`write_sheet`) is A4 at 300 dpi with the cut-out outlined, its
size and the marker size printed on it, and a 100 mm scale bar to check the print scale;
``tilegen rectify --sheet FILE`` writes it (PDF or PNG). The shipped copies are
``tilegen_mi/rectify/marker_sheet.pdf`` and ``marker_sheet.png``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError

__all__ = ["SheetLayout", "DEFAULT_LAYOUT", "DICTIONARY", "marker_bits", "rasterise", "page_image", "write_sheet",
           "shipped_sheet", "copy_sheet", "PAGE_MM", "DPI"]

#: the OpenCV dictionary of the sheet's markers
DICTIONARY = "DICT_APRILTAG_36h11"
#: the printed page: A4 portrait (mm), rendered at 300 dpi
PAGE_MM = (210.0, 297.0)
DPI = 300
#: where the cut-out centre sits on the page (mm from the left and from the top edge)
PAGE_CENTRE_MM = (105.0, 140.0)


def cv2_module():
    """``cv2`` with its ``aruco`` module, or an InputError naming the pip command."""
    try:
        import cv2
    except ImportError:
        raise InputError("needs OpenCV for marker detection, which is not installed; "
                         "`pip install 'tilegen_mi[rectify]'` (or `pip install opencv-python-headless`)") from None
    if not hasattr(cv2, "aruco"):
        raise InputError(f"the installed OpenCV {cv2.__version__} has no aruco module; "
                         f"`pip install 'opencv-python-headless>=4.8'`")
    return cv2


@dataclass(frozen=True)
class SheetLayout:
    """Where the markers of the sheet are (nominal millimetres, sheet frame; see the module docstring).

    Attributes:
        marker_mm: side of a marker's black square.
        cutout_mm: side of the square cut-out (the sample square).
        gap_mm: white space between the cut-out and the first ring, and at least between markers.
        rings: rings of markers around the cut-out.
    """

    marker_mm: float = 16.0
    cutout_mm: float = 68.5
    gap_mm: float = 4.0
    rings: int = 2

    def centres(self) -> list[tuple[int, float, float]]:
        """(id, x, y) of every marker centre, ids 0, 1, ... ring by ring, clockwise from the top-left corner."""
        out: list[tuple[int, float, float]] = []
        pitch = self.marker_mm + self.gap_mm
        for k in range(self.rings):
            r = self.cutout_mm / 2 + self.gap_mm + self.marker_mm / 2 + k * pitch
            n = max(1, int(math.floor(2 * r / pitch)))
            t = [-r + 2 * r * j / n for j in range(n)]  # n markers per side, the next side takes the corner
            ring = ([(x, r) for x in t] + [(r, -y) for y in t] + [(-x, -r) for x in t] + [(-r, y) for y in t])
            out += [(len(out) + i, float(x), float(y)) for i, (x, y) in enumerate(ring)]
        return out

    @property
    def ids(self) -> list[int]:
        return [i for i, _, _ in self.centres()]

    @property
    def extent_mm(self) -> float:
        """Half the side of the square the markers occupy."""
        return self.cutout_mm / 2 + self.rings * (self.marker_mm + self.gap_mm)

    def corners(self, unit: float = 1.0) -> dict[int, np.ndarray]:
        """id -> (4, 2) marker corners (x, y) times ``unit``, in OpenCV's order (top-left, top-right,
        bottom-right, bottom-left of the upright marker; y points up)."""
        h = self.marker_mm / 2
        offs = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        return {i: (np.array([x, y]) + offs) * unit for i, x, y in self.centres()}

    def scale_to(self, marker_cm: float) -> float:
        """Centimetres per nominal millimetre when a printed marker measures ``marker_cm``."""
        return float(marker_cm) / self.marker_mm

    def sample_side_cm(self, marker_cm: float) -> float:
        """The cut-out's side in cm for a printed marker side of ``marker_cm``."""
        return self.cutout_mm * self.scale_to(marker_cm)


DEFAULT_LAYOUT = SheetLayout()


@lru_cache(maxsize=None)
def marker_bits(marker_id: int) -> np.ndarray:
    """(8, 8) bool cells of one AprilTag 36h11 marker (True = white), border included."""
    cv2 = cv2_module()
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY))
    return cv2.aruco.generateImageMarker(d, int(marker_id), 8, borderBits=1) > 127


def rasterise(layout: SheetLayout, shape: tuple[int, int], px_per_mm: float, centre_px: tuple[float, float],
              ink: float = 0.0, paper: float = 1.0) -> np.ndarray:
    """The markers of ``layout`` drawn on white paper: an (H, W) float image.

    Pixel (row v, column u) covers [u, u + 1) x [v, v + 1); the sheet point (x, y) mm is at
    ``(centre_px[0] + x * px_per_mm, centre_px[1] - y * px_per_mm)``. Every cell edge is rounded to the
    nearest pixel edge, so a marker's outer corners are exact to half a pixel at any resolution.
    """
    h, w = (int(v) for v in shape)
    img = np.full((h, w), float(paper), np.float32)
    m = layout.marker_mm
    for i, x, y in layout.centres():
        bits = marker_bits(i)
        u0, v0 = centre_px[0] + (x - m / 2) * px_per_mm, centre_px[1] - (y + m / 2) * px_per_mm
        edges_u = [int(round(u0 + k * m * px_per_mm / 8)) for k in range(9)]
        edges_v = [int(round(v0 + k * m * px_per_mm / 8)) for k in range(9)]
        for r in range(8):
            for c in range(8):
                if not bits[r, c]:
                    a, b = max(edges_v[r], 0), min(edges_v[r + 1], h)
                    e, f = max(edges_u[c], 0), min(edges_u[c + 1], w)
                    if a < b and e < f:
                        img[a:b, e:f] = ink
    return img


def _text(img, text: str, org_mm, height_mm: float, px_per_mm: float, thick: float = 0.35) -> None:
    cv2 = cv2_module()
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = height_mm * px_per_mm / 22.0  # the font's cap height is ~22 px at scale 1
    org = (int(round(org_mm[0] * px_per_mm)), int(round(org_mm[1] * px_per_mm)))
    cv2.putText(img, text, org, font, scale, 0, max(1, int(round(thick * px_per_mm))), cv2.LINE_AA)


def page_image(layout: SheetLayout = DEFAULT_LAYOUT, dpi: int = DPI) -> np.ndarray:
    """The printable A4 page: (H, W) uint8 grey, the markers, the cut-out outline, labels and a scale bar."""
    cv2 = cv2_module()
    s = dpi / 25.4
    w, h = (int(round(v * s)) for v in PAGE_MM)
    cx, cy = PAGE_CENTRE_MM
    img = (rasterise(layout, (h, w), s, (cx * s, cy * s)) * 255).astype(np.uint8)
    c = layout.cutout_mm / 2
    a, b = (int(round((cx - c) * s)), int(round((cy - c) * s))), (int(round((cx + c) * s)), int(round((cy + c) * s)))
    cv2.rectangle(img, a, b, 0, max(1, int(round(0.25 * s))))
    n = len(layout.ids)
    m_cm = layout.marker_mm / 10
    lines = ["tilegen rectify marker sheet",
             f"AprilTag 36h11 markers, ids 0-{n - 1}. Print at 100 % (actual size, no fit-to-page).",
             f"Marker side {layout.marker_mm:.1f} mm: measure one black square and pass it in cm,",
             f"e.g.  tilegen rectify photos/*.jpg --marker-size {m_cm:.2f} --out capture/",
             f"Cut out the {layout.cutout_mm:.1f} mm square along the line, lay the sheet flat on the sample."]
    for k, t in enumerate(lines):
        _text(img, t, (20, 22 + 9 * k), 5.0 if k == 0 else 3.4, s)
    _text(img, "CUT OUT", (cx - 16, cy - 3), 5.0, s)
    _text(img, f"{layout.cutout_mm:.1f} mm", (cx - 12, cy + 8), 3.4, s)
    y0 = cy + layout.extent_mm + 16
    _text(img, f"marker {layout.marker_mm:.1f} mm  |  sample square {layout.cutout_mm:.1f} mm  |  photos from "
               f"15-25 cm above, flash on,", (20, y0), 3.0, s)
    _text(img, "the whole sample square and at least 4 markers in every photo (docs/multiview.md)", (20, y0 + 7),
          3.0, s)
    bar = (int(round(20 * s)), int(round((y0 + 22) * s)))
    cv2.rectangle(img, bar, (bar[0] + int(round(100 * s)), bar[1] + int(round(2 * s))), 0, -1)
    for k in range(11):
        u = bar[0] + int(round(10 * k * s))
        cv2.line(img, (u, bar[1]), (u, bar[1] - int(round((4 if k % 5 == 0 else 2.5) * s))), 0,
                 max(1, int(round(0.3 * s))))
    _text(img, "100 mm: check the print scale", (125, y0 + 24), 3.0, s)
    return img


def _sheet_format(p: Path) -> str:
    fmt = {".pdf": "PDF", ".png": "PNG"}.get(p.suffix.lower())
    if fmt is None:
        raise InputError(f"--sheet {p}: the sheet is written as .pdf or .png; give a file name ending in one of those")
    return fmt


def write_sheet(path: str | os.PathLike, layout: SheetLayout = DEFAULT_LAYOUT, dpi: int = DPI) -> Path:
    """Draw the printable page and write it as PDF or PNG (by suffix; the page size is stored: A4 at ``dpi``)."""
    from PIL import Image

    p = Path(path)
    fmt = _sheet_format(p)
    img = Image.fromarray(page_image(layout, dpi)).convert("1", dither=Image.Dither.NONE)
    with atomic_path(p) as tmp:
        img.save(tmp, format=fmt, dpi=(dpi, dpi), resolution=float(dpi))
    return p


def shipped_sheet(suffix: str = ".pdf") -> Path:
    """The marker sheet shipped with the package (``.pdf`` or ``.png``)."""
    return Path(__file__).resolve().parent / f"marker_sheet{suffix}"


def copy_sheet(path: str | os.PathLike) -> Path:
    """Copy the shipped sheet (the PDF or the PNG, by the suffix of ``path``) to ``path``, atomically; needs no
    OpenCV (``tests/test_rectify.py`` checks that the shipped files are what :func:`write_sheet` draws)."""
    import shutil

    p = Path(path)
    src = shipped_sheet("." + _sheet_format(p).lower())
    with atomic_path(p) as tmp:
        shutil.copyfile(src, tmp)
    return p
