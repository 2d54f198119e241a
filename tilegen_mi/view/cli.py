"""``tilegen view``: write the viewer page of a material or capture folder (and open it).

Examples::

    tilegen view out/tiles/tile_seed0000                   # -> out/tiles/tile_seed0000/viewer.html
    tilegen view out/capture --tile 6 --open               # the photo beside the re-render, in the browser
    tilegen view out/mat0 --out /tmp/mat0.html
"""
from __future__ import annotations

import sys

from .page import DEFAULT_TILE, MAX_TILE


def add_arguments(p) -> None:
    p.add_argument("folder", metavar="MATERIAL_OR_CAPTURE_DIR",
                   help="a material folder (generate, capture/material, edit) or a capture folder")
    p.add_argument("--out", metavar="FILE", help="the page to write (default: viewer.html in the folder)")
    p.add_argument("--tile", default=str(DEFAULT_TILE),
                   help=f"tiles per side the page starts with, 1 to {MAX_TILE} (default {DEFAULT_TILE})")
    p.add_argument("--open", action="store_true", help="open the page in the default web browser")


def run(args) -> int:
    from .page import write_viewer

    out = write_viewer(args.folder, args.out, args.tile).resolve()
    print(str(out))
    if args.open:
        import webbrowser

        if not webbrowser.open(out.as_uri()):
            print(f"tilegen view: no web browser found here; open {out.as_uri()} yourself", file=sys.stderr)
    return 0
