"""What a batch leaves beside its captures: ``summary.json``, ``index.html`` and ``contact.png``.

* ``summary.json`` (rewritten atomically after every change, so it is also the batch's live state): the run
  (input, backend, workers x threads, precision, options, generators), the counts, the generator loads of the
  workers, and one record per capture: ``name``, ``class``, ``photo``, ``status`` (``pending``, ``running``,
  ``done``, ``skipped``, ``failed``, ``interrupted``), ``attempts``, ``seconds``, ``style_distance``,
  ``leakage`` (flash-highlight leakage of the albedo: its correlation with the flash falloff, near 0 is good),
  ``leakage_amplitude`` (how much brighter the albedo is under the flash, relative to its mean),
  ``seam_ratio`` (worst map; about 1 = tileable), ``error`` (one line), ``worker``, ``fingerprint``, ``report``.
* ``index.html``: the contact sheet of all captures, the photo as used beside the re-render and the 2x2 tiled
  render, with the numbers, sortable by any column (click a header; sorted by style distance first), each row
  linking to the capture's ``report.html``.
* ``contact.png``: the same rows as one image (:func:`tilegen_mi.sheets.write_sheet`), the
  :data:`CONTACT_ROWS` best by style distance.
"""
from __future__ import annotations

import html
import json
import math
import os
from pathlib import Path
from urllib.parse import quote

__all__ = ["SUMMARY_FILE", "INDEX_FILE", "CONTACT_FILE", "CONTACT_ROWS", "capture_metrics", "write_summary",
           "write_index", "write_contact", "score"]

SUMMARY_FILE = "summary.json"
INDEX_FILE = "index.html"
CONTACT_FILE = "contact.png"
#: rows of ``contact.png`` (the best captures by style distance; index.html shows all)
CONTACT_ROWS = 100
#: side of a contact-sheet cell (pixels)
CONTACT_CELL = 96
_IMAGES = (("target", "photo (as used)"), ("render", "re-render"), ("tiled", "tiled 2x2"))


def capture_metrics(folder) -> dict:
    """The numbers of a capture folder for the summary, read from its ``run.json`` (empty when unreadable)."""
    try:
        rec = json.loads((Path(folder) / "run.json").read_text())
    except (OSError, ValueError):
        return {}
    final, seam = rec.get("final") or {}, rec.get("seam_ratio") or {}
    batch = rec.get("batch") or {}
    return {"style_distance": final.get("style_distance"), "leakage": batch.get("leakage"),
            "leakage_amplitude": batch.get("leakage_amplitude"),
            "seam_ratio": max(seam.values()) if seam else None, "seam_ratios": seam,
            "capture_seconds": (rec.get("timings") or {}).get("total"), "files": rec.get("files") or {}}


def score(item: dict) -> float:
    """Sort key of a capture: its style distance (lower is better); captures without one last."""
    v = item.get("style_distance")
    return v if isinstance(v, (int, float)) and math.isfinite(v) else math.inf


def write_summary(folder, summary: dict) -> Path:
    from ..jsonio import write_json

    path = Path(folder) / SUMMARY_FILE
    write_json(path, summary)
    return path


def _num(v, fmt: str = ".4g") -> tuple[str, str]:
    if isinstance(v, (int, float)) and math.isfinite(v):
        return format(v, fmt), repr(float(v))
    return "-", ""


def _img(src, alt: str) -> str:
    if not src:
        return '<td class="img">-</td>'
    return f'<td class="img"><img src="{html.escape(quote(src))}" alt="{html.escape(alt)}" loading="lazy"></td>'


def _sources(folder: Path, item: dict) -> list:
    files = item.get("files") or {}
    name = item["name"]
    srcs = [f"{name}/{files[k]}" if k in files else None for k, _ in _IMAGES]
    if srcs[0] is None and item.get("photo"):  # no capture: show the photo itself where a browser can
        p = item["photo"][0] if isinstance(item["photo"], list) else item["photo"]
        if str(p).lower().endswith((".png", ".jpg", ".jpeg")):
            srcs[0] = os.path.relpath(p, folder)
    return srcs


_CSS = """body{font-family:system-ui,sans-serif;margin:20px;color:#222}h1{font-size:20px}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 6px;text-align:left}
th.s{cursor:pointer;background:#f4f4f4}th.s:hover{background:#e8e8e8}td.img img{width:128px;height:128px;
border:1px solid #ccc;background:#eee}.failed{background:#fff0f0}.muted{color:#777;font-size:12px}"""

_JS = """document.querySelectorAll('th.s').forEach(function(th){th.onclick=function(){
var tb=document.querySelector('#captures tbody'),c=th.cellIndex,num=th.dataset.num==='1';
var dir=th.dataset.dir=th.dataset.dir==='asc'?'desc':'asc';
function key(r){var d=r.cells[c].dataset.v,v=d!==undefined?d:r.cells[c].textContent;
return num?(v===''?Infinity:parseFloat(v)):v.toLowerCase();}
Array.prototype.slice.call(tb.rows).sort(function(a,b){var x=key(a),y=key(b);
var o=x<y?-1:x>y?1:0;return dir==='asc'?o:-o;}).forEach(function(r){tb.appendChild(r);});};});"""


def write_index(folder, summary: dict) -> Path:
    """Write ``index.html`` (see the module docstring) atomically."""
    from ..atomic import atomic_path

    folder = Path(folder)
    heads = [("capture", 0), ("class", 0), ("status", 0)] + [(label, None) for _, label in _IMAGES] + [
        ("style distance", 1), ("leakage", 1), ("leakage amplitude", 1), ("seam ratio", 1), ("time (s)", 1),
        ("attempts", 1), ("error", 0)]
    th = "".join(f'<th class="s" data-num="{n}">{html.escape(h)}</th>' if n is not None else
                 f"<th>{html.escape(h)}</th>" for h, n in heads)
    rows = []
    for it in sorted(summary.get("items", []), key=score):
        name = html.escape(it["name"])
        report = it.get("report")
        link = f'<a href="{html.escape(quote(report))}">{name}</a>' if report else name
        cells = [f"<td>{link}</td>", f"<td>{html.escape(str(it.get('class')))}</td>",
                 f"<td>{html.escape(str(it.get('status')))}</td>"]
        cells += [_img(src, label) for src, (_, label) in zip(_sources(folder, it), _IMAGES)]
        for key, fmt in (("style_distance", ".4g"), ("leakage", "+.3f"), ("leakage_amplitude", "+.3f"),
                         ("seam_ratio", ".3f"), ("seconds", ".1f"),
                         ("attempts", "d")):
            text, v = _num(it.get(key), fmt)
            cells.append(f'<td data-v="{v}">{text}</td>')
        cells.append(f"<td>{html.escape(it.get('error') or '')}</td>")
        cls = ' class="failed"' if it.get("status") == "failed" else ""
        rows.append(f"<tr{cls}>{''.join(cells)}</tr>")
    c = summary.get("counts", {})
    counts = ", ".join(f"{v} {k}" for k, v in c.items() if v)
    run = (f"{summary.get('backend')} ({summary.get('workers')} workers x {summary.get('threads')} threads), "
           f"precision {summary.get('precision', {}).get('precision')}, state {summary.get('state')}")
    contact = (f' <a href="{CONTACT_FILE}">{CONTACT_FILE}</a> holds the best {CONTACT_ROWS} as one image.'
               if (folder / CONTACT_FILE).is_file() else "")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>tilegen batch: {html.escape(str(summary.get('input')))}</title>
<style>{_CSS}</style></head><body>
<h1>tilegen batch: {html.escape(str(summary.get('input')))}</h1>
<p>{html.escape(counts)}; {html.escape(run)}. All numbers are in <a href="{SUMMARY_FILE}">{SUMMARY_FILE}</a>.{contact}</p>
<p class="muted">Click a header to sort. Style distance: to the photo (lower is better); leakage: correlation of
the albedo with the flash falloff (near 0 is good); leakage amplitude: how much brighter the albedo is under the
flash, as a fraction of its mean (0.05 = 5 %); seam ratio: worst map (about 1 = tileable).</p>
<table id="captures"><thead><tr>{th}</tr></thead><tbody>
{chr(10).join(rows)}
</tbody></table>
<script>{_JS}</script>
</body></html>
"""
    path = folder / INDEX_FILE
    with atomic_path(path) as tmp:
        tmp.write_text(page)
    return path


def write_contact(folder, summary: dict) -> Path | None:
    """Write ``contact.png``: photo | re-render | tiled 2x2 for the :data:`CONTACT_ROWS` best captures (None
    when there is no capture yet)."""
    import torch

    from ..maps import load_image
    from ..sheets import write_sheet

    folder = Path(folder)
    items = [it for it in sorted(summary.get("items", []), key=score)
             if it.get("status") in ("done", "skipped") and (it.get("files") or {}).get("target")][:CONTACT_ROWS]
    if not items:
        return None
    blank = torch.ones(1, 3, CONTACT_CELL, CONTACT_CELL)

    def cell(it, key):
        rel = (it.get("files") or {}).get(key)
        try:
            return load_image(folder / it["name"] / rel, "rgb", size=CONTACT_CELL) if rel else blank
        except Exception:  # an unreadable preview never stops the summary
            return blank

    keys = [k for k, _ in _IMAGES if any(k in (it.get("files") or {}) for it in items)]  # no tiled: 2 columns
    cols = [torch.cat([cell(it, k) for it in items], 0) for k in keys]
    return write_sheet(folder / CONTACT_FILE, cols, pad=2)
