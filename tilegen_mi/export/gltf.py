"""glTF 2.0 export: a textured plane (``NAME.gltf`` + ``NAME.bin`` + the PNG maps beside it).

* mesh: the y-up plane of side 4 facing +y, with POSITION / NORMAL / TANGENT / TEXCOORD_0 (min/max on
  every accessor), indices as unsigned shorts; UVs run over ``[0, tile]`` and the samplers repeat;
* material ``pbrMetallicRoughness``: ``baseColorTexture`` = albedo.png (sRGB), ``metallicRoughnessTexture``
  = orm.png (G roughness, B metallic) with factors 1, ``occlusionTexture`` = the same orm.png (R = 1),
  ``normalTexture`` = normal.png (OpenGL, +y up, glTF's convention);
* the height is not a glTF concept: ``materials[0].extras.tilegen_mi.height`` names height.png and its
  depth in scene units (see ``docs/export.md``).

Written with pygltflib.
"""
from __future__ import annotations

from pathlib import Path

from .common import TEXTURES, Source, height_extra, plane_quad, require, write_textures

# glTF enums
FLOAT, UNSIGNED_SHORT = 5126, 5123
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
LINEAR, LINEAR_MIPMAP_LINEAR, REPEAT = 9729, 9987, 10497
TRIANGLES = 4


def write_gltf(source: Source, folder: Path, tile: int = 1) -> Path:
    """Write ``{name}.gltf`` (and its ``.bin`` and textures) into ``folder``; returns the .gltf path."""
    import numpy as np

    g = require("pygltflib", "pygltflib")
    from .. import __version__

    write_textures(source, folder)
    pos, uv, idx = plane_quad(tile, v_down=True)
    normals = np.tile(np.array([0, 1, 0], np.float32), (4, 1))
    # tangent = +u direction (+x); bitangent = cross(n, t) * w = -z = image up (decreasing v): w = +1
    tangents = np.tile(np.array([1, 0, 0, 1], np.float32), (4, 1))
    blobs = [pos, normals, tangents, uv, idx]
    data = b""
    views, accessors = [], []
    kinds = [("VEC3", ARRAY_BUFFER), ("VEC3", ARRAY_BUFFER), ("VEC4", ARRAY_BUFFER), ("VEC2", ARRAY_BUFFER),
             ("SCALAR", ELEMENT_ARRAY_BUFFER)]
    for a, (typ, target) in zip(blobs, kinds):
        raw = a.tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(data), byteLength=len(raw), target=target))
        flat = a.reshape(a.shape[0], -1)
        accessors.append(g.Accessor(
            bufferView=len(views) - 1, byteOffset=0, count=int(a.shape[0]), type=typ,
            componentType=UNSIGNED_SHORT if a.dtype == np.uint16 else FLOAT,
            min=[int(v) if a.dtype == np.uint16 else float(v) for v in flat.min(0)],
            max=[int(v) if a.dtype == np.uint16 else float(v) for v in flat.max(0)]))
        data += raw + b"\0" * (-len(raw) % 4)
    bin_name = f"{source.name}.bin"
    (folder / bin_name).write_bytes(data)

    images = [g.Image(uri=TEXTURES[k], mimeType="image/png") for k in ("base_color", "orm", "normal")]
    textures = [g.Texture(source=i, sampler=0) for i in range(len(images))]
    extras = {"tilegen_mi": {
        "height": height_extra(source, tile),
        "material_class": source.material.material_class,
        "conventions": {"baseColorTexture": "sRGB", "orm": "R occlusion (1), G roughness, B metallic",
                        "normalTexture": "OpenGL tangent space (+y up)", "roughness": "perceptual, alpha = r^2"},
        "tile": tile,
    }}
    material = g.Material(
        name=source.name,
        pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0), metallicRoughnessTexture=g.TextureInfo(index=1),
            baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=1.0, roughnessFactor=1.0),
        occlusionTexture=g.OcclusionTextureInfo(index=1, strength=1.0),
        normalTexture=g.NormalMaterialTexture(index=2, scale=1.0),
        doubleSided=False, extras=extras)
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator=f"tilegen_mi {__version__}"),
        scene=0,
        scenes=[g.Scene(name=source.name, nodes=[0])],
        nodes=[g.Node(name=f"{source.name}_plane", mesh=0)],
        meshes=[g.Mesh(name=f"{source.name}_plane", primitives=[g.Primitive(
            attributes=g.Attributes(POSITION=0, NORMAL=1, TANGENT=2, TEXCOORD_0=3), indices=4, material=0,
            mode=TRIANGLES)])],
        accessors=accessors, bufferViews=views,
        buffers=[g.Buffer(uri=bin_name, byteLength=len(data))],
        materials=[material], textures=textures, images=images,
        samplers=[g.Sampler(magFilter=LINEAR, minFilter=LINEAR_MIPMAP_LINEAR, wrapS=REPEAT, wrapT=REPEAT)],
    )
    out = folder / f"{source.name}.gltf"
    gltf.save_json(str(out))
    return out


__all__ = ["write_gltf"]
