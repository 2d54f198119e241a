"""Scene files and the assets they reference: lookup of the bundled scenes, their ``<default>`` parameters,
the placeholder textures, and the procedural sky environment map (written once into a cache folder)."""
from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..system.backend import mitsuba
from ..system.threads import mitsuba_io
from ..errors import InputFileNotFound, SceneError
from ..atomic import atomic_path
from ..paths import scenes_dir

__all__ = ["BUILTIN_SCENES", "REQUIRED_SCENE_FILES", "cache_dir", "resolve_scene", "scene_defaults", "scene_text",
           "scene_search_path", "find_scene_file", "use_scene_search_path", "check_scene", "load_scene",
           "missing_scene_files", "write_placeholder_textures", "procedural_sky", "sky_envmap_path",
           "available_lights", "available_bsdfs"]

BUILTIN_SCENES = ("flash", "preview")
#: what ``tilegen render``, ``capture`` and ``demo`` read from the shipped scene folder
REQUIRED_SCENE_FILES = ("flash.xml", "preview.xml", "bsdfs/lambert_ggx.xml", "bsdfs/principled.xml",
                        "bsdfs/roughconductor.xml", "lights/point.xml", "lights/moved.xml", "lights/area.xml",
                        "lights/envmap.xml", "textures/albedo.exr", "textures/roughness.exr", "textures/alpha.exr",
                        "textures/metallic.exr", "textures/normal.exr", "textures/height.exr")
DOCS = "see docs/scenes.md"
_PARAM = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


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
        if s in BUILTIN_SCENES:
            raise InputFileNotFound(f"shipped scene {path} not found: the installation lacks its scenes; "
                                    f"reinstall tilegen_mi (`pip install .` builds them into the wheel) and run "
                                    f"`tilegen doctor`")
        if path.is_dir():
            raise SceneError(f"scene {path} is a folder; pass its XML file (e.g. {path / 'flash.xml'}) or one of "
                             f"{BUILTIN_SCENES}")
        if path.exists():
            raise SceneError(f"scene {path} is not a regular file (a device or pipe?); pass a Mitsuba XML file or "
                             f"one of {BUILTIN_SCENES}")
        raise InputFileNotFound(f"scene file {path} not found; pass one of {BUILTIN_SCENES} or an XML path")
    if path.stat().st_size > MAX_SCENE_BYTES:
        raise SceneError(f"scene {path} is {path.stat().st_size / 2 ** 20:.0f} MB, not a Mitsuba XML scene (at "
                         f"most {MAX_SCENE_BYTES >> 20} MB); pass the scene's XML file")
    return path.resolve()


#: the largest scene XML read (scenes are text; the textures they name are separate files)
MAX_SCENE_BYTES = 16 << 20


def missing_scene_files(folder: str | os.PathLike | None = None) -> list[str]:
    """The :data:`REQUIRED_SCENE_FILES` absent from ``folder`` (default: the shipped scene folder)."""
    d = Path(folder) if folder is not None else scenes_dir()
    return [f for f in REQUIRED_SCENE_FILES if not (d / f).is_file()]


def scene_search_path(scene_path: str | os.PathLike | None = None) -> list[Path]:
    """Folders relative file names of a scene are looked up in, in order (as Mitsuba's file resolver does after
    :func:`use_scene_search_path`): the scene's own folder, the working directory, then the shipped scene
    folder (so a copy of ``flash.xml`` anywhere still finds ``bsdfs/``, ``lights/`` and ``textures/``)."""
    out: list[Path] = []
    first = [Path(scene_path).resolve().parent] if scene_path is not None else []
    for d in first + [Path.cwd().resolve(), scenes_dir().resolve()]:
        if d not in out:
            out.append(d)
    return out


def find_scene_file(name: str, scene_path: str | os.PathLike | None = None) -> Path | None:
    """``name`` (absolute, or relative to a folder of :func:`scene_search_path`) as an existing file, or None."""
    p = Path(name).expanduser()
    if p.is_absolute():
        return p if p.is_file() else None
    for d in scene_search_path(scene_path):
        if (d / p).is_file():
            return d / p
    return None


def use_scene_search_path(mi=None) -> None:
    """Append the shipped scene folder to Mitsuba's file resolver (once), after the scene's own folder
    (which Mitsuba puts first while it loads a file) and the working directory."""
    mi = mi or mitsuba()
    fr = mi.file_resolver() if hasattr(mi, "file_resolver") else mi.Thread.thread().file_resolver()
    d = str(scenes_dir().resolve())
    if d not in [str(p) for p in fr]:
        fr.append(d)


def _substitute(text: str, params: dict[str, str]) -> str:
    return _PARAM.sub(lambda m: str(params.get(m.group(1), m.group(0))), text)


def _scene_files(path: Path, params: dict, root_path: Path, depth: int = 0):
    """Yield (file, element, attribute value) of every include and every ``filename`` string of a scene."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise SceneError(f"scene file {path} is not valid XML: {e}") from e
    yield path, root, None
    for el in root.iter():
        if el.tag == "include" or (el.tag == "string" and el.get("name") == "filename"):
            raw = el.get("filename") if el.tag == "include" else el.get("value")
            yield path, el, raw or ""
            if el.tag == "include" and depth < 8:
                found = find_scene_file(_substitute(raw or "", params), root_path)
                if found is not None:
                    yield from _scene_files(found, params, root_path, depth + 1)


_PART_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


def check_part_name(kind: str, value: str, scene=None) -> str:
    """``--bsdf`` / ``--light`` values name a part of the scene folder by its bare name (no path separator, no
    ``.xml``); anything else is refused, so an option can never make a scene include a file elsewhere.

    Raises:
        SceneError: naming the value and the parts available.
    """
    have = available_bsdfs(scene) if kind == "bsdf" else available_lights(scene)
    if not _PART_NAME.fullmatch(str(value)) or value not in have:
        raise SceneError(f"--{kind} {value!r}: not a {('material model' if kind == 'bsdf' else 'light')} name; "
                         f"choose one of {have} (to use a file of your own, include it in a copy of the scene "
                         f"and pass --scene)")
    return value


def _inside(p: Path, folders: list[Path]) -> bool:
    rp = p.resolve()
    return any(rp == d or d in rp.parents for d in folders)


def check_scene(scene=None, params: dict | None = None) -> dict:
    """Check a scene before any long work: the file, its ``$parameters``, its includes and the files they
    name, looked up through :func:`scene_search_path` (as the renderer's Mitsuba file resolver does).

    Args:
        scene: ``None``/``"flash"``, ``"preview"`` or an XML path.
        params: values that will be passed (they must be declared by a ``<default>``).

    Returns:
        ``{"path", "params" (declared defaults merged with params), "includes" [paths], "bsdf", "light"}``.

    Raises:
        InputFileNotFound: no such scene file.
        SceneError: undeclared parameters, missing includes or files; the message names them and the fix.
    """
    path = resolve_scene(scene)
    declared = scene_defaults(path)
    params = {k: str(v) for k, v in (params or {}).items()}
    unknown = sorted(k for k in params if k not in declared)
    if unknown:
        raise SceneError(f"scene {path} declares no parameter(s) {unknown} (declared: {sorted(declared)}); add "
                         f'<default name="..." value="..."/> lines to it or drop the option; {DOCS}')
    merged = {**declared, **params}
    includes, used, missing = [], set(), []
    shipped = _inside(path, [scenes_dir().resolve()])
    for src, el, raw in _scene_files(path, merged, path):
        if raw is None:  # the file itself: every $name in its attributes
            for e in el.iter():
                for v in e.attrib.values():
                    used.update((m, src) for m in _PARAM.findall(v))
            continue
        name = _substitute(raw, merged)
        if "$" in name:
            continue  # reported as an undeclared parameter below
        found = find_scene_file(name, path)
        if el.tag == "include":
            if found is None:
                missing.append((src, "include", name))
            elif shipped and not _inside(found, scene_search_path(path)):
                raise SceneError(f"scene {src}: include {name!r} resolves to {found}, outside the scene folders "
                                 f"{[str(d) for d in scene_search_path(path)]}; the shipped scenes include only "
                                 f"their own parts (pass part names such as --bsdf principled)")
            else:
                includes.append(found)
        elif found is None and not name.startswith("$") and not os.path.isabs(os.path.expanduser(name)) \
                and "envmap" not in raw:
            missing.append((src, "file", name))
    undeclared = sorted({(n, s.name) for n, s in used if n not in merged})
    if undeclared:
        names = ", ".join(f"${n} (in {f})" for n, f in undeclared)
        raise SceneError(f"scene {path} uses {names} but declares no <default> for it; add "
                         f'<default name="{undeclared[0][0]}" value="..."/> (the shipped scenes declare res, spp, '
                         f"integrator, bsdf, light, tile, wrap, filter, texdir, envmap); {DOCS}")
    for src, kind, name in missing:
        where = " or ".join(str(d) for d in scene_search_path(path))
        hint = ""
        top = name.split("/")[0]
        if kind == "include" and top in ("lights", "bsdfs"):
            have = sorted({p.stem for d in scene_search_path(path) for p in (d / top).glob("*.xml")})
            hint = f" (available {top}: {have})"
        raise SceneError(f"scene {src}: {kind} {name!r} not found in {where}{hint}; fix the name or the "
                         f"{'light/bsdf option' if hint else 'texdir parameter'}, or put the file beside the "
                         f"scene; {DOCS}")
    return {"path": path, "params": merged, "includes": includes, "bsdf": merged.get("bsdf"),
            "light": merged.get("light")}


def load_scene(path: str | os.PathLike, params: dict[str, str], mi=None):
    """``mi.load_file`` with the shipped scene folder on the search path; failures become SceneError."""
    mi = mi or mitsuba()
    use_scene_search_path(mi)
    try:
        with mitsuba_io():
            return mi.load_file(str(path), **params)
    except Exception as e:  # Mitsuba raises RuntimeError with the parser's message
        raise SceneError(f"cannot load scene {path} with {params}: {str(e).strip().splitlines()[-1] if str(e).strip() else e}; "
                         f"{DOCS}") from e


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
        p = find_scene_file(fn, path)
        if p is not None:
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
            with mitsuba_io():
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
            with mitsuba_io():
                mi.Bitmap(procedural_sky(width, height)).write(str(tmp))
    return path


def available_lights(scene=None) -> list[str]:
    """Names of the light files a scene can include (``lights/*.xml`` beside it or in the shipped folder)."""
    return sorted({p.stem for d in scene_search_path(resolve_scene(scene)) for p in (d / "lights").glob("*.xml")})


def available_bsdfs(scene=None) -> list[str]:
    """Names of the material model files a scene can include (``bsdfs/*.xml``, see :func:`available_lights`)."""
    return sorted({p.stem for d in scene_search_path(resolve_scene(scene)) for p in (d / "bsdfs").glob("*.xml")})
