"""``tilegen export``: write a material folder as glTF 2.0, MaterialX, OpenUSD and/or a Mitsuba 3 scene.

Examples::

    tilegen export out/mat0 --format all --out out/mat0_export
    tilegen export out/mat0 --format gltf --tile 4 --out out/floor     # 4 x 4 repeats over the plane
"""
from __future__ import annotations

import sys

from .common import FORMATS


def add_arguments(p) -> None:
    p.add_argument("material", help="material folder (albedo/height/roughness[/metallic] maps + material.json)")
    p.add_argument("--format", default="all", help=f"{' | '.join(FORMATS)} | all, or a comma-separated list "
                                                   f"(default all)")
    p.add_argument("--tile", default="1", help="repeat the material N x N times over the plane (default 1)")
    p.add_argument("--out", required=True, help="output folder (created; files of the same names are replaced)")


def run(args) -> int:
    from . import export_material

    written = export_material(args.material, args.format, args.out, args.tile)
    for fmt, path in written.items():
        print(f"{fmt}: {path}", file=sys.stderr)
    return 0
