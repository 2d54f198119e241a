"""MaterialX export: ``NAME.mtlx`` with a ``standard_surface`` over the PNG maps beside it.

One node graph reads the maps through ``image`` nodes whose texture coordinates are ``texcoord * tile``
(periodic address modes): ``albedo.png`` as ``color3`` in ``srgb_texture``; ``orm.png`` as raw ``vector3``
split with ``extract`` (index 1 -> ``specular_roughness``, index 2 -> ``metalness``); ``normal.png`` as raw
``vector3`` through a ``normalmap`` node (OpenGL tangent space, MaterialX's convention) into ``normal``;
``height.png`` as raw ``float`` into a ``displacement`` shader whose ``scale`` is the relief depth in scene
units. ``base`` = 1, ``specular`` = 1, ``specular_IOR`` = 1.5 (F0 = 0.04). Written with the ``materialx``
package; the working colour space of the document is ``lin_rec709``.
"""
from __future__ import annotations

from pathlib import Path

from .common import TEXTURES, Source, relief_depth, require, write_textures


def write_mtlx(source: Source, folder: Path, tile: int = 1) -> Path:
    """Write ``{name}.mtlx`` (and its textures) into ``folder``; returns the .mtlx path."""
    mx = require("MaterialX", "materialx")
    from .. import __version__

    write_textures(source, folder)
    n = source.name
    doc = mx.createDocument()
    doc.setColorSpace("lin_rec709")
    doc.setDocString(f"tilegen_mi {__version__}: tileable {source.material.material_class or ''} material "
                     f"'{n}', repeated {tile}x{tile} over the texture coordinates. Base colour sRGB, "
                     f"ORM/normal/height raw; normal map OpenGL; height 0..1 = "
                     f"{relief_depth(source, tile):.6g} scene units on a plane of side 4.")
    g = doc.addNodeGraph(f"NG_{n}")
    uv = g.addNode("texcoord", "texcoord", "vector2")
    tiled = g.addNode("multiply", "texcoord_tiled", "vector2")
    tiled.setConnectedNode("in1", uv)
    tiled.setInputValue("in2", float(tile), "float")

    def image(name: str, file: str, typ: str, colorspace: str | None = None):
        node = g.addNode("image", name, typ)
        f = node.setInputValue("file", file, "filename")
        if colorspace:
            f.setColorSpace(colorspace)
        node.setConnectedNode("texcoord", tiled)
        for a in ("uaddressmode", "vaddressmode"):
            node.setInputValue(a, "periodic", "string")
        node.setInputValue("filtertype", "linear", "string")
        return node

    base = image("base_color_image", TEXTURES["base_color"], "color3", "srgb_texture")
    orm = image("orm_image", TEXTURES["orm"], "vector3")
    rough = g.addNode("extract", "roughness", "float")
    rough.setConnectedNode("in", orm)
    rough.setInputValue("index", 1, "integer")
    metal = g.addNode("extract", "metallic", "float")
    metal.setConnectedNode("in", orm)
    metal.setInputValue("index", 2, "integer")
    nimg = image("normal_image", TEXTURES["normal"], "vector3")
    nmap = g.addNode("normalmap", "normalmap", "vector3")
    nmap.setConnectedNode("in", nimg)
    nmap.setInputValue("scale", 1.0, "float")
    himg = image("height_image", TEXTURES["height"], "float")
    outs = {}
    for name, node, typ in (("base_color_out", base, "color3"), ("roughness_out", rough, "float"),
                            ("metallic_out", metal, "float"), ("normal_out", nmap, "vector3"),
                            ("height_out", himg, "float")):
        o = g.addOutput(name, typ)
        o.setConnectedNode(node)
        outs[name] = o

    sr = doc.addNode("standard_surface", f"SR_{n}", "surfaceshader")
    sr.setInputValue("base", 1.0, "float")
    sr.setInputValue("specular", 1.0, "float")
    sr.setInputValue("specular_IOR", 1.5, "float")
    for inp, out, typ in (("base_color", "base_color_out", "color3"), ("specular_roughness", "roughness_out", "float"),
                          ("metalness", "metallic_out", "float"), ("normal", "normal_out", "vector3")):
        i = sr.addInput(inp, typ)
        i.setConnectedOutput(outs[out])
    ds = doc.addNode("displacement", f"DS_{n}", "displacementshader")
    d = ds.addInput("displacement", "float")
    d.setConnectedOutput(outs["height_out"])
    ds.setInputValue("scale", float(relief_depth(source, tile)), "float")
    mat = doc.addMaterialNode(f"M_{n}", sr)
    mat.addInput("displacementshader", "displacementshader").setConnectedNode(ds)

    ok, msg = doc.validate()
    if not ok:  # a bug here, never user input
        raise RuntimeError(f"MaterialX document for {n} does not validate: {msg}")
    out = folder / f"{n}.mtlx"
    mx.writeToXmlFile(doc, str(out))
    return out


__all__ = ["write_mtlx"]
