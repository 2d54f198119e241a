"""Photo geometries: where the camera and the light were when a (rectified) photo was taken.

A :class:`View` is a camera position and a point light (position, radiant intensity; co-located with the
camera when ``light_pos`` is None), in the project's plane units: the material square has side 4, lies at
z = 0 centred at the origin, image columns along +x and rows along -y (see
:func:`tilegen_mi.render.builtin.plane_points`). The photo is *rectified*: warped onto that square, so pixel
(i, j) shows plane point ``x_ij`` (rendered by :mod:`tilegen_mi.render.rectified`).

Sources:

- :func:`flash_view`: the paper's flash photo (camera and light at (0, 0, 4), 16 pi W/sr);
- :func:`view_from_scene`: a Mitsuba scene XML per photo (its first sensor's position, its point light's
  ``position`` and ``intensity``; a scene without a point light means a flash co-located with the camera);
- :func:`views_from_params` / :func:`load_capture_folder`: the MaterialGAN capture layout, a folder of
  rectified images ``00.png, 01.png, ...`` and ``parameters.json`` with ``image_size`` (the plane side in
  cm), ``camera_pos`` (cm; one for all images or one per image), ``light_pos`` (cm, one per image) and
  ``light_pow`` (W/sr in cm units; a scalar, RGB, or one per image — a list with one entry per
  image is read per image, never as RGB). Positions are scaled by
  ``4 / image_size``; the intensity by ``(4 / image_size)^2``, so that ``I / d^2`` (the irradiance) is
  unchanged. :func:`write_capture_folder` writes that layout.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from ..errors import InputError, InputFileNotFound, SceneError
from ..system.threads import mitsuba_io
from ..render.builtin import CAMERA_POS, FLASH_INTENSITY, PLANE_SIZE

__all__ = ["View", "flash_view", "view_from_scene", "views_from_params", "load_capture_folder",
           "write_capture_folder", "PARAMS_FILE"]

PARAMS_FILE = "parameters.json"
_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".exr")


@dataclass(frozen=True)
class View:
    """One photo's geometry in plane units (plane side 4 at z = 0).

    Attributes:
        camera_pos: camera centre (3,).
        light_pos: point-light position (3,), or None for a flash co-located with the camera.
        intensity: radiant intensity in W/sr, a scalar or RGB.
        name: a label (the photo's file name, ``view 0``...).
        gain: a fixed exposure multiplier applied to the render (1 unless the photos' exposures are known).
    """

    camera_pos: tuple = CAMERA_POS
    light_pos: Optional[tuple] = None
    intensity: object = FLASH_INTENSITY
    name: str = ""
    gain: float = 1.0
    source: dict = field(default_factory=dict, compare=False)

    @property
    def light(self) -> tuple:
        """The light position (the camera's when co-located)."""
        return tuple(self.camera_pos if self.light_pos is None else self.light_pos)

    @property
    def colocated(self) -> bool:
        return self.light_pos is None or all(abs(a - b) < 1e-9 for a, b in zip(self.light_pos, self.camera_pos))

    def to_dict(self) -> dict:
        inten = self.intensity if isinstance(self.intensity, (int, float)) else list(self.intensity)
        return {"name": self.name, "camera_pos": list(self.camera_pos), "light_pos": list(self.light),
                "intensity": inten, "gain": self.gain, "colocated": self.colocated, **self.source}


def flash_view(name: str = "flash") -> View:
    """The paper's flash photo: camera and light at (0, 0, 4), 16 pi W/sr."""
    return View(CAMERA_POS, None, FLASH_INTENSITY, name=name)


#: a light or camera closer to the plane than this fraction of its side is a degenerate geometry
MIN_HEIGHT = 0.01
#: the largest light power accepted from a parameters file (a flash is ~1e3 in the MaterialGAN layout's units)
MAX_POWER = 1e9


def _number(x) -> bool:
    """A real number given as a JSON number (``true``/``false`` are not numbers here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _vec3(v, what: str, where: str) -> tuple:
    try:
        t = tuple(float(x) for x in v) if all(_number(x) for x in v) else ()
    except TypeError:
        t = ()
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise InputError(f"{where}: {what} must be a list of 3 finite numbers, got {v!r}")
    return t


def _scalar(x) -> float:
    """A Python float from a Dr.Jit width-1 array or a scalar."""
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def view_from_scene(path: str | os.PathLike, name: Optional[str] = None, **scene_params) -> View:
    """The geometry of a Mitsuba scene XML: the first sensor's centre and the first point light.

    The scene must use the project's plane (side 4 at z = 0, e.g. ``scenes/flash.xml`` with ``light=moved``
    or a copy with another camera ``lookat`` / light ``position``). Without a point emitter the flash is
    co-located with the camera at the flash intensity.

    Raises:
        InputFileNotFound: no such file. SceneError: the scene cannot be loaded or has no sensor.
    """
    from ..system.backend import mitsuba
    from ..render import mitsuba as _mr  # noqa: F401  (registers lambert_ggx)

    p = Path(path)
    if not p.is_file():
        raise InputFileNotFound(f"--scene {p}: no such scene file")
    mi = mitsuba()
    try:
        with mitsuba_io():
            scene = mi.load_file(str(p), **{k: str(v) for k, v in scene_params.items()})
    except Exception as e:
        raise SceneError(f"--scene {p}: cannot load the scene ({e}); check the XML and its includes") from e
    sensors = scene.sensors()
    if not sensors:
        raise SceneError(f"--scene {p}: the scene has no sensor; add the camera the photo was taken with")
    m = sensors[0].world_transform().matrix
    cam = tuple(_scalar(m[k, 3]) for k in range(3))
    params = mi.traverse(scene)
    light, inten = None, FLASH_INTENSITY
    for k in params.keys():
        if k.endswith(".position"):
            light = tuple(_scalar(params[k][i]) for i in range(3))
            base = k[: -len(".position")]
            ik = next((q for q in (f"{base}.intensity.value", f"{base}.intensity") if q in params.keys()), None)
            if ik is not None:
                v = params[ik]
                try:
                    inten = tuple(_scalar(v[i]) for i in range(3))
                except (TypeError, IndexError):
                    inten = _scalar(v)
            break
    return View(cam, light, inten, name=name or p.stem, source={"scene": str(p)})


def _per_image(value, n: int, key: str, where: str, kind: str):
    """``value`` given once or per image -> list of n entries (kind 'vec3' or 'power')."""
    if kind == "vec3":
        if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
            if len(value) != n:
                raise InputError(f"{where}: '{key}' has {len(value)} entries but there are {n} images; give one per "
                                 f"image (or a single [x, y, z] for all)")
            return [_vec3(v, key, where) for v in value]
        return [_vec3(value, key, where)] * n
    # power: scalar, RGB, per image scalar or per image RGB; every value finite and positive
    out = None
    if _number(value):
        out = [float(value)] * n
    elif isinstance(value, (list, tuple)):
        if len(value) == n and all(_number(v) or isinstance(v, (list, tuple)) for v in value):  # per image first
            out = [float(v) if _number(v) else _vec3(v, key, where) for v in value]
        elif len(value) == 3 and all(_number(v) for v in value):
            out = [tuple(float(v) for v in value)] * n
    if out is None:
        raise InputError(f"{where}: '{key}' must be a number, an RGB triple or one of those per image, got {value!r}")
    for v in out:
        vals = v if isinstance(v, tuple) else (v,)
        if not all(math.isfinite(x) and 0 < x <= MAX_POWER for x in vals):
            raise InputError(f"{where}: '{key}' must be positive and at most {MAX_POWER:g} (a flash's power in the "
                             f"layout's units, e.g. 1500), got {value!r}")
    return out


def views_from_params(path: str | os.PathLike, n_images: Optional[int] = None,
                      names: Optional[Sequence[str]] = None) -> list[View]:
    """The views of a MaterialGAN-layout ``parameters.json`` (see the module docstring), in plane units.

    Args:
        path: the JSON file (or the folder holding ``parameters.json``).
        n_images: number of images (default: the number of ``light_pos`` entries).
        names: labels of the images.

    Raises:
        InputFileNotFound, InputError: naming the file and the key to fix.
    """
    p = Path(path)
    if p.is_dir():
        p = p / PARAMS_FILE
    if not p.is_file():
        raise InputFileNotFound(f"--params {p}: no such file (a MaterialGAN capture folder has {PARAMS_FILE})")
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"--params {p}: not valid JSON ({e})") from e
    for k in ("image_size", "light_pos"):
        if k not in d:
            raise InputError(f"--params {p}: missing '{k}' (needs image_size, camera_pos, light_pos, light_pow)")
    side = d["image_size"]
    if not _number(side) or not math.isfinite(side) or not side > 0:
        raise InputError(f"--params {p}: 'image_size' (plane side in cm) must be a positive finite number, got "
                         f"{side!r}")
    lp = d["light_pos"]
    if not isinstance(lp, (list, tuple)) or not lp:
        raise InputError(f"--params {p}: 'light_pos' must be [x, y, z] or one [x, y, z] per image, got {lp!r}")
    n = n_images if n_images is not None else (len(lp) if isinstance(lp[0], (list, tuple)) else 1)
    s = PLANE_SIZE / float(side)
    cams = _per_image(d.get("camera_pos", [0.0, 0.0, float(side)]), n, "camera_pos", str(p), "vec3")
    lights = _per_image(lp, n, "light_pos", str(p), "vec3")
    pows = _per_image(d.get("light_pow", FLASH_INTENSITY / s ** 2), n, "light_pow", str(p), "power")
    views = []
    for k in range(n):
        pw = pows[k]
        inten = pw * s * s if isinstance(pw, float) else tuple(v * s * s for v in pw)
        views.append(View(tuple(v * s for v in cams[k]), tuple(v * s for v in lights[k]), inten,
                          name=(names[k] if names else f"{k:02d}"), source={"params": str(p), "index": k}))
    low = MIN_HEIGHT * PLANE_SIZE
    for v in views:
        if v.camera_pos[2] < low or v.light[2] < low:
            raise InputError(f"--params {p}: image {v.name}: camera and light must be above the plane, at least "
                             f"{MIN_HEIGHT:g} x image_size ({MIN_HEIGHT * float(side):g} cm), got camera z "
                             f"{v.camera_pos[2] / s:g}, light z {v.light[2] / s:g}")
    return views


def capture_folder_images(folder: str | os.PathLike) -> list[Path]:
    """The numbered images ``00.png, 01.png, ...`` of a MaterialGAN-layout folder, in order."""
    d = Path(folder)
    imgs = sorted((q for q in d.iterdir() if q.suffix.lower() in _IMAGE_EXT and q.stem.isdigit()),
                  key=lambda q: int(q.stem)) if d.is_dir() else []
    return imgs


def load_capture_folder(folder: str | os.PathLike) -> tuple[list[Path], list[View]]:
    """(image paths, views) of a MaterialGAN-layout capture folder.

    Raises:
        InputFileNotFound: no folder / no numbered images / no ``parameters.json``.
        InputError: the number of images and of ``light_pos`` entries disagree.
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputFileNotFound(f"{d}: no such capture folder (needs 00.png, 01.png, ... and {PARAMS_FILE})")
    imgs = capture_folder_images(d)
    if not imgs:
        raise InputFileNotFound(f"{d}: no numbered images (00.png, 01.png, ...); pass a photo file, or a capture "
                                f"folder with 00.png, 01.png, ... and parameters.json (see docs/multiview.md)")
    views = views_from_params(d / PARAMS_FILE, names=[q.name for q in imgs])
    if len(views) != len(imgs):
        raise InputError(f"{d / PARAMS_FILE}: {len(views)} light positions for {len(imgs)} images")
    return imgs, views


def write_capture_folder(folder: str | os.PathLike, photos: Sequence, views: Sequence[View],
                         image_size_cm: float = 20.0) -> Path:
    """Write ``photos`` ((1, 3, H, W) display images) and ``views`` (plane units) in the MaterialGAN layout.

    Positions are converted to cm with ``image_size_cm / 4`` and intensities with its square.
    """
    from ..maps import save_image

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    s = float(image_size_cm) / PLANE_SIZE
    for k, img in enumerate(photos):
        save_image(d / f"{k:02d}.png", img)

    def pw(v):
        return v.intensity * s * s if isinstance(v.intensity, (int, float)) else [x * s * s for x in v.intensity]

    cams = [[x * s for x in v.camera_pos] for v in views]
    params = {"image_size": float(image_size_cm),
              "camera_pos": cams[0] if all(c == cams[0] for c in cams) else cams,
              "light_pos": [[x * s for x in v.light] for v in views],
              "light_pow": [pw(v) for v in views]}
    (d / PARAMS_FILE).write_text(json.dumps(params, indent=1) + "\n")
    return d
