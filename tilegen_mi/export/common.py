"""What every exporter shares: checking the input folder and the output path, the texture files placed
beside the exported document, the plane geometry, and the atomic hand-over of the written files.

Conventions of every format (see ``docs/export.md``):

* a square plane of side :data:`PLANE_SIZE` (4, the flash scene's plane) centred at the origin, the
  material repeated ``tile`` x ``tile`` times across it through the texture coordinates;
* ``albedo.png`` sRGB base colour; ``orm.png`` linear R = occlusion (1), G = roughness, B = metallic;
  ``normal.png`` linear OpenGL tangent-space normal (+y up); ``height.png`` linear 16-bit height in [0, 1];
* the height is carried as data: 0..1 spans :func:`relief_depth` scene units.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError, InputFileNotFound
from ..maps.io import MAP_FILES, META_FILE, PLANE_SIZE, is_material_dir, load_material, read_material_info

FORMATS = ("gltf", "mtlx", "usd", "mitsuba")
#: Texture files an exported folder gets (the document references them by these relative names).
TEXTURES = {"base_color": "albedo.png", "orm": "orm.png", "normal": "normal.png", "height": "height.png"}


@dataclass
class Source:
    """A material folder ready for export: the folder, its ``material.json`` and the loaded maps."""

    path: Path
    info: dict
    material: object  # tilegen_mi.Material, B = 1
    name: str

    @property
    def size(self) -> tuple[int, int]:
        return self.material.size

    @property
    def height_scale(self) -> float:
        return float(self.material.height_scale)


def safe_name(text: str, default: str = "material") -> str:
    """An identifier usable as a file stem and a prim/node name (letters, digits, underscores)."""
    s = re.sub(r"[^A-Za-z0-9_]+", "_", str(text)).strip("_")
    if not s:
        s = default
    return s if not s[0].isdigit() else f"m_{s}"


def open_source(material_dir: str | os.PathLike) -> Source:
    """Check and load a material folder.

    Raises:
        InputFileNotFound: the folder does not exist.
        InputError: a file instead of a folder, a folder that is not a material folder, or unreadable maps.
    """
    path = Path(material_dir)
    if path.is_dir() and not is_material_dir(path):
        raise InputError(f"{path}: not a material folder (no {META_FILE} and no albedo/height/roughness PNGs); "
                         f"pass a folder written by `tilegen generate`/`capture` or save_material().")
    try:  # load_material names the file and the fix; only the error types change
        material = load_material(path)
        info = read_material_info(path)
    except FileNotFoundError as e:
        raise InputFileNotFound(str(e)) from None
    except ValueError as e:
        raise InputError(str(e)) from None
    return Source(path.resolve(), info, material.detach().to("cpu"), safe_name(path.resolve().name))


def check_formats(formats) -> list[str]:
    """``'all'``, one name or a list (comma-separated names allowed) -> the ordered list of formats."""
    if isinstance(formats, str):
        formats = [formats]
    out: list[str] = []
    for f in formats:
        for part in str(f).split(","):
            part = part.strip().lower()
            if not part:
                continue
            names = list(FORMATS) if part == "all" else [part]
            for n in names:
                if n not in FORMATS:
                    raise InputError(f"unknown export format {part!r}; use one of {', '.join(FORMATS)} or all.")
                if n not in out:
                    out.append(n)
    if not out:
        raise InputError(f"no export format given; use one of {', '.join(FORMATS)} or all.")
    return out


def check_tile(tile) -> int:
    try:
        n = int(tile)
    except (TypeError, ValueError):
        raise InputError(f"--tile must be a whole number >= 1, got {tile!r}.") from None
    if n < 1 or n != float(tile):
        raise InputError(f"--tile must be a whole number >= 1, got {tile!r}.")
    if n > MAX_TILE:
        raise InputError(f"--tile {n}: at most {MAX_TILE} repeats per side (texture coordinates beyond that lose "
                         f"precision in 32-bit floats); use --tile {MAX_TILE} or less")
    return n


#: the most repeats per side an export's texture coordinates hold precisely
MAX_TILE = 4096


def relief_depth(source: Source, tile: int = 1) -> float:
    """Scene units (plane side :data:`PLANE_SIZE`) spanned by height 0..1 with ``tile`` repeats.

    The normal map has slope ``height_scale * dh/dpixel``, so height 1 is ``height_scale`` pixels deep; one
    pixel is ``PLANE_SIZE / (tile * width)`` scene units.
    """
    w = source.size[1]
    return PLANE_SIZE * source.height_scale / (tile * w)


def height_extra(source: Source, tile: int) -> dict:
    """The height description every format stores as metadata (the maps have no standard slot for it)."""
    return {
        "file": TEXTURES["height"], "encoding": "linear", "bits": 16, "range": [0.0, 1.0],
        "height_scale": source.height_scale,
        "depth_scene_units": relief_depth(source, tile),
        "depth_pixels": source.height_scale,
        "plane_size": PLANE_SIZE, "tile": tile,
        "note": "displacement = height * depth_scene_units along the surface normal; the normal map is "
                "derived from this height with slope height_scale * dh/dpixel",
    }


def texture_bytes(source: Source) -> dict[str, bytes]:
    """The PNG files the documents reference, ``{TEXTURES key: PNG bytes}``.

    ``albedo.png``, ``orm.png`` and ``height.png`` are the material folder's own files; ``normal.png`` too
    when it is in the OpenGL convention. Missing files (folders written by other tools) and DirectX normal
    maps are encoded from the loaded maps instead.
    """
    import numpy as np

    from ..maps.color import linear_to_srgb
    from ..maps.images import quantize
    from ..maps.png import encode_png

    m = source.material
    conv = str(source.info.get("normal_convention", "gl"))

    def arr(t):
        return t.detach().to("cpu").float()[0].permute(1, 2, 0).numpy().clip(0, 1)

    encoders = {
        "albedo.png": lambda: quantize(linear_to_srgb(arr(m.albedo)), 8),
        "orm.png": lambda: quantize(np.concatenate([np.ones_like(arr(m.roughness)), arr(m.roughness),
                                                    arr(m.metallic_or_zero())], -1), 8),
        "normal.png": lambda: quantize(m.normal("gl").detach()[0].permute(1, 2, 0).numpy() * 0.5 + 0.5, 8),
        "height.png": lambda: quantize(arr(m.height), 16),
    }
    out = {}
    for key, name in TEXTURES.items():
        src = source.path / MAP_FILES[{"base_color": "albedo"}.get(key, key)]
        if src.is_file() and not (name == "normal.png" and conv != "gl"):
            out[key] = src.read_bytes()
        else:
            out[key] = encode_png(encoders[name]())
    return out


def write_textures(source: Source, folder: Path) -> dict[str, Path]:
    """Place the PNG maps the documents reference (:func:`texture_bytes`) in ``folder``."""
    out = {}
    for key, data in texture_bytes(source).items():
        out[key] = folder / TEXTURES[key]
        out[key].write_bytes(data)
    return out


def plane_quad(tile: int, v_down: bool):
    """Vertices of the plane of side :data:`PLANE_SIZE` in the y-up x-z plane, facing +y.

    Image top is at -z, image left at -x (seen from +y with -z up the screen). Returns
    ``(positions (4, 3), uvs (4, 2), indices (6,))`` as float32/uint16 numpy arrays; ``v_down`` gives
    image-style texture coordinates (v = 0 at the image top: glTF), otherwise v = 0 at the bottom (USD,
    MaterialX). Triangles are counter-clockwise seen from +y.
    """
    import numpy as np

    h = PLANE_SIZE / 2
    pos = np.array([[-h, 0, -h], [-h, 0, h], [h, 0, h], [h, 0, -h]], np.float32)
    u = (pos[:, 0] / PLANE_SIZE + 0.5) * tile
    v_img = (pos[:, 2] / PLANE_SIZE + 0.5) * tile          # 0 at the image top (z = -h)
    v = v_img if v_down else tile - v_img
    uv = np.stack([u, v], -1).astype(np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    return pos, uv, idx


def require(module: str, package: str):
    """Import an optional dependency, or raise an InputError that names the pip package to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"this export format needs the Python package {package!r}: "
                         f"pip install {package}  (or pip install 'tilegen_mi[export]')") from None


__all__ = ["FORMATS", "TEXTURES", "Source", "open_source", "check_formats", "check_tile", "check_export_formats",
           "relief_depth", "height_extra", "texture_bytes", "write_textures", "plane_quad", "require", "safe_name"]


def check_export_formats(spec) -> list[str]:
    """``--export`` value -> list of formats (``gltf|mtlx|usd|mitsuba|all`` or a comma list); [] for None."""
    if not spec:
        return []
    try:
        fmts = list(check_formats(spec))
    except InputError as e:
        raise InputError(f"--export {spec}: {e}") from None
    import importlib.util

    for fmt in fmts:  # the optional packages, checked now rather than after the work
        module, package = _EXPORT_NEEDS.get(fmt, (None, None))
        if module and importlib.util.find_spec(module) is None:
            raise InputError(f"--export {fmt} needs the Python package {package!r}: pip install {package} (or "
                             f"pip install 'tilegen_mi[export]'), or choose another format")
    return fmts


_EXPORT_NEEDS = {"gltf": ("pygltflib", "pygltflib"), "mtlx": ("MaterialX", "materialx"), "usd": ("pxr", "usd-core")}
