"""Scene files and the assets they reference: lookup of the bundled scenes, their ``<default>`` parameters,
the placeholder textures, and the procedural sky environment map (written once into a cache folder)."""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..backend import mitsuba
from ..errors import InputFileNotFound, SceneError
from ..util import atomic_path, scenes_dir

__all__ = ["BUILTIN_SCENES", "cache_dir", "resolve_scene", "scene_defaults", "scene_text",
           "write_placeholder_textures", "procedural_sky", "sky_envmap_path", "available_lights", "available_bsdfs"]

BUILTIN_SCENES = ("flash", "preview")


def cache_dir() -> Path:
    """Writable cache folder for generated assets: ``$TILEGEN_CACHE`` or ``~/.cache/tilegen_mi``."""
    env = os.environ.get("TILEGEN_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tilegen_mi"
    base.mkdir(parents=True, exist_ok=True)
    return base


def resolve_scene(scene: str | os.PathLike | None) -> Path:
    """``None``/``"flash"`` -> scenes/flash.xml, ``"preview"`` -> scenes/preview.xml, else a file path."""
    if scene is None:
        scene = "flash"
    s = str(scene)
    if s in BUILTIN_SCENES:
        path = scenes_dir() / f"{s}.xml"
    else:
        path = Path(s).expanduser()
    if not path.is_file():
        raise InputFileNotFound(f"scene file {path} not found; pass one of {BUILTIN_SCENES} or an XML path")
    return path.resolve()


def scene_defaults(path: str | os.PathLike) -> dict[str, str]:
    """The ``<default name=... value=...>`` parameters declared at the top of a scene file."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise SceneError(f"scene file {path} is not valid XML: {e}") from e
    return {d.get("name"): d.get("value") for d in root.findall("default") if d.get("name")}


def scene_text(path: Path, params: dict[str, str], depth: int = 0) -> str:
    """Text of a scene and (recursively) of the files it includes, with ``$name`` substituted."""
    text = path.read_text(errors="replace")
    if depth > 8:
        return text
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return text
    for inc in root.iter("include"):
        fn = inc.get("filename") or ""
        for k, v in params.items():
            fn = fn.replace(f"${k}", str(v))
        p = (path.parent / fn)
        if p.is_file():
            text += "\n" + scene_text(p, params, depth + 1)
    return text


def write_placeholder_textures(folder: str | os.PathLike) -> list[Path]:
    """Write the 4x4 float EXR placeholders the bundled scenes reference (neutral grey material).

    Files: albedo.exr (RGB 0.5), roughness.exr (0.5), alpha.exr (0.25), metallic.exr (0), normal.exr (flat,
    encoded (0.5, 0.5, 1)), height.exr (0.5). Returns the written paths.
    """
    mi = mitsuba()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {
        "albedo": np.full((4, 4, 3), 0.5, np.float32),
        "roughness": np.full((4, 4, 1), 0.5, np.float32),
        "alpha": np.full((4, 4, 1), 0.25, np.float32),
        "metallic": np.zeros((4, 4, 1), np.float32),
        "normal": np.tile(np.array([0.5, 0.5, 1.0], np.float32), (4, 4, 1)),
        "height": np.full((4, 4, 1), 0.5, np.float32),
    }
    out = []
    for name, a in arrays.items():
        path = folder / f"{name}.exr"
        with atomic_path(path) as tmp:
            mi.Bitmap(a).write(str(tmp))  # synchronous write (async EXR writes can hang later reads)
        out.append(path)
    return out


def procedural_sky(width: int = 256, height: int = 128, sun_elevation_deg: float = 50.0, sun_u: float = 0.3,
                   sun_sigma_deg: float = 3.0, sun_fraction: float = 0.5) -> np.ndarray:
    """A latitude-longitude HDR sky in Mitsuba's ``envmap`` convention (+y = zenith, row 0 = zenith).

    Blue-to-white gradient above the horizon, dark ground below, and a Gaussian sun carrying
    ``sun_fraction`` of the irradiance. Normalised so that the irradiance on a +y-facing plane is pi
    (a white Lambertian plane facing the zenith renders as 1).

    Returns:
        (height, width, 3) float32 linear radiance.
    """
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    theta = v * np.pi                                   # from +y
    phi = u * 2 * np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], -1)  # envmap.cpp mapping
    elev = np.pi / 2 - th
    zenith = np.array([0.25, 0.45, 1.0], np.float32)
    horizon = np.array([1.0, 0.97, 0.92], np.float32)
    ground = np.array([0.12, 0.11, 0.10], np.float32)
    t = np.sqrt(np.clip(np.sin(elev), 0, 1))[..., None]
    sky = np.where(elev[..., None] > 0, horizon * (1 - t) + zenith * t, ground)
    se, sp = math.radians(sun_elevation_deg), sun_u * 2 * math.pi
    st = math.pi / 2 - se
    sd = np.array([math.sin(st) * math.sin(sp), math.cos(st), -math.sin(st) * math.cos(sp)])
    ang = np.arccos(np.clip(d @ sd, -1, 1))
    sun = np.exp(-0.5 * (ang / math.radians(sun_sigma_deg)) ** 2)[..., None] * np.array([1.0, 0.95, 0.85])
    domega = (np.sin(th) * (np.pi / height) * (2 * np.pi / width))[..., None]
    cos_up = np.clip(d[..., 1], 0, None)[..., None]
    e_sky = (sky * cos_up * domega).sum((0, 1)).mean()
    e_sun = (sun * cos_up * domega).sum((0, 1)).mean()
    img = sky * ((1 - sun_fraction) / e_sky) + sun * (sun_fraction / e_sun)
    return (img * np.pi).astype(np.float32)


def sky_envmap_path(width: int = 256, height: int = 128) -> Path:
    """Path of the procedural sky EXR in :func:`cache_dir`, written on first use."""
    path = cache_dir() / f"sky_v1_{width}x{height}.exr"
    if not path.is_file():
        mi = mitsuba()
        with atomic_path(path) as tmp:
            mi.Bitmap(procedural_sky(width, height)).write(str(tmp))
    return path


def available_lights(scene=None) -> list[str]:
    """Names of the light files next to a scene (``lights/*.xml``)."""
    return sorted(p.stem for p in (resolve_scene(scene).parent / "lights").glob("*.xml"))


def available_bsdfs(scene=None) -> list[str]:
    """Names of the material model files next to a scene (``bsdfs/*.xml``)."""
    return sorted(p.stem for p in (resolve_scene(scene).parent / "bsdfs").glob("*.xml"))
