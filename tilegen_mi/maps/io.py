"""Material folders on disk, readable unchanged by other tools (single images: :mod:`tilegen_mi.maps.images`).

A material folder written by :func:`save_material` holds:

===============  =====================================================================================
``albedo.png``   base colour, sRGB-encoded 8-bit RGB (the internal albedo is linear)
``height.png``   height in [0, 1], linear 16-bit grey; its physical scale is in ``material.json``
``roughness.png``perceptual roughness, linear 8-bit grey (GGX alpha = roughness^2)
``metallic.png`` metalness, linear 8-bit grey (only for materials with a metallic map)
``normal.png``   tangent-space normal derived from height, ``n * 0.5 + 0.5`` 8-bit RGB, OpenGL (y up) by
                 default or DirectX (``normal_convention='dx'``, green flipped); recorded in the JSON
``orm.png``      glTF packing: R = occlusion (1), G = roughness, B = metallic (0 when absent), linear
``maps.exr``     every map lossless as linear float32: ``albedo.R/G/B``, ``height``, ``roughness``,
                 [``metallic``], ``normal.X/Y/Z`` (same convention as normal.png)
``material.json``class, height scale and relief depth, colour spaces, conventions, resolution, provenance
===============  =====================================================================================

The folder is written into a temporary sibling and swapped in at the end (under a lock, see
:func:`tilegen_mi.atomic.atomic_path`), so an interrupted save leaves no half-written folder, an existing folder
stays intact until the new one is complete, and files of the user's own in it are kept. :func:`load_material`
checks ``material.json`` field types, the height scale (finite, in [0, 1e4]) and every map (one size, finite,
in [0, 1]), naming the file and field.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from ..classes import CLASSES
from ..errors import InputError, InputFileNotFound
from ..atomic import atomic_path
from ..jsonio import plain
from ..progress import progress
from .color import linear_to_srgb, srgb_to_linear
from .exr import read_exr, write_exr
from .images import load_image, quantize
from .material import Material
from .png import encode_png

FORMAT = "tilegen_mi.material"
FORMAT_VERSION = 1
META_FILE = "material.json"
EXR_FILE = "maps.exr"
MAP_FILES = {"albedo": "albedo.png", "height": "height.png", "roughness": "roughness.png",
             "metallic": "metallic.png", "normal": "normal.png", "orm": "orm.png"}
#: Every name :func:`save_material` writes; re-saving a folder keeps the other (the user's) files in it.
OWNED_FILES = frozenset(MAP_FILES.values()) | {EXR_FILE, META_FILE}
#: Side of the square plane the paper's flash renderer (and the flash scene) maps one tile onto.
PLANE_SIZE = 4.0
DEFAULT_HEIGHT_SCALE = 10.0


def _scalar_scale(material: Material) -> float:
    s = material.height_scale
    if isinstance(s, torch.Tensor):
        if s.numel() != 1:
            raise ValueError(f"height_scale has {s.numel()} values for one material; pass a float")
        s = float(s.detach().reshape(()).item())
    return float(s)


def _np_map(t: torch.Tensor) -> np.ndarray:
    """(1, C, H, W) tensor -> (H, W, C) float32 numpy."""
    return t.detach().to("cpu", torch.float32)[0].permute(1, 2, 0).contiguous().numpy()


def material_info(material: Material, normal_convention: str = "gl", extra_meta: dict | None = None) -> dict:
    """The ``material.json`` content for a single material (B = 1)."""
    from .. import __version__

    h, w = material.size
    scale = _scalar_scale(material)
    hmap = material.height.detach()
    maps = {
        "albedo": {"file": MAP_FILES["albedo"], "encoding": "sRGB", "bits": 8, "channels": "RGB",
                   "note": "base colour; decode sRGB to get the linear albedo used for rendering"},
        "height": {"file": MAP_FILES["height"], "encoding": "linear", "bits": 16, "channels": "Y",
                   "range": [0.0, 1.0], "min": float(hmap.min()), "max": float(hmap.max())},
        "roughness": {"file": MAP_FILES["roughness"], "encoding": "linear", "bits": 8, "channels": "Y",
                      "note": "perceptual roughness; GGX alpha = roughness^2"},
        "normal": {"file": MAP_FILES["normal"], "encoding": "linear", "bits": 8, "channels": "RGB",
                   "convention": normal_convention,
                   "y_axis": "up (OpenGL)" if normal_convention == "gl" else "down (DirectX)",
                   "decode": "n = 2 * value - 1 (unit tangent-space vector, z out of the surface)",
                   "derived_from": "height, wrap-around central differences, slope = height_scale * dh/dpixel"},
        "orm": {"file": MAP_FILES["orm"], "encoding": "linear", "bits": 8, "channels": "RGB",
                "packing": "glTF occlusionRoughnessMetallic: R = occlusion (1), G = roughness, B = metallic"},
    }
    if material.metallic is not None:
        maps["metallic"] = {"file": MAP_FILES["metallic"], "encoding": "linear", "bits": 8, "channels": "Y"}
    chans = ["albedo.R", "albedo.G", "albedo.B", "height", "roughness"]
    chans += ["metallic"] if material.metallic is not None else []
    chans += ["normal.X", "normal.Y", "normal.Z"]
    meta = plain(dict(material.meta or {}))
    meta.update(plain(dict(extra_meta or {})))
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "class": material.material_class,
        "resolution": [h, w],
        "tileable": True,
        "height_scale": scale,
        "relief": {
            "note": "height 0..1 spans height_scale pixels of depth (the paper's normal intensity I)",
            "depth_pixels": scale,
            "depth_tile_widths": scale / w,
            "depth_scene_units_on_plane": PLANE_SIZE * scale / w,
            "plane_size": PLANE_SIZE,
        },
        "has_metallic": material.metallic is not None,
        "colour_spaces": {"albedo.png": "sRGB", "maps.exr": "linear", "other PNGs": "linear"},
        "normal_convention": normal_convention,
        "orientation": "row 0 is the top row, as stored in PNG/EXR (the (B, C, H, W) tensors use the same order)",
        "usage_notes": [
            "PNGs carry no colour-space chunk: treat albedo.png as sRGB and every other PNG as linear data",
            "Mitsuba assumes sRGB for PNGs: load linear maps with <boolean name=\"raw\" value=\"true\"/>",
            "DirectX-convention tools need normal_convention 'dx' (or flip the green channel)",
        ],
        "maps": maps,
        "exr": {"file": EXR_FILE, "pixel_type": "float32", "colour_space": "linear", "channels": chans,
                "normal_convention": normal_convention},
        "meta": meta,
        "package": {"name": "tilegen_mi", "version": __version__},
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def _guard_target(out_dir: Path) -> None:
    """Refuse to replace something that is not a material folder (it would be deleted)."""
    if out_dir.is_symlink() or (out_dir.exists() and not out_dir.is_dir()):
        raise InputError(f"{out_dir}: exists and is not a folder; choose another output path or remove it.")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / META_FILE).is_file():
        raise InputError(f"{out_dir}: is a non-empty folder without {META_FILE}, not a material folder; "
                         f"refusing to replace it. Choose a new or empty folder.")


#: bytes per material pixel to hold the maps (float32), derive the normal and ORM maps and encode the PNGs and
#: the EXR of one material folder (measured peak of save_material, rounded up)
MATERIAL_BYTES_PER_PIXEL = 160


def check_material_memory(height: int, width: int, what: str = "--size", available: int | None = None) -> None:
    """Refuse a material whose maps and files cannot be held in the memory available, before it is made.

    Raises:
        InputError: naming ``what``, the estimate and the largest side that fits.
    """
    from ..system.memory import available_memory_bytes

    avail = int(available if available is not None else available_memory_bytes())
    need = int(height) * int(width) * MATERIAL_BYTES_PER_PIXEL
    if need > avail:
        fit = int((avail / MATERIAL_BYTES_PER_PIXEL) ** 0.5) // 64 * 64
        raise InputError(f"{what} {max(height, width)}: a {width}x{height} material needs about {need / 2 ** 30:.1f} "
                         f"GiB to write, {avail / 2 ** 30:.1f} GiB are available; use {what} {max(fit, 64)} or less")


def save_material(material: Material, out_dir: str | os.PathLike, normal_convention: str = "gl",
                  extra_meta: dict | None = None, exr: bool = True) -> Path:
    """Write one material as a folder (see the module docstring for the files), atomically.

    Args:
        material: a :class:`Material` with batch size 1 (maps linear in [0, 1]).
        out_dir: folder to create; in an existing *material* folder the files listed in :data:`OWNED_FILES`
            are replaced together once the new ones are complete (the folder's other files are kept). A
            non-empty folder that is not a material folder is never touched.
        normal_convention: ``'gl'`` (OpenGL, y up; default) or ``'dx'`` (DirectX, green flipped).
        extra_meta: provenance merged over ``material.meta`` into ``material.json`` under ``meta``.
        exr: also write the lossless ``maps.exr`` (default True).

    Returns:
        The folder path.

    Raises:
        ValueError: batch size != 1, or maps with NaN or outside [0, 1].
        InputError: a bad convention, or an unsafe target.
    """
    out_dir = Path(out_dir)
    if not isinstance(material, Material):
        raise TypeError(f"save_material expects a Material, got {type(material).__name__}")
    if material.batch != 1:
        raise ValueError(f"save_material writes one material, got a batch of {material.batch}; use "
                         f"save_materials(material, '{out_dir}_{{:03d}}') or save material[i].")
    if normal_convention not in ("gl", "dx"):
        raise InputError(f"normal_convention must be 'gl' or 'dx', got {normal_convention!r}")
    material.validate(f"save_material({out_dir})")
    _guard_target(out_dir)
    mat = material.detach().to("cpu")
    info = material_info(mat, normal_convention, extra_meta)
    albedo = _np_map(mat.albedo).clip(0, 1)
    height = _np_map(mat.height).clip(0, 1)
    rough = _np_map(mat.roughness).clip(0, 1)
    metal = _np_map(mat.metallic).clip(0, 1) if mat.metallic is not None else None
    normal = _np_map(mat.normal(normal_convention, scale=_scalar_scale(mat)))
    with atomic_path(out_dir, owned=OWNED_FILES) as tmp:
        tmp.mkdir()
        (tmp / MAP_FILES["albedo"]).write_bytes(encode_png(quantize(linear_to_srgb(albedo), 8)))
        (tmp / MAP_FILES["height"]).write_bytes(encode_png(quantize(height, 16)))
        (tmp / MAP_FILES["roughness"]).write_bytes(encode_png(quantize(rough, 8)))
        if metal is not None:
            (tmp / MAP_FILES["metallic"]).write_bytes(encode_png(quantize(metal, 8)))
        (tmp / MAP_FILES["normal"]).write_bytes(encode_png(quantize(normal * 0.5 + 0.5, 8)))
        orm = np.concatenate([np.ones_like(rough), rough, metal if metal is not None else np.zeros_like(rough)], -1)
        (tmp / MAP_FILES["orm"]).write_bytes(encode_png(quantize(orm, 8)))
        if exr:
            ch = {"albedo.R": albedo[..., 0], "albedo.G": albedo[..., 1], "albedo.B": albedo[..., 2],
                  "height": height[..., 0], "roughness": rough[..., 0],
                  "normal.X": normal[..., 0], "normal.Y": normal[..., 1], "normal.Z": normal[..., 2]}
            if metal is not None:
                ch["metallic"] = metal[..., 0]
            write_exr(tmp / EXR_FILE, ch, header={"tilegen_material": json.dumps(
                {k: info[k] for k in ("format", "format_version", "class", "height_scale", "normal_convention")})})
        else:
            info.pop("exr")
        (tmp / META_FILE).write_text(json.dumps(info, indent=1, ensure_ascii=False) + "\n")
    return out_dir


def save_materials(material: Material, out_dir_pattern: str, start: int = 0, **kw) -> list[Path]:
    """Write every material of a batch: folder ``i`` is ``out_dir_pattern.format(start + i)``.

    The pattern needs a format field, e.g. ``'out/tile_{:03d}'``; without one, ``'_{:03d}'`` is appended.
    Other keyword arguments go to :func:`save_material`. Per-sample provenance: list/tensor values in
    ``material.meta`` whose length equals the batch size are split per material.
    """
    if "{" not in out_dir_pattern:
        out_dir_pattern = out_dir_pattern + "_{:03d}"
    names = [out_dir_pattern.format(start + i) for i in range(material.batch)]
    if len(set(names)) != len(names):
        raise InputError(f"out_dir_pattern {out_dir_pattern!r} gives the same folder twice; use e.g. '..._{{:03d}}'")
    out = []
    b = material.batch
    scale = material.height_scale
    for i in progress(range(b), total=b, desc="saving materials"):
        m = material[i]
        if isinstance(scale, torch.Tensor) and scale.numel() == b:
            m = m.replace(height_scale=float(scale.reshape(-1)[i]))
        meta = {}
        for k, v in (material.meta or {}).items():
            if isinstance(v, (list, tuple, torch.Tensor, np.ndarray)) and len(v) == b and b > 1:
                meta[k] = v[i]
            else:
                meta[k] = v
        out.append(save_material(m.replace(meta=meta), names[i], **kw))
    return out


def read_material_info(path: str | os.PathLike) -> dict:
    """The parsed ``material.json`` of a material folder (``{}`` if the folder has none)."""
    path = Path(path)
    f = path / META_FILE
    if not f.is_file():
        return {}
    try:
        info = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{f}: not valid JSON ({e}); fix or delete it (the maps are read without it).") from None
    if not isinstance(info, dict):
        raise InputError(f"{f}: expected a JSON object, got {type(info).__name__}")
    return info


#: Largest ``height_scale`` accepted (pixels of relief depth for height 0..1; shipped classes use 1-20).
MAX_HEIGHT_SCALE = 1e4


def check_height_scale(value, what: str = "height_scale") -> float:
    """A finite number in [0, :data:`MAX_HEIGHT_SCALE`] as float, else InputError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise InputError(f"{what} must be a number (pixels of relief depth, e.g. {DEFAULT_HEIGHT_SCALE:g}), got "
                         f"{value!r}; fix the value")
    v = float(value)
    if not np.isfinite(v) or not 0.0 <= v <= MAX_HEIGHT_SCALE:
        raise InputError(f"{what} must be a finite number in [0, {MAX_HEIGHT_SCALE:g}] (pixels of relief depth, "
                         f"e.g. {DEFAULT_HEIGHT_SCALE:g}), got {value!r}; fix the value")
    return v


def _check_range(t: torch.Tensor, name: str, source: Path, tol: float = 1e-3) -> None:
    if not torch.isfinite(t).all():
        raise InputError(f"{source}: map {name!r} contains NaN or Inf; re-save the material (or delete "
                         f"{source.name} to read the PNGs).")
    lo, hi = float(t.min()), float(t.max())
    if lo < -tol or hi > 1 + tol:
        raise InputError(f"{source}: map {name!r} has values in [{lo:.4g}, {hi:.4g}], expected [0, 1]; rescale "
                         f"it to [0, 1] and re-save the material.")


def _load_png_map(path: Path, mode: str) -> torch.Tensor:
    if not path.is_file():
        raise InputFileNotFound(f"{path}: missing from the material folder; re-save the material or restore "
                                f"the file.")
    return load_image(path, mode, crop="none")


def load_material(path: str | os.PathLike, prefer: str = "exr", device=None) -> Material:
    """Read a material folder written by :func:`save_material` (or by another tool using the same names).

    Args:
        path: the folder.
        prefer: ``'exr'`` reads ``maps.exr`` when present (lossless), ``'png'`` always reads the PNGs.
        device: optional torch device for the maps.

    Returns:
        A :class:`Material` with B = 1: albedo linear (PNG albedo is sRGB-decoded), height/roughness/metallic
        in [0, 1], ``height_scale``, ``material_class`` and ``meta`` from ``material.json`` (defaults with a
        warning when the JSON is missing).

    Raises:
        InputFileNotFound: the folder or a required map is missing.
        InputError: unreadable files, maps of different sizes, or an unknown class.
    """
    path = Path(path)
    if not path.exists():
        raise InputFileNotFound(f"{path}: no such material folder; write one with `tilegen generate`/"
                                f"`tilegen capture` or save_material().")
    if not path.is_dir():
        raise InputError(f"{path}: is a file; load_material expects a material folder (with albedo.png, "
                         f"height.png, roughness.png, ...).")
    if prefer not in ("exr", "png"):
        raise InputError(f"prefer must be 'exr' or 'png', got {prefer!r}")
    info = read_material_info(path)
    if not info:
        warnings.warn(f"{path}: no {META_FILE}; assuming height_scale={DEFAULT_HEIGHT_SCALE} and no class.",
                      stacklevel=2)
    meta_file = path / META_FILE
    scale = check_height_scale(info.get("height_scale", DEFAULT_HEIGHT_SCALE), f"{meta_file}: height_scale")
    cls = info.get("class")
    if cls is not None and cls not in CLASSES:
        raise InputError(f"{meta_file}: unknown class {cls!r}; expected one of {CLASSES} or null.")
    for key, types, name in (("meta", (dict,), "an object"), ("has_metallic", (bool,), "true or false"),
                             ("normal_convention", (str,), "'gl' or 'dx'")):
        if info.get(key) is not None and not isinstance(info[key], types):
            raise InputError(f"{meta_file}: field {key!r} must be {name}, got {info[key]!r}; fix the field or "
                             f"delete it.")
    exr_path = path / EXR_FILE
    if prefer == "exr" and exr_path.is_file():
        ch, _ = read_exr(exr_path)
        src = {k: exr_path for k in ("albedo", "height", "roughness", "metallic")}
        need = ["albedo.R", "albedo.G", "albedo.B", "height", "roughness"]
        missing = [c for c in need if c not in ch]
        if missing:
            raise InputError(f"{exr_path}: missing channel(s) {missing} (has {sorted(ch)}); re-save the material "
                             f"or pass prefer='png'.")
        t = lambda *names: torch.from_numpy(np.stack([ch[n] for n in names], 0)).unsqueeze(0)
        albedo, height, rough = t("albedo.R", "albedo.G", "albedo.B"), t("height"), t("roughness")
        metal = t("metallic") if "metallic" in ch else None
    else:
        src = {k: path / MAP_FILES[k] for k in ("albedo", "height", "roughness", "metallic")}
        albedo = srgb_to_linear(_load_png_map(path / MAP_FILES["albedo"], "rgb"))
        height = _load_png_map(path / MAP_FILES["height"], "gray")
        rough = _load_png_map(path / MAP_FILES["roughness"], "gray")
        mp = path / MAP_FILES["metallic"]
        metal = _load_png_map(mp, "gray") if mp.is_file() else None
        if metal is None and info.get("has_metallic"):
            raise InputFileNotFound(f"{mp}: missing, but {META_FILE} says the material has a metallic map; "
                                    f"restore it or re-save the material.")
    sizes = {k: tuple(v.shape[-2:]) for k, v in
             {"albedo": albedo, "height": height, "roughness": rough, "metallic": metal}.items() if v is not None}
    if len(set(sizes.values())) != 1:
        raise InputError(f"{path}: maps have different sizes {sizes}; re-save them at one resolution.")
    for k, v in {"albedo": albedo, "height": height, "roughness": rough, "metallic": metal}.items():
        if v is not None:
            _check_range(v, k, src[k])
    meta = dict(info.get("meta") or {})
    meta.setdefault("loaded_from", str(path))
    mat = Material(albedo=albedo.float(), height=height.float(), roughness=rough.float(),
                   metallic=None if metal is None else metal.float(), height_scale=scale, material_class=cls,
                   meta=meta)
    return mat.to(device) if device is not None else mat


def is_material_dir(path: str | os.PathLike) -> bool:
    """True for a folder with ``material.json`` or the three required map PNGs."""
    p = Path(path)
    return p.is_dir() and ((p / META_FILE).is_file() or all(
        (p / MAP_FILES[k]).is_file() for k in ("albedo", "height", "roughness")))


__all__ = ["save_material", "save_materials", "load_material", "read_material_info", "material_info",
           "is_material_dir", "check_height_scale", "MAX_HEIGHT_SCALE", "OWNED_FILES", "MAP_FILES", "EXR_FILE", "META_FILE", "DEFAULT_HEIGHT_SCALE"]
