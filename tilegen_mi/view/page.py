"""The viewer page: one self-contained ``viewer.html`` for a material or capture folder.

The page inlines everything it needs, so it opens from ``file://`` with no network (pages opened from disk can
neither fetch files nor load ES modules): the three.js bundle (:data:`BUNDLE`, built by
``scripts/build_viewer.sh`` from ``tilegen_mi/view/src/``) as a classic script, and the maps as PNG data URIs —
the same files the glTF export places beside its document (:func:`tilegen_mi.export.common.texture_bytes`:
sRGB ``albedo.png``, linear ``orm.png`` with G = roughness and B = metallic, linear OpenGL ``normal.png``,
16-bit ``height.png``). For a capture folder the photo (``target.png``) and the capture's light scale come
along, and the page shows the photo beside a re-render under the capture light. See ``docs/viewer.md``.
"""
from __future__ import annotations

import base64
import html
import json
import os
from pathlib import Path
from typing import Optional

from ..atomic import atomic_path
from ..errors import InputError, InputFileNotFound
from ..export.common import check_tile, open_source, texture_bytes
from ..maps.io import META_FILE, is_material_dir, read_material_info
from ..output import check_output_file

ASSETS = Path(__file__).resolve().parent / "assets"
#: three.js 0.187.0 and the viewer code, one minified IIFE (three's licence: ``assets/three.LICENSE``)
BUNDLE = ASSETS / "viewer.js"
VIEWER_FILE = "viewer.html"
#: tiles per side the page offers (its slider) and starts with
MAX_TILE, DEFAULT_TILE = 8, 4
#: the capture files the page uses: the photo as used and the run record (light scale, capture size)
PHOTO_FILE, RUN_FILE = "target.png", "run.json"


def find_folders(path: str | os.PathLike) -> tuple[Path, Optional[Path]]:
    """``(material folder, capture folder or None)`` of a material folder or a capture folder.

    Raises:
        InputFileNotFound: ``path`` does not exist. InputError: a file, or a folder that is neither.
    """
    p = Path(path)
    hint = ("pass a material folder (written by `tilegen generate`, `capture` or `edit`) or a capture folder "
            "(the --out of `tilegen capture`)")
    if not p.exists():
        raise InputFileNotFound(f"{p}: no such folder; {hint}")
    if not p.is_dir():
        raise InputError(f"{p}: is a file, not a folder; {hint}")
    if (p / "material").is_dir() and is_material_dir(p / "material") and (p / RUN_FILE).is_file():
        return p / "material", p
    if is_material_dir(p):
        return p, None
    raise InputError(f"{p}: neither a material folder (no {META_FILE}, no albedo/height/roughness PNGs) nor a "
                     f"capture folder (no material/ and {RUN_FILE}); {hint}")


def check_view_tile(tile) -> int:
    """A whole number of tiles per side in [1, :data:`MAX_TILE`], else an InputError naming ``--tile``."""
    n = check_tile(tile)
    if n > MAX_TILE:
        raise InputError(f"--tile {n}: the viewer shows 1 to {MAX_TILE} tiles per side; use --tile {MAX_TILE} or less")
    return n


def _data_uri(data: bytes, mime: str = "image/png") -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _png_side(data: bytes) -> Optional[int]:
    """The width of a PNG from its IHDR chunk (None for anything else)."""
    return int.from_bytes(data[16:20], "big") if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 else None


def _read_json(path: Path) -> dict:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not valid JSON ({e}); restore the file or view the material/ folder "
                         f"itself") from None
    return rec if isinstance(rec, dict) else {}


def _number(value, default: float = 1.0) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return default
    return v if v == v and 0 < v < 1e6 else default


def light_scale_of(info: dict, record: Optional[dict] = None) -> float:
    """The light scale a capture found (``run.json``), else the one its material records, else 1."""
    meta = info.get("meta") or {}
    cap = meta.get("capture") if isinstance(meta.get("capture"), dict) else {}
    for v in ((record or {}).get("light_scale"), cap.get("light_scale"), meta.get("light_scale")):
        if v is not None:
            return _number(v)
    return 1.0


def page_data(material_dir: Path, capture_dir: Optional[Path] = None, tile: int = DEFAULT_TILE) -> dict:
    """Everything the page script reads (the JSON in ``<script id="tilegen-data">``)."""
    source = open_source(material_dir)
    tex = texture_bytes(source)
    info = source.info or read_material_info(material_dir)
    h, w = source.size
    data = {
        "name": Path(capture_dir).name if capture_dir is not None else source.name, "tile": tile,
        "maps": {"albedo": _data_uri(tex["base_color"]), "orm": _data_uri(tex["orm"]),
                 "normal": _data_uri(tex["normal"]), "height": _data_uri(tex["height"])},
        "info": {"class": source.material.material_class, "resolution": [h, w],
                 "height_scale": source.height_scale, "has_metallic": source.material.metallic is not None},
        "light_scale": light_scale_of(info),
    }
    if capture_dir is not None:
        record = _read_json(capture_dir / RUN_FILE)
        data["light_scale"] = light_scale_of(info, record)
        photo = capture_dir / PHOTO_FILE
        cap = {"light_scale": data["light_scale"],
               "size": int(record.get("capture_size") or 0) or w,
               "scene": (record.get("options") or {}).get("scene")}
        if photo.is_file():
            raw = photo.read_bytes()
            cap["photo"] = _data_uri(raw)
            cap["size"] = _png_side(raw) or cap["size"]
        data["capture"] = cap
    return data


_CSS = """body{font-family:system-ui,sans-serif;margin:0;background:#181818;color:#ddd}
#tg-main{display:flex;flex-wrap:wrap;gap:16px;padding:12px} #tg-view{flex:1 1 520px;max-width:900px}
#tg-canvas{display:block;width:100%;height:auto;cursor:crosshair;touch-action:none;background:#202020}
#tg-panel{flex:0 1 300px;font-size:13px} #tg-panel label{display:block;margin:8px 0 2px}
#tg-panel input[type=range],#tg-panel select{width:100%} h1{font-size:16px;margin:0 0 6px}
.tg-maps{display:flex;flex-wrap:wrap;gap:6px;margin-top:10px} .tg-maps figure{margin:0;cursor:pointer;text-align:center}
.tg-maps img{width:84px;height:84px;border:1px solid #555;image-rendering:auto} figcaption{font-size:11px;color:#aaa}
#tg-capture{display:flex;gap:16px;padding:0 12px 12px;flex-wrap:wrap} #tg-capture figure{margin:0}
#tg-capture img,#tg-capture canvas{width:256px;height:256px;border:1px solid #555} .muted{color:#999;font-size:12px}
button{margin-top:8px}"""


def _controls(tile: int, uris: dict) -> str:
    """The control panel; ``uris``: the data URIs of the maps shown as they are (albedo, normal, height)."""
    opt = lambda pairs: "".join(f'<option value="{v}">{html.escape(t)}</option>' for v, t in pairs)

    def thumb(k: str) -> str:  # roughness and metallic are drawn by the page from orm.png's G and B channels
        src = f' src="{uris[k]}"' if k in uris else ""
        return f'<figure data-map="{k}"><img id="tg-thumb-{k}" alt="{k}"{src}><figcaption>{k}</figcaption></figure>'

    maps = '<button data-map="shaded">shaded</button>' + "".join(
        thumb(k) for k in ("albedo", "normal", "height", "roughness", "metallic"))
    return f"""<label for="tg-tile">tiles per side (1-{MAX_TILE})</label>
<input id="tg-tile" type="range" min="1" max="{MAX_TILE}" step="1" value="{tile}">
<label for="tg-light">light</label><select id="tg-light">{opt((("pointer", "point light at the pointer"),
    ("flash", "flash at the camera (as the photo)"), ("sun", "sun (directional)"), ("environment", "environment (room)")))}</select>
<label for="tg-height">point light height (scene units, plane side 4)</label>
<input id="tg-height" type="range" min="0.1" max="8" step="0.05" value="1.5">
<label for="tg-elevation">sun elevation (degrees)</label>
<input id="tg-elevation" type="range" min="2" max="90" step="1" value="20">
<label for="tg-exposure">exposure</label><input id="tg-exposure" type="range" min="0.1" max="8" step="0.05" value="1">
<label for="tg-camera">camera</label><select id="tg-camera">{opt((("perspective", "perspective (flash camera)"),
    ("orthographic", "orthographic (top-down)")))}</select>
<label for="tg-model">shading</label><select id="tg-model">{opt((("project", "project model (Lambert + GGX)"),
    ("stock", "three.js MeshStandardMaterial as shipped")))}</select>
<button id="tg-reset">reset zoom and pan</button>
<p class="muted">Wheel: zoom. Drag: pan. Move the pointer: move the point light. Click a map to show it.</p>
<div class="tg-maps">{maps}</div>"""


def viewer_html(data: dict, bundle: Optional[str] = None) -> str:
    """The page for :func:`page_data`'s ``data`` (``bundle``: the script, default :data:`BUNDLE`)."""
    script = bundle if bundle is not None else BUNDLE.read_text(encoding="utf-8")
    if "</script" in script.lower():
        raise ValueError(f"{BUNDLE}: contains '</script'; rebuild it with scripts/build_viewer.sh")
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    info = data["info"]
    title = f"{data['name']}: {info.get('class') or 'material'} {info['resolution'][1]}x{info['resolution'][0]}"
    kind = "capture" if data.get("capture") else "material folder"
    controls = _controls(int(data["tile"]), {k: data["maps"][k] for k in ("albedo", "normal", "height")})
    capture = ""
    if data.get("capture"):
        cap = data["capture"]
        side = int(cap["size"])
        photo = (f'<figure><img alt="photo" src="{cap["photo"]}"><figcaption>photo (as used)</figcaption></figure>'
                 if cap.get("photo") else "<p>no target.png in the capture folder</p>")
        scene = cap.get("scene")
        note = (f" The capture used the scene {html.escape(str(scene))}; the re-render shows the flash geometry."
                if scene else "")
        capture = (f'<section id="tg-capture">{photo}<figure><canvas id="tg-rerender" width="{side}" height="{side}">'
                   f'</canvas><figcaption>re-render, capture light (flash, light scale {cap["light_scale"]:.4g})'
                   f'</figcaption></figure><p class="muted">The re-render is the captured material in the flash '
                   f'geometry of scenes/flash.xml (point light at the camera, 16&pi; W/sr times the light scale), '
                   f'shown in sRGB.{note}</p></section>')
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>{html.escape(title)}</title><style>{_CSS}</style></head>
<body>
<div id="tg-main"><div id="tg-view"><canvas id="tg-canvas" width="640" height="640"></canvas>
<p id="tg-state" class="muted"></p></div>
<div id="tg-panel"><h1>{html.escape(title)}</h1>
<p class="muted">height scale {info['height_scale']:.4g} (pixels of relief for height 0..1); {kind}</p>
{controls}</div></div>
{capture}
<script type="application/json" id="tilegen-data">{payload}</script>
<script>{script}</script>
</body></html>
"""


def default_out(path: str | os.PathLike) -> Path:
    """Where ``tilegen view PATH`` writes without ``--out``: ``viewer.html`` in the capture or material folder."""
    return Path(path) / VIEWER_FILE


def write_viewer(path: str | os.PathLike, out: str | os.PathLike | None = None, tile=DEFAULT_TILE) -> Path:
    """Write the viewer page of a material or capture folder, atomically.

    Args:
        path: a material folder or a capture folder.
        out: the ``.html`` file (default ``PATH/viewer.html``).
        tile: tiles per side the page starts with (1 to :data:`MAX_TILE`).

    Returns:
        The written file.

    Raises:
        InputFileNotFound / InputError: a missing or unsuitable folder, a bad ``tile`` or ``out``.
        OutputError: ``out`` cannot be written.
    """
    tile = check_view_tile(tile)
    material_dir, capture_dir = find_folders(path)
    target = Path(out) if out is not None else default_out(path)
    check_output_file(target)
    if target.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"--out {target}: the viewer is an HTML page; use a file name ending in .html")
    page = viewer_html(page_data(material_dir, capture_dir, tile))
    with atomic_path(target) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return target


__all__ = ["write_viewer", "viewer_html", "page_data", "find_folders", "check_view_tile", "default_out",
           "light_scale_of", "BUNDLE", "VIEWER_FILE", "MAX_TILE", "DEFAULT_TILE"]
