"""The captures of a batch: what INPUT holds (:func:`find_items`) and the fingerprint of each capture.

INPUT is a folder or a manifest:

* **folder**: photos (``.png``, ``.jpg``, ``.jpeg``, ``.exr``) directly in it take ``--class``; photos in a
  sub-folder named like a class (``tile/``, ``stone/``, ...) take that class. A sub-folder holding a
  ``parameters.json`` is one multi-photo capture (the MaterialGAN layout ``tilegen capture`` reads). A photo's
  pattern is ``NAME.pattern.png`` beside it, or ``patterns/NAME.png`` beside it or in INPUT.
* **manifest** (``.csv`` with a header row, or ``.jsonl``: one JSON object per line): ``photo`` (a photo or a
  capture folder), ``class``, ``pattern``, ``name``, ``scene``, ``params``, ``leave_out``, ``exposure`` and
  any capture option (``steps``, ``size``, ``seed``, ...; in JSON lines also as an ``options`` object).
  Relative paths are relative to the manifest.

A capture is named by its photo's path relative to INPUT without the suffix (``tile/bricks``) and written to
``DIR/NAME``. Its fingerprint (:func:`fingerprint`) hashes the bytes of every input file, the options as
resolved (init, precision and threads included), the generator's sha256 and the job settings; it is recorded
in the capture's ``run.json`` (``batch.fingerprint``), and a re-run skips a capture whose ``run.json`` holds
the same one.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ..classes import CLASSES
from ..errors import InputError, InputFileNotFound

__all__ = ["BatchItem", "find_items", "item_options", "fingerprint", "input_digests", "recorded_fingerprint",
           "PHOTO_SUFFIXES", "ITEM_KEYS", "BATCH_DECIDES", "RESERVED_NAMES"]

PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr")
#: manifest keys of an entry that are not capture options
ITEM_KEYS = ("photo", "class", "pattern", "name", "scene", "params", "leave_out", "exposure")
#: capture options the batch sets for every capture (not per photo)
BATCH_DECIDES = ("threads", "progress", "progress_every")
#: names in DIR the batch writes itself
RESERVED_NAMES = ("summary.json", "index.html", "contact.png")


@dataclass
class BatchItem:
    """One capture of a batch: its name (``DIR/NAME``), class, photo(s) and per-photo settings."""

    name: str
    cls: str
    photos: list
    pattern: Optional[str] = None
    options: dict = field(default_factory=dict)
    scenes: list = field(default_factory=list)
    params: Optional[str] = None
    leave_out: Optional[int] = None
    exposure: Optional[str] = None
    where: str = ""


def _is_photo(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES and not p.stem.lower().endswith(".pattern")


def _pattern_for(p: Path, root: Path) -> Optional[str]:
    stem = p.name if p.is_dir() else p.stem
    cands = [p.parent / f"{stem}.pattern{s}" for s in PHOTO_SUFFIXES]
    cands += [d / "patterns" / f"{stem}{s}" for d in dict.fromkeys((p.parent, root)) for s in PHOTO_SUFFIXES]
    return next((str(c) for c in cands if c.is_file()), None)


def _name(p: Path, root: Path) -> str:
    rel = p.relative_to(root)
    return (rel.parent / (rel.name if p.is_dir() else rel.stem)).as_posix()


def _scan_folder(root: Path, cls: Optional[str], skip: Optional[Path]) -> list[BatchItem]:
    items: list[BatchItem] = []

    def add(p: Path, c: Optional[str]) -> None:
        if c is None:
            raise InputError(f"{p}: no material class; pass --class CLASS or move it into a class folder "
                             f"({', '.join(f'{k}/' for k in CLASSES)})")
        items.append(BatchItem(_name(p, root), c, [str(p)], _pattern_for(p, root), where=str(p)))

    def scan(folder: Path, c: Optional[str], top: bool) -> None:
        for e in sorted(folder.iterdir()):
            if e.name.startswith(".") or (skip is not None and e.resolve() == skip):
                continue
            if e.is_dir():
                if e.name == "patterns":
                    continue
                if (e / "parameters.json").is_file():
                    add(e, c)
                elif top and e.name in CLASSES:
                    scan(e, e.name, False)
                else:
                    raise InputError(f"{e}: not a class folder ({', '.join(CLASSES)}), a capture folder (with "
                                     f"parameters.json) or patterns/; rename it, move it out of {root}, or "
                                     f"pass a manifest")
            elif _is_photo(e):
                add(e, c)

    scan(root, cls, True)
    return items


def _convert(key: str, value, where: str):
    """A manifest value (a CSV string or a JSON value) as the type of capture option ``key``."""
    from ..capture.options import CaptureOptions

    hints = typing.get_type_hints(CaptureOptions)
    kind = hints[key]
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    base = args[0] if args else kind
    if value is None or value == "":
        if args:
            return None
        raise InputError(f"{where}: {key} is empty; give a value or drop it")
    try:
        if base is bool:
            if isinstance(value, bool):
                return value
            s = str(value).strip().lower()
            if s in ("1", "true", "yes"):
                return True
            if s in ("0", "false", "no"):
                return False
            raise ValueError(value)
        if base is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(value)
            return int(value) if not isinstance(value, str) else int(value.strip())
        if base is float:
            if isinstance(value, bool):
                raise ValueError(value)
            return float(value)
        return str(value)
    except (TypeError, ValueError):
        example = {bool: "true", int: "100", float: "0.02"}.get(base, "name")
        raise InputError(f"{where}: {key}={value!r} is not {'a number' if base in (int, float) else 'true/false'}"
                         f"; use e.g. {key}={example}") from None


def _entry(raw: dict, base: Path, where: str) -> BatchItem:
    from ..capture.options import CaptureOptions

    raw = dict(raw)
    nested = raw.pop("options", None) or {}
    if not isinstance(nested, dict):
        raise InputError(f"{where}: 'options' must be an object of capture options, e.g. {{\"steps\": 100}}")
    fields = {f.name for f in dataclasses.fields(CaptureOptions)}
    options = {}
    pairs = [(k, v, False) for k, v in raw.items()] + [(k, v, True) for k, v in nested.items()]
    for key, value, in_options in pairs:
        key = str(key).strip()
        if key in ITEM_KEYS and not in_options:
            continue
        if key in BATCH_DECIDES:
            raise InputError(f"{where}: {key} is set for the whole batch (--threads, --workers), not per photo; "
                             f"drop it from the manifest")
        if key not in fields:
            raise InputError(f"{where}: unknown key {key!r}; use {', '.join(ITEM_KEYS)} or a capture option "
                             f"({', '.join(sorted(fields - set(BATCH_DECIDES)))})")
        if value not in (None, ""):
            options[key] = _convert(key, value, where)

    def path(key):
        v = raw.get(key)
        return None if v in (None, "") else str((base / str(v).strip()).absolute())

    photo = path("photo")
    if photo is None:
        raise InputError(f"{where}: no photo; every entry needs a photo (a file, or a capture folder)")
    cls = str(raw.get("class") or "").strip()
    if cls not in CLASSES:
        raise InputError(f"{where}: class {cls!r} is not one of {', '.join(CLASSES)}; give each entry a class")
    leave_out = raw.get("leave_out")
    if leave_out not in (None, ""):
        try:
            leave_out = int(leave_out)
        except (TypeError, ValueError):
            raise InputError(f"{where}: leave_out={leave_out!r} is not a photo index; use e.g. leave_out=2") from None
    else:
        leave_out = None
    exposure = str(raw.get("exposure") or "").strip() or None
    if exposure not in (None, "free", "fixed"):
        raise InputError(f"{where}: exposure={exposure!r}; use free or fixed")
    p = Path(photo)
    name = str(raw.get("name") or "").strip()
    if not name:
        try:
            name = _name(p, base)
        except ValueError:  # outside the manifest's folder
            name = p.name if p.suffix.lower() not in PHOTO_SUFFIXES else p.stem
    return BatchItem(name, cls, [photo], path("pattern") or (_pattern_for(p, base) if p.exists() else None),
                     options, [path("scene")] if path("scene") else [], path("params"), leave_out, exposure, where)


def _read_manifest(path: Path) -> list[BatchItem]:
    base = path.parent
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read the manifest ({e}); pass a UTF-8 .csv or .jsonl file") from None
    items = []
    if path.suffix.lower() == ".csv":
        rows = csv.DictReader(text.splitlines())
        if not rows.fieldnames or "photo" not in [f.strip() for f in rows.fieldnames]:
            raise InputError(f"{path}: no 'photo' column in the header row; start the file with e.g. "
                             f"photo,class,pattern")
        for i, row in enumerate(rows, start=2):
            if None in row:
                raise InputError(f"{path} line {i}: more cells than header columns; quote cells holding commas")
            clean = {k.strip(): (v or "").strip() for k, v in row.items()}
            if any(clean.values()):
                items.append(_entry(clean, base, f"{path} line {i}"))
        return items
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise InputError(f"{path} line {i}: not JSON ({e.msg}); write one JSON object per line") from None
        if not isinstance(obj, dict):
            raise InputError(f"{path} line {i}: expected a JSON object such as {{\"photo\": \"a.png\", "
                             f"\"class\": \"stone\"}}")
        items.append(_entry(obj, base, f"{path} line {i}"))
    return items


def find_items(input_path, cls: Optional[str] = None, out=None) -> list[BatchItem]:
    """The captures of INPUT (a folder or a manifest, see the module docstring); ``out`` (the batch folder)
    is never scanned.

    Raises:
        InputError, InputFileNotFound: one line naming the file or entry and the fix.
    """
    p = Path(os.path.abspath(os.path.expanduser(str(input_path))))
    if not p.exists():
        raise InputFileNotFound(f"{input_path}: no such folder or manifest; check the path")
    if p.is_dir():
        items = _scan_folder(p, cls, Path(out).resolve() if out is not None else None)
    elif p.suffix.lower() in (".csv", ".jsonl", ".ndjson", ".json"):
        items = _read_manifest(p)
        if cls is not None:
            raise InputError(f"--class {cls}: a manifest gives each entry its class; drop --class")
    else:
        raise InputError(f"{input_path}: not a folder or a manifest (.csv, .jsonl); pass a folder of photos or a "
                         f"manifest")
    if not items:
        raise InputError(f"{input_path}: no photos ({', '.join(PHOTO_SUFFIXES)}) found; pass a folder of photos "
                         f"or a manifest with entries")
    seen: dict[str, str] = {}
    for it in items:
        parts = it.name.split("/")
        if os.path.isabs(it.name) or any(x in ("", ".", "..") for x in parts) or it.name in RESERVED_NAMES:
            raise InputError(f"{it.where}: capture name {it.name!r} cannot be a folder of --out; give the entry "
                             f"another name")
        if it.name in seen:
            raise InputError(f"{it.where} and {seen[it.name]} both make the capture {it.name!r}; rename one (or "
                             f"give manifest entries a name)")
        seen[it.name] = it.where
    return items


def item_options(base, item: BatchItem):
    """The validated :class:`~tilegen_mi.capture.options.CaptureOptions` of ``item``: ``base`` with the
    entry's own options, the init resolved for its class."""
    from ..capture.options import CLASS_INIT

    try:
        opts = dataclasses.replace(base, **item.options).validate()
    except InputError as e:
        raise InputError(f"{item.where}: {e}") from None
    init = (opts.init or CLASS_INIT[item.cls]) if opts.method == "gan" else None
    return dataclasses.replace(opts, init=init)


def _sha(path) -> Optional[str]:
    from ..nets import file_sha256

    try:
        return file_sha256(path)
    except OSError:
        return None  # missing or unreadable: the capture itself reports it


def input_digests(item: BatchItem) -> dict:
    """sha256 of every input file of ``item`` (every file of a capture folder; None for a missing file), by
    file name (a collection that moved keeps its fingerprints)."""
    photos = []
    for ph in item.photos:
        p = Path(ph)
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if f.is_file() and not f.name.startswith("."))
            photos += [[f.relative_to(p.parent).as_posix(), _sha(f)] for f in files]
        else:
            photos.append([p.name, _sha(p)])
    return {"photos": photos, "pattern": _sha(item.pattern) if item.pattern else None,
            "scenes": [_sha(s) for s in item.scenes], "params": _sha(item.params) if item.params else None}


def fingerprint(item: BatchItem, options, generator_sha: Optional[str], job: dict) -> str:
    """The hex sha256 a capture is known by: input bytes, resolved options (``progress`` settings left out),
    generator sha256 and job settings (``tiled``, ``export``, ``exposure``, ``leave_out``)."""
    opts = {k: v for k, v in options.to_dict().items() if k not in ("progress", "progress_every")}
    blob = {"class": item.cls, "inputs": input_digests(item), "options": opts, "generator": generator_sha,
            "job": job, "vgg19_env": os.environ.get("TILEGEN_VGG19_WEIGHTS")}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


def recorded_fingerprint(folder) -> Optional[str]:
    """The fingerprint a capture folder's ``run.json`` records (None: no capture, or not from a batch)."""
    try:
        rec = json.loads((Path(folder) / "run.json").read_text())
        return (rec.get("batch") or {}).get("fingerprint")
    except (OSError, ValueError, AttributeError):
        return None
