"""OpenUSD export: ``NAME.usda`` with a textured plane and a ``UsdPreviewSurface`` material.

``/NAME`` (default prim, ``Xform``, kind component; the stage is y-up, 1 unit = 1 m) holds ``Plane``
(a ``Mesh`` of side 4 facing +y with ``normals``, ``extent`` and the ``st`` primvar over ``[0, tile]``) and
``Looks/Material``: a ``UsdPreviewSurface`` fed by ``UsdUVTexture`` readers (``albedo.png`` with
``sourceColorSpace = sRGB`` -> ``diffuseColor``; ``orm.png`` raw, ``g`` -> ``roughness``, ``b`` -> ``metallic``;
``normal.png`` raw with scale (2, 2, 2, 1) and bias (-1, -1, -1, 0) -> ``normal``), all reading ``st`` through
a ``UsdPrimvarReader_float2``, wrap ``repeat``. The material is bound to the plane (``MaterialBindingAPI``).
The height (no UsdPreviewSurface slot keeps it unambiguous) is recorded in the material's ``customData``
under ``tilegen_mi:height``. Written with usd-core (``pxr``); passes ``UsdUtils.ComplianceChecker``.
"""
from __future__ import annotations

from pathlib import Path

from .common import TEXTURES, Source, height_extra, plane_quad, require, write_textures


def write_usd(source: Source, folder: Path, tile: int = 1) -> Path:
    """Write ``{name}.usda`` (and its textures) into ``folder``; returns the .usda path."""
    require("pxr", "usd-core")
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, Vt

    from .. import __version__

    write_textures(source, folder)
    out = folder / f"{source.name}.usda"
    stage = Usd.Stage.CreateNew(str(out))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetMetadata("comment", f"tilegen_mi {__version__}: tileable material {source.name}, tile {tile}")
    root = UsdGeom.Xform.Define(stage, f"/{source.name}")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)

    pos, uv, idx = plane_quad(tile, v_down=False)
    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("Plane"))
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in pos]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3, 3]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in idx]))
    mesh.CreateExtentAttr(UsdGeom.Boundable.ComputeExtentFromPlugins(mesh, Usd.TimeCode.Default())
                          or Vt.Vec3fArray([Gf.Vec3f(*map(float, pos.min(0))), Gf.Vec3f(*map(float, pos.max(0)))]))
    mesh.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 1, 0)] * 4))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(False)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(*map(float, t)) for t in uv]))

    looks = UsdGeom.Scope.Define(stage, root.GetPath().AppendChild("Looks"))
    mat = UsdShade.Material.Define(stage, looks.GetPath().AppendChild("Material"))
    mat.GetPrim().SetCustomDataByKey("tilegen_mi:height", {k: v for k, v in height_extra(source, tile).items()
                                                           if not isinstance(v, list)})
    surf = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("PreviewSurface"))
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.5)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")

    reader = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild("STReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    def texture(name: str, file: str, colorspace: str, outputs: dict, scale=None, bias=None):
        t = UsdShade.Shader.Define(stage, mat.GetPath().AppendChild(name))
        t.CreateIdAttr("UsdUVTexture")
        t.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./{file}"))
        t.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
        t.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colorspace)
        t.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
        t.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
        if scale is not None:
            t.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
            t.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
        for surf_input, (channel, typ) in outputs.items():
            o = t.CreateOutput(channel, Sdf.ValueTypeNames.Float3 if channel == "rgb" else typ)
            surf.CreateInput(surf_input, typ).ConnectToSource(o)
        return t

    texture("BaseColorTexture", TEXTURES["base_color"], "sRGB", {"diffuseColor": ("rgb", Sdf.ValueTypeNames.Color3f)})
    texture("ORMTexture", TEXTURES["orm"], "raw", {"roughness": ("g", Sdf.ValueTypeNames.Float),
                                                   "metallic": ("b", Sdf.ValueTypeNames.Float)})
    texture("NormalTexture", TEXTURES["normal"], "raw", {"normal": ("rgb", Sdf.ValueTypeNames.Normal3f)},
            scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))

    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return out


def compliance_errors(path: str | Path) -> list[str]:
    """Problems OpenUSD's own checker finds in a USD file (empty = compliant).

    Uses ``UsdUtils.ComplianceChecker`` (errors and failed checks) where usd-core still ships it, else the
    ``UsdValidation`` framework that replaced it in ``usdchecker`` (every registered validator; errors and
    warnings are reported).
    """
    require("pxr", "usd-core")
    from pxr import Usd, UsdUtils

    if hasattr(UsdUtils, "ComplianceChecker"):
        checker = UsdUtils.ComplianceChecker(arkit=False, skipARKitRootLayerCheck=False, rootPackageOnly=False,
                                             skipVariants=False, verbose=False)
        checker.CheckCompliance(str(path))
        return [*checker.GetErrors(), *checker.GetFailedChecks()]
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    stage = Usd.Stage.Open(str(path))
    found = UsdValidation.ValidationContext(validators).Validate(stage)
    keep = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}" for e in found if e.GetType() in keep]


__all__ = ["write_usd", "compliance_errors"]
