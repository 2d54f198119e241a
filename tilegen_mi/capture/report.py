"""Capture outputs: the folder layout, the loss plot (drawn with Pillow) and ``report.html``.

:func:`write_capture` writes the files of one capture folder into the new side of an
:class:`~tilegen_mi.output.OutputFolder` swap (the capture pipeline, :mod:`.pipeline`, owns the swap, so an
interrupted capture leaves no half-written folder; :func:`write_outputs` is the same for a library caller)::

    out_dir/
      material/      the captured material (tilegen_mi.maps.io.save_material layout)
      target.png     the photo as used (centre crop, resized; display values)
      pattern.png    the condition pattern (conditional classes)
      render.png     re-render of the result in the capture scene (tonemapped)
      tiled_2x2.png  2x2 tiled Mitsuba render (scenes/preview.xml)
      loss.png       loss curves
      report.html    everything on one page (images referenced relatively)
      run.json       options, versions, seed, timings, final losses, tileability, loss history
      latent.safetensors (+ latent.json)  GAN method: the optimised latent, for `tilegen edit` (capture/latent.py)
"""
from __future__ import annotations

import html
import json
import math
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

from ..atomic import atomic_path
from ..jsonio import json_default
from ..maps.color import tonemap
from ..output import OutputFolder
from ..system.versions import versions

RUN_FILE = "run.json"
#: the 2x2 tiled preview of every material the package writes (capture, generate, edit)
TILED_FILE = "tiled_2x2.png"


# ------------------------------------------------------------------------------------------------
# loss plot
# ------------------------------------------------------------------------------------------------
def _nice_log_ticks(lo: float, hi: float) -> list[float]:
    out = []
    for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1):
        for m in (1, 2, 5):
            v = m * 10.0 ** e
            if lo <= v <= hi:
                out.append(v)
    return out


def _nice_step(span: float, target: int = 6) -> float:
    raw = span / max(1, target)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1
    for m in (1, 2, 5, 10):
        if m * mag >= raw:
            return m * mag
    return 10 * mag


def plot_losses(history: Sequence[dict], path: str | os.PathLike, width: int = 720, height: int = 400,
                series: Sequence[tuple[str, str, tuple]] = (("total", "total", (20, 20, 20)),
                                                            ("style", "style (Gram)", (31, 119, 180)),
                                                            ("l1", "L1 16x16", (230, 120, 20)))) -> Path:
    """Draw the loss curves of a capture as a PNG (log-scale y axis), atomically.

    Unshifted steps are drawn as solid lines; the total loss of all steps (shifted ones included) as a
    light grey line behind them. A vertical line marks where the render size changes (the coarse-to-fine
    schedule), since the losses on either side are of different image sizes.

    Args:
        history: per-step records with the keys named in ``series`` and ``shifted``.
        path: output ``.png``.

    Returns:
        The written path.
    """
    from PIL import Image, ImageDraw, ImageFont

    img = Image.new("RGB", (width, height), "white")
    d = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    left, right, top, bottom = 64, 16, 28, 44
    pw, ph = width - left - right, height - top - bottom
    # a term that is zero on every step (the fair pixel baseline has no style term) is not drawn
    series = tuple(t for t in series if any(r.get(t[0], 0) > 0 for r in history)) or series[:1]
    recs = [r for r in history if all(math.isfinite(r.get(k, float("nan"))) and r.get(k, 0) > 0 for k, _, _ in series)]
    d.text((left, 6), "capture loss (log scale); grey: all steps incl. shifted", fill=(60, 60, 60), font=font)
    if not recs:
        d.text((left + 10, top + ph // 2), "no finite loss values", fill=(200, 0, 0), font=font)
    else:
        vals = [r[k] for r in recs for k, _, _ in series]
        lo, hi = min(vals), max(vals)
        if hi / lo < 1.5:
            lo, hi = lo / 1.25, hi * 1.25
        llo, lhi = math.log10(lo), math.log10(hi)
        s0 = recs[0]["step"]
        s1 = max(recs[-1]["step"], s0 + 1)

        def xy(step, v):
            x = left + (step - s0) / (s1 - s0) * pw
            y = top + ph - (math.log10(v) - llo) / (lhi - llo) * ph
            return x, y

        d.rectangle([left, top, left + pw, top + ph], outline=(150, 150, 150))
        for t in _nice_log_ticks(lo, hi):
            _, y = xy(s0, t)
            d.line([left, y, left + pw, y], fill=(232, 232, 232))
            d.text((4, y - 6), f"{t:.0e}" if (t < 1e-2 or t >= 1e3) else f"{t:g}", fill=(80, 80, 80), font=font)
        step = _nice_step(s1 - s0)
        t = math.ceil(s0 / step) * step
        while t <= s1:
            x, _ = xy(t, lo)
            d.line([x, top + ph, x, top + ph + 4], fill=(120, 120, 120))
            d.text((x - 8, top + ph + 6), f"{int(t)}", fill=(80, 80, 80), font=font)
            t += step
        d.text((left + pw // 2 - 12, height - 16), "step", fill=(60, 60, 60), font=font)
        for a, b in zip(recs, recs[1:]):  # the coarse-to-fine switch: the loss is of another image size
            if a.get("render_size") != b.get("render_size"):
                x, _ = xy(b["step"], lo)
                d.line([x, top, x, top + ph], fill=(120, 120, 120), width=1)
                d.text((x + 4, top + ph - 16), f"render {a.get('render_size')} -> {b.get('render_size')} px",
                       fill=(80, 80, 80), font=font)
        pts = [xy(r["step"], r["total"]) for r in recs]
        if len(pts) > 1:
            d.line(pts, fill=(200, 200, 200), width=1)
        plain = [r for r in recs if not r.get("shifted")] or recs
        for i, (key, label, colour) in enumerate(series):
            pts = [xy(r["step"], r[key]) for r in plain]
            if len(pts) > 1:
                d.line(pts, fill=colour, width=2)
            elif pts:
                x, y = pts[0]
                d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=colour)
            lx = left + pw - 130
            ly = top + 8 + 14 * i
            d.line([lx, ly + 6, lx + 18, ly + 6], fill=colour, width=2)
            d.text((lx + 24, ly), label, fill=(40, 40, 40), font=font)
    path = Path(path)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
    return path


def run_record(result, inputs: Optional[dict] = None, command: Optional[list] = None,
               extra: Optional[dict] = None) -> dict:
    """The ``run.json`` content of a :class:`~tilegen_mi.capture.options.CaptureResult`."""
    from ..tiling import seam_ratio

    mat = result.material
    maps = {"albedo": mat.albedo, "height": mat.height, "roughness": mat.roughness}
    if mat.metallic is not None:
        maps["metallic"] = mat.metallic
    rec = {
        "format": "tilegen_mi.capture.v1",
        "command": command if command is not None else sys.argv,
        "class": mat.material_class,
        "inputs": inputs or {},
        "options": result.options.to_dict(),
        "seed": result.options.seed,
        "versions": versions(),
        "material_size": list(mat.size),
        "capture_size": int(result.target.shape[-1]),
        "height_scale": result.height_scale,
        "light_scale": result.light_scale,
        "final": result.final,
        "timings": result.timings,
        "seam_ratio": {k: round(seam_ratio(v), 4) for k, v in maps.items()},
        "events": result.events,
        "generator": result.generator,
        "precision": result.precision,
        "history": [{k: (round(v, 6) if isinstance(v, float) else v) for k, v in r.items()} for r in result.history],
    }
    if extra:
        rec.update(extra)
    return rec


# ------------------------------------------------------------------------------------------------
# HTML
# ------------------------------------------------------------------------------------------------
_CSS = """body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1200px}
h1{font-size:20px;margin:0 0 4px} h2{font-size:16px;margin:22px 0 8px}
.row{display:flex;flex-wrap:wrap;gap:14px} figure{margin:0} figcaption{font-size:12px;color:#555;text-align:center}
img{image-rendering:auto;border:1px solid #ccc;background:#eee} .big img{width:320px;height:320px}
.maps img{width:200px;height:200px} table{border-collapse:collapse;font-size:13px}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:left} .muted{color:#777;font-size:12px}"""


def _fig(src: str, caption: str) -> str:
    return (f'<figure><img src="{html.escape(src)}" alt="{html.escape(caption)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _table(rows: Sequence[tuple[str, object]]) -> str:
    body = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _viewer(files: dict[str, str]) -> str:
    if "viewer" not in files:
        return ""
    src = html.escape(files["viewer"])
    return (f'<h2>Interactive view (<a href="{src}">open on its own</a>)</h2>'
            f'<iframe src="{src}" title="material viewer" style="width:100%;height:1220px;border:1px solid #ccc">'
            f'</iframe>')


def report_html(record: dict, files: dict[str, str]) -> str:
    """A one-page HTML report; ``files`` maps roles (target, render, tiled, loss, pattern, albedo, ...)
    to paths relative to the report."""
    fin = record.get("final", {})
    tim = record.get("timings", {})
    opt = record.get("options", {})
    title = f"tilegen capture: {record.get('class')} ({opt.get('method')})"
    main = [_fig(files[k], cap) for k, cap in (("target", "target photo (as used)"),
                                               ("render", "re-render, capture scene"),
                                               ("tiled", "2x2 tiled render (Mitsuba)")) if k in files]
    main += [_fig(v, k.split(":", 1)[1]) for k, v in files.items() if k.startswith("extra:")]
    maps = [_fig(files[k], k) for k in ("pattern", "albedo", "height", "roughness", "metallic", "normal")
            if k in files]
    summary = [
        ("photo", record.get("inputs", {}).get("photo", "-")),
        ("pattern", record.get("inputs", {}).get("pattern", "-")),
        ("final loss (total / style / L1)",
         f"{fin.get('total', float('nan')):.5g} / {fin.get('style', float('nan')):.5g} / {fin.get('l1', float('nan')):.5g}"),
        ("style distance to photo", f"{fin.get('style_distance', float('nan')):.5g}"),
        ("height scale (normal intensity)", f"{record.get('height_scale', float('nan')):.4g}"),
        ("light scale", f"{record.get('light_scale', float('nan')):.4g}"),
        ("material size / capture size", f"{record.get('material_size')} / {record.get('capture_size')}"),
        ("periodicity error (GAN: max |G(tiled inputs) - tiled maps|)",
         f"{fin['periodicity_error']:.2g}" if fin.get("periodicity_error") is not None else "-"),
        ("seam ratio (about 1 = tileable)", ", ".join(f"{k} {v:.2f}" for k, v in record.get("seam_ratio", {}).items())),
        ("time (total / per step)", f"{tim.get('total', 0):.1f} s / {tim.get('per_step', 0):.3f} s"),
    ]
    options = [(k, v) for k, v in opt.items()]
    vers = list(record.get("versions", {}).items())
    events = "".join(f"<li>{html.escape(e)}</li>" for e in record.get("events", [])) or "<li>none</li>"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title><style>{_CSS}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p class="muted">Renders are linear radiance shown with clamp + gamma 2.2; the photo is compared as stored.
The captured maps are in <a href="material/">material/</a>; all numbers are in <a href="run.json">run.json</a>.</p>
<div class="row big">{''.join(main)}</div>
{_viewer(files)}
<h2>Maps</h2>
<div class="row maps">{''.join(maps)}</div>
<h2>Loss</h2>
{_fig(files['loss'], 'loss per step') if 'loss' in files else ''}
<h2>Result</h2>
{_table(summary)}
<h2>Notices</h2><ul>{events}</ul>
<h2>Options</h2>
{_table(options)}
<h2>Versions</h2>
{_table(vers)}
</body></html>
"""


# ------------------------------------------------------------------------------------------------
# the folder
# ------------------------------------------------------------------------------------------------
def write_capture(result, folder: str | os.PathLike, inputs: Optional[dict] = None, tiled: bool = True,
                  tiled_res: int = 512, tiled_spp: int = 16, command: Optional[list] = None,
                  extra: Optional[dict] = None, extra_materials: Optional[dict] = None,
                  extra_images: Optional[dict] = None) -> dict:
    """Write the capture folder's files (see the module docstring) into ``folder`` (an empty folder, the
    temporary side of an :class:`~tilegen_mi.output.OutputFolder` swap) and return the ``run.json`` record.

    Args:
        result: a :class:`~tilegen_mi.capture.options.CaptureResult`.
        inputs: photo/pattern provenance for ``run.json``.
        tiled: render ``tiled_2x2.png`` (2x2, Mitsuba preview scene).
        tiled_res, tiled_spp: resolution and samples of the tiled render.
        extra_materials: ``{folder name: Material}`` also saved (e.g. a ground truth).
        extra_images: ``{file name: (1, C, H, W) display image}`` also saved and shown in the report.
    """
    import time

    from ..maps import save_image, save_material

    tmp = Path(folder)
    t0 = time.perf_counter()
    record = run_record(result, inputs, command, extra)
    files: dict[str, str] = {}
    mat = result.material
    save_material(mat, tmp / "material", extra_meta={"capture": {
        "method": result.options.method, "init": result.options.init, "steps": result.options.steps,
        "light_scale": result.light_scale, "photo": (inputs or {}).get("photo"),
        "pattern": (inputs or {}).get("pattern")}})
    for k in ("albedo", "height", "roughness", "metallic", "normal"):
        if (tmp / "material" / f"{k}.png").is_file():
            files[k] = f"material/{k}.png"
    if result.latent is not None:  # the editable latent (tilegen edit), see capture/latent.py
        from .latent import LATENT_FILE, save_capture_latent

        save_capture_latent(tmp / LATENT_FILE, result, inputs)
        record["latent"] = LATENT_FILE
    save_image(tmp / "target.png", result.target)
    files["target"] = "target.png"
    if result.pattern is not None:
        save_image(tmp / "pattern.png", result.pattern)
        files["pattern"] = "pattern.png"
    save_image(tmp / "render.png", tonemap(result.render))
    files["render"] = "render.png"
    if tiled:
        from ..render import render_tiled

        t1 = time.perf_counter()
        img = render_tiled(mat, n=2, res=tiled_res, spp=tiled_spp, light_scale=result.light_scale)
        save_image(tmp / TILED_FILE, tonemap(img))
        files["tiled"] = TILED_FILE
        record["timings"]["tiled_render"] = time.perf_counter() - t1
    for name, m in (extra_materials or {}).items():
        save_material(m, tmp / name)
    for name, im in (extra_images or {}).items():
        save_image(tmp / name, im)
        files[f"extra:{name}"] = name
    plot_losses(result.history, tmp / "loss.png")
    files["loss"] = "loss.png"
    files["viewer"] = "viewer.html"
    record["timings"]["write"] = time.perf_counter() - t0
    record["files"] = files
    finish_capture(tmp, record)
    from ..view import write_viewer  # the relightable, tiled browser view (reads run.json: the light scale)

    write_viewer(tmp)
    return record


def finish_capture(folder: str | os.PathLike, record: dict) -> None:
    """(Re)write ``run.json`` and ``report.html`` of a capture folder from ``record``."""
    folder = Path(folder)
    (folder / RUN_FILE).write_text(json.dumps(record, indent=1, default=json_default) + "\n")
    (folder / "report.html").write_text(report_html(record, record.get("files", {})))


def write_outputs(result, out_dir: str | os.PathLike, **kw) -> Path:
    """A capture folder at ``out_dir`` in one atomic swap (:class:`~tilegen_mi.output.OutputFolder`, kind
    ``capture``): :func:`write_capture` into the new folder; the previous capture folder, if any, is replaced
    only once the new one is complete (the user's own files in it are kept). ``kw`` as :func:`write_capture`.

    Raises:
        OutputError: ``out_dir`` is unsafe (a file, a link, another command's folder) or cannot be written.
    """
    owned = set((kw.get("extra_materials") or {})) | set((kw.get("extra_images") or {}))
    out = OutputFolder(out_dir, "capture", extra_owned=frozenset(owned)).check()
    with out.write() as tmp:
        write_capture(result, tmp, **kw)
    return out.path


__all__ = ["write_capture", "write_outputs", "finish_capture", "plot_losses", "report_html", "run_record", "RUN_FILE",
           "TILED_FILE"]
