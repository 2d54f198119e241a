"""Export a material folder to formats other tools open: glTF 2.0, MaterialX, OpenUSD and a Mitsuba 3 scene.

``export_material(material_dir, formats, out_dir, tile=1)`` writes every requested format into one folder
(the documents share the PNG maps placed beside them) and returns ``{format: main file}``. One module per
format: :mod:`.gltf`, :mod:`.mtlx`, :mod:`.usd`, :mod:`.mitsuba`. Conventions: ``docs/export.md``.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..output import OutputFolder
from .common import FORMATS, check_export_formats, check_formats, check_tile, open_source


def _writers():
    from .gltf import write_gltf
    from .mitsuba import write_mitsuba
    from .mtlx import write_mtlx
    from .usd import write_usd

    return {"gltf": write_gltf, "mtlx": write_mtlx, "usd": write_usd, "mitsuba": write_mitsuba}


def export_material(material_dir: str | os.PathLike, formats="all", out_dir: str | os.PathLike = "export",
                    tile: int = 1) -> dict[str, Path]:
    """Export one material folder.

    Args:
        material_dir: a folder written by ``save_material`` (``tilegen generate`` / ``tilegen capture``).
        formats: ``'all'``, one of :data:`FORMATS`, or a list of them.
        out_dir: output folder (created if missing; replaced in one atomic swap in which files of the same
            names are new and every other file of the folder is kept).
        tile: repeat the material ``tile`` x ``tile`` times over the plane (texture coordinates).

    Returns:
        ``{format: path of the main file}`` (``.gltf``, ``.mtlx``, ``.usda``, Mitsuba ``.xml``).

    Raises:
        InputFileNotFound / InputError: missing or non-material folder, unknown format, bad tile.
        OutputError: ``out_dir`` is a file, the material folder itself, or not writable.
    """
    fmts = check_formats(formats)
    tile = check_tile(tile)
    source = open_source(material_dir)
    out = OutputFolder(out_dir, "export", protect=(source.path,)).check()
    writers = _writers()
    written = {}
    with out.write() as tmp:  # one swap; files of the folder that this export does not write are kept
        for f in fmts:
            written[f] = out.path / writers[f](source, tmp, tile).relative_to(tmp)
    return written


def export_gltf(material_dir, out_dir, tile: int = 1) -> Path:
    """glTF 2.0 (``.gltf`` + ``.bin`` + PNGs); see :mod:`tilegen_mi.export.gltf`."""
    return export_material(material_dir, ["gltf"], out_dir, tile)["gltf"]


def export_mtlx(material_dir, out_dir, tile: int = 1) -> Path:
    """MaterialX ``standard_surface`` document; see :mod:`tilegen_mi.export.mtlx`."""
    return export_material(material_dir, ["mtlx"], out_dir, tile)["mtlx"]


def export_usd(material_dir, out_dir, tile: int = 1) -> Path:
    """OpenUSD ``.usda`` plane with a UsdPreviewSurface; see :mod:`tilegen_mi.export.usd`."""
    return export_material(material_dir, ["usd"], out_dir, tile)["usd"]


def export_mitsuba(material_dir, out_dir, tile: int = 1) -> Path:
    """Self-contained Mitsuba 3 scene + texdir EXRs; see :mod:`tilegen_mi.export.mitsuba`."""
    return export_material(material_dir, ["mitsuba"], out_dir, tile)["mitsuba"]


__all__ = ["export_material", "export_gltf", "export_mtlx", "export_usd", "export_mitsuba", "FORMATS",
           "check_export_formats"]
