"""Small shared helpers: seed lists, atomic writes, progress bars, JSON."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from .errors import InputError, OutputError

SEEDS_HINT = "use e.g. '0-7' or '1,4,10-12'"


def parse_seeds(spec: str | int | Iterable[int]) -> list[int]:
    """``"0-7"`` -> [0..7]; ``"1,4,10-12"`` -> [1, 4, 10, 11, 12]; ints and lists pass through."""
    if isinstance(spec, int):
        return [spec]
    if not isinstance(spec, str):
        return [int(s) for s in spec]
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else (part, None)
                a, b = int(a), int(b)
                if b < a:
                    raise InputError(f"bad seed range {part!r}: end before start; {SEEDS_HINT}")
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
        except (TypeError, ValueError) as e:
            if isinstance(e, InputError):
                raise
            raise InputError(f"bad seed {part!r} in {spec!r}; {SEEDS_HINT}") from None
    if not out:
        raise InputError(f"no seeds in {spec!r}; {SEEDS_HINT}")
    return out


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling path; on success it replaces ``path`` atomically, on error it is removed.

    Works for files and directories alike (whatever the body creates at the yielded path).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as e:
        raise OutputError(f"{path}: cannot write there ({e.strerror or e}); choose another output path or make "
                          f"{path.parent} writable") from None
    target = tmp / path.name
    try:
        yield target
        if not target.exists():
            raise RuntimeError(f"atomic_path: nothing was written for {path}")
        if path.is_dir() and not path.is_symlink() and target.is_dir():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent)) / path.name
            os.replace(path, old)
            try:
                os.replace(target, path)
            except BaseException:
                os.replace(old, path)  # put the previous folder back: never leave the target missing
                raise
            finally:
                shutil.rmtree(old.parent, ignore_errors=True)
        else:
            os.replace(target, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_json(path: str | os.PathLike, obj) -> None:
    """Write JSON atomically (indent 1, sorted keys off, non-ASCII kept)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, ensure_ascii=False, default=_json_default) + "\n")


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def progress(iterable=None, total=None, desc: str | None = None, disable: bool | None = None, **kw):
    """A tqdm progress bar on stderr (quiet when stderr is not a terminal unless TILEGEN_PROGRESS=1)."""
    from tqdm.auto import tqdm

    if disable is None:
        disable = not (sys.stderr.isatty() or os.environ.get("TILEGEN_PROGRESS") == "1")
    return tqdm(iterable, total=total, desc=desc, disable=disable, dynamic_ncols=True, **kw)


def repo_root() -> Path:
    """The checkout root (holds ``scenes/``), or the TILEGEN_ROOT override."""
    env = os.environ.get("TILEGEN_ROOT")
    return Path(env) if env else Path(__file__).resolve().parents[1]


def scenes_dir() -> Path:
    """The shipped Mitsuba scenes: ``$TILEGEN_ROOT/scenes`` when set, else ``tilegen_mi/scenes`` inside an
    installed wheel, else the checkout's top-level ``scenes/`` (editable installs and a plain checkout)."""
    if os.environ.get("TILEGEN_ROOT"):
        return repo_root() / "scenes"
    packaged = Path(__file__).resolve().parent / "scenes"
    return packaged if (packaged / "flash.xml").is_file() else repo_root() / "scenes"


def weights_dir() -> Path:
    return Path(os.environ.get("TILEGEN_WEIGHTS", Path(__file__).resolve().parent / "weights"))
