"""A self-contained, relightable, tiled preview of a material in the browser (``tilegen view``).

:func:`write_viewer` writes ``viewer.html`` for a material folder or a capture folder: the material on a plane
tiled N x N, a point light that follows the pointer, a sun and an environment light, each map on its own, zoom
and pan, and for a capture the photo beside a re-render under the capture light. Rendered by three.js
(``MeshStandardMaterial``, the metallic-roughness GGX model of glTF) from a bundle shipped in the package, so
the page works offline from ``file://``. Page builder: :mod:`.page`; command: :mod:`.cli`; see ``docs/viewer.md``.
"""
from __future__ import annotations

from .page import (BUNDLE, DEFAULT_TILE, MAX_TILE, VIEWER_FILE, check_view_tile, find_folders, page_data,
                   viewer_html, write_viewer)

__all__ = ["write_viewer", "viewer_html", "page_data", "find_folders", "check_view_tile", "BUNDLE", "VIEWER_FILE",
           "MAX_TILE", "DEFAULT_TILE"]
