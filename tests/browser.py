"""Headless Chromium for the viewer tests: Debian's ``chromium`` driven by Playwright for Python (no downloaded
browser build), WebGL through SwiftShader, and the image measures the tests use (sRGB decoding, the highlight's
position, the brightest region's centre).

``find_chromium()`` looks at ``TILEGEN_CHROMIUM``, then ``chromium`` / ``chromium-browser`` on PATH; ``.ci/run``
installs Debian's package when none is there.
"""
from __future__ import annotations

import base64
import io
import os
import shutil
from pathlib import Path
from typing import Optional

import numpy as np

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                 "--disable-gpu-sandbox"]  # --no-sandbox: CI runs as root


def find_chromium() -> Optional[str]:
    env = os.environ.get("TILEGEN_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    for name in ("chromium", "chromium-browser"):
        p = shutil.which(name)
        if p:
            return p
    return None


def missing_reason() -> Optional[str]:
    """Why the browser tests cannot run here (None: they can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright for Python is not installed (pip install -e '.[dev]')"
    if find_chromium() is None:
        return "no chromium found (apt-get install chromium, or set TILEGEN_CHROMIUM)"
    return None


class Browser:
    """One headless Chromium; :meth:`open` loads a viewer page and collects its console errors."""

    def __init__(self):
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=find_chromium(), args=CHROMIUM_ARGS)

    def open(self, page: Path, hash_: str = "", viewport=(1200, 900)):
        pg = self.browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        pg.errors = []
        pg.on("console", lambda m: pg.errors.append(m.text) if m.type == "error" else None)
        pg.on("pageerror", lambda e: pg.errors.append(str(e)))
        pg.goto(Path(page).resolve().as_uri() + (f"#{hash_}" if hash_ else ""))
        pg.wait_for_function("document.body.dataset.ready === '1' || window.tilegenViewerFailed", timeout=60000)
        return pg

    def close(self):
        self.browser.close()
        self._pw.stop()


def canvas(pg, which: str = "main", **state) -> np.ndarray:
    """The viewer's canvas after ``state`` is applied, as float sRGB values in [0, 1] (H, W, 3)."""
    from PIL import Image

    if state:
        pg.evaluate("s => tilegenViewer.set(s)", state)
    uri = pg.evaluate("w => tilegenViewer.pixels(w)", which)
    img = Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))).convert("RGB")
    return np.asarray(img, np.float64) / 255.0


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def luminance(img: np.ndarray) -> np.ndarray:
    return img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def blur(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a 2-D array (reflected borders)."""
    r = int(3 * sigma + 0.5)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    p = np.pad(a, r, mode="reflect")
    p = np.apply_along_axis(lambda v: np.convolve(v, k, "valid"), 0, p)
    return np.apply_along_axis(lambda v: np.convolve(v, k, "valid"), 1, p)


def highlight_peak(img: np.ndarray, sigma_frac: float = 1 / 16) -> np.ndarray:
    """(x, y) of the blurred luminance's maximum, in fractions of the image side."""
    lum = blur(luminance(img), sigma_frac * img.shape[1])
    y, x = np.unravel_index(np.argmax(lum), lum.shape)
    return np.array([(x + 0.5) / img.shape[1], (y + 0.5) / img.shape[0]])


def bright_centre(img: np.ndarray, top: float = 0.02) -> np.ndarray:
    """(x, y) centre of the brightest ``top`` fraction of the (blurred) pixels, in fractions of the side."""
    lum = blur(luminance(img), img.shape[1] / 64)
    ys, xs = np.nonzero(lum >= np.quantile(lum, 1 - top))
    return np.array([(xs.mean() + 0.5) / img.shape[1], (ys.mean() + 0.5) / img.shape[0]])


# ------------------------------------------------------------------------------------------------
# the viewer's flash view against `tilegen render`
# ------------------------------------------------------------------------------------------------
#: the state of the viewer's flash view: the camera and co-located light of scenes/flash.xml, one tile
FLASH_VIEW = {"light": "flash", "tile": 1, "camera": "perspective", "model": "project", "zoom": 1, "panX": 0,
              "panY": 0, "map": "shaded"}
#: scenes/lights/moved.xml (a point light at (1, 1, 4), 16 pi W/sr) as the viewer's pointer light: the camera
#: ray through NDC (0.5, 0.5) meets the plane at (1, 1); at height 4 the pointer light has pi 4^2 = 16 pi W/sr
MOVED_VIEW = dict(FLASH_VIEW, light="pointer", height=4, pointerX=0.5, pointerY=0.5)


def mitsuba_render(material_dir: Path, out: Path, side: int, light: str = "point", spp: int = 64) -> np.ndarray:
    """``tilegen render`` of the material (flash scene) as linear float (H, W, 3)."""
    import contextlib

    from tilegen_mi.cli import main
    from tilegen_mi.maps.exr import read_exr

    argv = ["render", str(material_dir), "--res", str(side), "--spp", str(spp), "--out", str(out)]
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(argv + (["--light", light] if light != "point" else [])) == 0
    ch, _ = read_exr(out)
    return np.stack([ch[k] for k in "RGB"], -1).astype(np.float64)


def compare_flash(pg, reference: np.ndarray, view: dict, model: str = "project") -> dict:
    """The viewer (page ``pg`` at the reference's size) against a linear reference render.

    The exposure is lowered until 99.5 % of the reference is below 1 (the canvas clamps at 1), and both images
    are compared in linear values with the reference clamped where the canvas clamps. Returns the relative
    difference of the mean per channel, the highlight peak offset (fraction of the side) and the mean absolute
    pixel difference relative to the mean.
    """
    expo = float(min(1.0, 0.9 / max(np.quantile(reference, 0.995), 1e-6)))
    img = srgb_to_linear(canvas(pg, **dict(view, model=model, exposure=expo))) / expo
    ref = np.minimum(reference, 1 / expo)
    mv, mr = img.reshape(-1, 3).mean(0), ref.reshape(-1, 3).mean(0)
    return {"mean_rel": (mv - mr) / mr, "peak_offset": float(np.abs(highlight_peak(img) - highlight_peak(ref)).max()),
            "pixel_rel": float(np.abs(img - ref).mean() / ref.mean()), "image": img, "exposure": expo}
