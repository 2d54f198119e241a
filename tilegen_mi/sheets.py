"""Sample and contact sheets: PNG grids of materials, one row per item, one column per display image.

Every sheet of the package is made here: the training sample sheets (``RUN_DIR/samples/*.png``), the
dataset contact sheet (``tilegen dataset``: ``contact.png``) and the evaluation sheets
(``scripts/eval_generator.py --sheets``: ``docs/samples_<class>.png``), and the labelled one-row sheets of
validation and the benchmarks (:func:`labelled_row`) and the labelled grids of image files
(:func:`contact_grid`, e.g. the re-renders of one set of captures per row).

Display conversion of a :class:`~tilegen_mi.maps.material.Material` (all columns are (B, 3, H, W) in [0, 1]):

* ``albedo``: linear albedo tonemapped for display (clamp, gamma 2.2: :func:`tilegen_mi.maps.color.tonemap`);
* ``height``, ``roughness``, ``metallic``: the map as grey (metallic only for classes that have one);
* ``normal``: the normal map encoded as ``n / 2 + 0.5``;
* ``pattern``: a one-channel pattern as grey, a colour pattern tonemapped (only when a pattern is given);
* ``flash``: the built-in flash render (:func:`tilegen_mi.render.render_flash`), tonemapped.

:func:`material_columns` picks and orders the columns, :func:`write_sheet` assembles rows of cells (each
optionally resized to a square cell and framed with a white border) and writes the PNG atomically.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
import torch.nn.functional as F

from .maps.color import tonemap

__all__ = ["SAMPLE_COLUMNS", "CONTACT_COLUMNS", "COLUMN_NAMES", "grey", "pattern_display", "flash_display",
           "material_columns", "write_sheet", "save_material_sheet", "labelled_row", "contact_grid"]

#: Training and evaluation sample sheets: the condition first, the render last.
SAMPLE_COLUMNS = ("pattern", "albedo", "height", "roughness", "metallic", "flash")
#: Dataset contact sheets: the maps, their normals, then the pattern and the render.
CONTACT_COLUMNS = ("albedo", "height", "roughness", "metallic", "normal", "pattern", "flash")
#: Every column :func:`material_columns` knows.
COLUMN_NAMES = ("pattern", "albedo", "height", "roughness", "metallic", "normal", "flash")


def grey(t: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) map -> (B, 3, H, W) grey display image, clamped to [0, 1]."""
    return t.clamp(0, 1).repeat(1, 3, 1, 1)


def pattern_display(pattern: torch.Tensor) -> torch.Tensor:
    """(B, P, H, W) pattern -> (B, 3, H, W): one channel as grey, a (linear) colour pattern tonemapped."""
    return grey(pattern) if pattern.shape[1] == 1 else tonemap(pattern[:, :3])


def flash_display(mat) -> torch.Tensor:
    """The built-in flash render of ``mat`` as a (B, 3, H, W) display image (no gradient)."""
    from .render import render_flash

    with torch.no_grad():
        return tonemap(render_flash(mat.detach()))


def material_columns(mat, pattern: torch.Tensor | None = None,
                     columns: Sequence[str] = SAMPLE_COLUMNS) -> list[torch.Tensor]:
    """Display images of ``mat`` in the order of ``columns`` (names from :data:`COLUMN_NAMES`).

    ``pattern`` is left out when ``pattern`` is None, ``metallic`` when the material has none.

    Returns:
        list of (B, 3, H, W) tensors in [0, 1].
    """
    unknown = [c for c in columns if c not in COLUMN_NAMES]
    if unknown:
        raise ValueError(f"unknown sheet column(s) {unknown}; expected names from {COLUMN_NAMES}")
    make = {
        "pattern": lambda: None if pattern is None else pattern_display(pattern),
        "albedo": lambda: tonemap(mat.albedo),
        "height": lambda: grey(mat.height),
        "roughness": lambda: grey(mat.roughness),
        "metallic": lambda: None if mat.metallic is None else grey(mat.metallic),
        "normal": lambda: mat.normal() * 0.5 + 0.5,
        "flash": lambda: flash_display(mat),
    }
    with torch.no_grad():
        cols = [make[name]() for name in columns]
    return [c.detach().float().cpu() for c in cols if c is not None]


def write_sheet(path, columns: Sequence[torch.Tensor], cell: int | None = None, pad: int = 0, scale: int = 1,
                optimize: bool = False) -> Path:
    """Write a PNG grid, atomically: row i holds item i of every column.

    Args:
        path: output PNG.
        columns: (B, 3, H, W) display images in [0, 1] (all with the same B; the same H, W unless ``cell``).
        cell: resize every cell to ``cell`` x ``cell`` (bilinear, antialiased) before assembly.
        pad: white border of ``pad`` pixels around every cell.
        scale: enlarge the finished grid by this integer factor (nearest neighbour).
        optimize: let PNG spend more time on a smaller file.
    """
    import numpy as np
    from PIL import Image

    from .atomic import atomic_path

    rows = []
    for i in range(columns[0].shape[0]):
        cells = [c[i].float() for c in columns]
        if cell:
            cells = [F.interpolate(c[None], size=(cell, cell), mode="bilinear", antialias=True,
                                   align_corners=False)[0] for c in cells]
        if pad:
            cells = [F.pad(c, (pad, pad, pad, pad), value=1.0) for c in cells]
        rows.append(torch.cat(cells, 2))
    img = torch.cat(rows, 1).clamp(0, 1)
    if scale > 1:
        img = F.interpolate(img[None], scale_factor=scale, mode="nearest")[0]
    arr = (img.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(arr).save(tmp, format="PNG", optimize=optimize)
    return path


def save_material_sheet(path, mat, pattern: torch.Tensor | None = None, columns: Sequence[str] = SAMPLE_COLUMNS,
                        cell: int | None = None, pad: int = 2) -> Path:
    """Write the sheet of a batch of materials: one row per item, ``columns`` as in :func:`material_columns`."""
    return write_sheet(path, material_columns(mat, pattern, columns), cell=cell, pad=pad)


def labelled_row(images: Sequence[torch.Tensor], labels: Sequence[str], path,
                 cell: int = 160, title: str | None = None) -> Path:
    """A one-row PNG of display images (each (1, C, H, W) in [0, 1]) with labels, written atomically."""
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    from .atomic import atomic_path

    font = ImageFont.load_default()
    top = 16 if title else 0
    sheet = Image.new("RGB", (cell * len(images), cell + 14 + top), "white")
    d = ImageDraw.Draw(sheet)
    if title:
        d.text((4, 2), title, fill=(30, 30, 30), font=font)
    for i, (im, lab) in enumerate(zip(images, labels)):
        t = im.detach().float().clamp(0, 1)[0]
        if t.shape[0] == 1:
            t = t.repeat(3, 1, 1)
        a = (t.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
        tile = Image.fromarray(a).resize((cell, cell), Image.LANCZOS)
        sheet.paste(tile, (i * cell, top))
        d.text((i * cell + 3, top + cell + 1), lab, fill=(30, 30, 30), font=font)
    path = Path(path)
    with atomic_path(path) as tmp:
        sheet.save(tmp, format="PNG", optimize=True)
    return path


def contact_grid(path, rows: Sequence[tuple[str, Sequence]], columns: Sequence[str], cell: int = 160,
                 label_width: int = 120) -> Path:
    """A labelled PNG grid of image files, written atomically; returns ``path``.

    Args:
        path: output PNG.
        rows: ``(label, files)`` per row; ``files`` holds one image path (or ``None``) per column. A missing
            file leaves its cell grey with "n/a" (a capture that did not run stays visible as a gap).
        columns: the column labels (written above the cells).
        cell: side of every (square, Lanczos-resized) cell in pixels.
        label_width: least width of the row-label margin in pixels (wider when a label line needs it).
    """
    from PIL import Image, ImageDraw, ImageFont

    from .atomic import atomic_path

    if not rows or not columns:
        raise ValueError("contact_grid needs at least one row and one column")
    font = ImageFont.load_default()
    top = 14
    label_width = max([label_width] + [int(font.getlength(line)) + 8 for label, _ in rows
                                       for line in str(label).splitlines()])
    sheet = Image.new("RGB", (label_width + cell * len(columns), top + cell * len(rows)), "white")
    d = ImageDraw.Draw(sheet)
    for j, name in enumerate(columns):
        d.text((label_width + j * cell + 3, 1), str(name), fill=(30, 30, 30), font=font)
    for i, (label, files) in enumerate(rows):
        if len(files) != len(columns):
            raise ValueError(f"row {label!r} has {len(files)} files for {len(columns)} columns")
        y = top + i * cell
        d.multiline_text((3, y + cell // 2 - 12), str(label), fill=(30, 30, 30), font=font)
        for j, f in enumerate(files):
            x = label_width + j * cell
            if f is not None and Path(f).is_file():
                sheet.paste(Image.open(f).convert("RGB").resize((cell, cell), Image.LANCZOS), (x, y))
            else:
                d.rectangle((x + 1, y + 1, x + cell - 2, y + cell - 2), fill=(200, 200, 200))
                d.text((x + cell // 2 - 8, y + cell // 2 - 6), "n/a", fill=(60, 60, 60), font=font)
    path = Path(path)
    with atomic_path(path) as tmp:
        sheet.save(tmp, format="PNG", optimize=True)
    return path
