"""Mitsuba 3 export: a self-contained scene ``NAME.xml`` plus float EXR maps beside it.

The EXRs carry the names the shipped scenes read from ``$texdir`` (``albedo.exr`` RGB linear,
``roughness.exr``, ``alpha.exr`` = max(roughness^2, 0.001), ``metallic.exr``, ``height.exr`` 1-channel,
``normal.exr`` = (n + 1) / 2 of the OpenGL normal derived from height x height_scale, exactly as
``tilegen render`` derives it), so both of these render the material::

    tilegen mitsuba out/NAME.xml -o flash.exr                                # the exported scene
    tilegen mitsuba scenes/flash.xml -Dtexdir=$PWD/out -Dbsdf=principled -o flash.exr

The scene is ``scenes/flash.xml`` made standalone: plane of side 4 at z = 0, camera and point light
(16 pi W/sr) at (0, 0, 4), box filter, ``principled`` inside ``normalmap`` (no shadowing term), every bitmap
``raw`` (linear float data; Mitsuba would otherwise treat 8-bit PNGs as sRGB and store them as uint8), rows
flipped by the textures' ``to_uv`` (image row 0 at the top of the plane). The standalone ``mitsuba`` command
cannot load ``lambert_ggx`` (a Python plugin); in this geometry ``principled`` matches it (see
``docs/rendering.md``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..render.mitsuba import MIN_ALPHA
from .common import Source

#: texdir file name -> channels
TEXDIR_FILES = {"albedo": 3, "roughness": 1, "alpha": 1, "metallic": 1, "normal": 3, "height": 1}

_COMMENT = """ {title}
     Standalone Mitsuba 3 scene written by tilegen_mi {version} (`tilegen export`, format mitsuba) from
     scenes/flash.xml, bsdfs/principled.xml and lights/point.xml: plane of side 4 at z = 0, perspective camera
     at (0, 0, 4) whose frame covers the plane, co-located point light of 16*pi W/sr, box filter, linear
     float32 RGB film. Textures: the float EXRs beside this file (linear; normal.exr = (n + 1) / 2, OpenGL).
     Render: tilegen mitsuba {file} -o flash.exr   [-Dres=N -Dspp=N -Dtile=N -Dwrap=repeat -Dfilter=nearest]
     The integrator takes no BSDF samples (they cannot hit a point light); set bsdf_samples to 1 when
     adding area or environment lights. """


def standalone_scene(title: str, res: int, tile: int, file: str = "scene.xml") -> str:
    """The text of ``scenes/flash.xml`` with its includes inlined (principled BSDF, point light), textures
    read from the folder of the scene, and only the parameters that still mean something there."""
    import xml.etree.ElementTree as ET

    from .. import __version__
    from ..paths import scenes_dir

    d = scenes_dir()
    flash = ET.parse(d / "flash.xml").getroot()
    root = ET.Element("scene", version=flash.get("version", "3.0.0"))
    root.append(ET.Comment(_COMMENT.format(title=title, version=__version__, file=file)))
    for name, value in (("res", res), ("spp", 64), ("tile", tile), ("wrap", "repeat" if tile > 1 else "clamp"),
                        ("filter", "bilinear")):
        ET.SubElement(root, "default", name=name, value=str(value))
    integ = ET.SubElement(root, "integrator", type="direct")
    ET.SubElement(integ, "integer", name="emitter_samples", value="1")
    ET.SubElement(integ, "integer", name="bsdf_samples", value="0")
    inline = {"bsdfs/$bsdf.xml": d / "bsdfs" / "principled.xml", "lights/$light.xml": d / "lights" / "point.xml"}
    for child in flash:
        if child.tag in ("default", "integrator"):
            continue
        if child.tag == "include":
            for sub in ET.parse(inline[child.get("filename")]).getroot():
                root.append(sub)
            continue
        if child.tag == "sensor":
            ET.SubElement(child.find("film"), "string", name="component_format", value="float32")
        root.append(child)
    for s in root.iter("string"):
        if s.get("name") == "filename" and s.get("value", "").startswith("$texdir/"):
            s.set("value", s.get("value")[len("$texdir/"):])
    known = {"$res", "$spp", "$tile", "$wrap", "$filter"}
    left = {v for e in root.iter() for v in e.attrib.values() if "$" in v} - known
    if left:  # the shipped scene gained a parameter this export does not know
        raise RuntimeError(f"{d / 'flash.xml'}: unresolved parameters {sorted(left)} in the standalone scene")
    ET.indent(root, space="    ")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def texdir_maps(source: Source) -> dict[str, np.ndarray]:
    """The (H, W, C) float32 arrays of :data:`TEXDIR_FILES`, as ``tilegen render`` feeds them to Mitsuba."""
    m = source.material

    def hwc(t):
        return t.detach().to("cpu").float()[0].permute(1, 2, 0).contiguous().numpy()

    return {
        "albedo": hwc(m.albedo), "roughness": hwc(m.roughness),
        "alpha": hwc((m.roughness ** 2).clamp_min(MIN_ALPHA)), "metallic": hwc(m.metallic_or_zero()),
        "normal": hwc(m.normal("gl") * 0.5 + 0.5), "height": hwc(m.height),
    }


def write_texdir(source: Source, folder: Path) -> list[Path]:
    """Write the EXRs of :data:`TEXDIR_FILES` into ``folder`` (synchronous OpenEXR writes)."""
    from ..maps.exr import write_exr

    out = []
    for name, a in texdir_maps(source).items():
        ch = {"R": a[..., 0], "G": a[..., 1], "B": a[..., 2]} if a.shape[-1] == 3 else {"Y": a[..., 0]}
        out.append(write_exr(folder / f"{name}.exr", ch))
    return out


def write_mitsuba(source: Source, folder: Path, tile: int = 1) -> Path:
    """Write ``{name}.xml`` and the texdir EXRs into ``folder``; returns the scene path."""
    write_texdir(source, folder)
    out = folder / f"{source.name}.xml"
    title = f"tileable material {source.name} ({source.material.material_class or 'no class'})"
    out.write_text(standalone_scene(title, max(source.size) * tile, tile, out.name))
    return out


__all__ = ["write_mitsuba", "write_texdir", "texdir_maps", "standalone_scene", "TEXDIR_FILES"]
