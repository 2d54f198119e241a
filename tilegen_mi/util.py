"""Small shared helpers: seed lists, atomic writes (stale-temp cleanup, per-folder locks), output checks,
progress bars, JSON."""
from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterable, Iterator

from .errors import InputError, OutputError, TilegenError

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
def atomic_path(path: str | os.PathLike, owned=None) -> Iterator[Path]:
    """Yield a temporary sibling path; on success it replaces ``path`` atomically, on error it is removed.

    Works for files and directories alike (whatever the body creates at the yielded path).

    * The temporary sibling is ``.NAME.PID-XXXX.tmp`` (a folder holding the new ``NAME``); temp folders left by
      a killed writer (dead PID, older than :data:`STALE_SECONDS`) are removed by the next write beside them.
    * A folder is swapped in with one atomic exchange (``renameat2(RENAME_EXCHANGE)``; elsewhere two renames
      with the previous copy put back on failure) under an exclusive lock (``.NAME.lock`` beside the target,
      ``fcntl.flock``), so concurrent writers of one folder never leave it missing: the last one wins whole.
    * ``owned`` (folders only): the names the writer owns (a collection, or a predicate on a name). Entries of
      the previous folder that the new one lacks and that are not owned (the user's own files) are kept
      (hard-linked into the new folder before the swap). ``None`` replaces the folder as a whole.
    * An ``OSError`` from a full disk, a read-only file system or missing permission becomes an
      :class:`~tilegen_mi.errors.OutputError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        clean_stale(path)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp", dir=path.parent))
    except OSError as e:
        raise _output_error(path, e) from None
    target = tmp / path.name
    try:
        try:
            yield target
        except OSError as e:
            if isinstance(e, TilegenError) or e.errno not in _WRITE_ERRNOS:
                raise
            raise _output_error(path, e) from None
        if not target.exists():
            raise RuntimeError(f"atomic_path: nothing was written for {path}")
        if target.is_dir() and not target.is_symlink():
            with _locked(path):
                if path.is_dir() and not path.is_symlink():
                    if owned is not None:
                        _keep_unowned(path, target, owned)
                    _swap_dirs(target, path, tmp)
                else:
                    os.replace(target, path)
        else:
            os.replace(target, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: A temp sibling of a dead writer is removed once it is this many seconds old.
STALE_SECONDS = 5.0
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG}
_TMP_RE = re.compile(r"\.(\d+)-[A-Za-z0-9_]+\.(tmp|old)$")
_scanned: dict[str, float] = {}


def _output_error(path: Path, e: OSError) -> OutputError:
    return OutputError(f"{path}: cannot write there ({e.strerror or e}); choose another output path, free space "
                       f"or make {path.parent} writable")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (killed, not yet reaped) writes nothing more
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def clean_stale(path: str | os.PathLike, max_age: float | None = None) -> list[Path]:
    """Remove the temp siblings (``.NAME.PID-XXXX.tmp`` / ``.old``) of ``path`` that an interrupted write left:
    writer PID dead and older than ``max_age`` seconds (default :data:`STALE_SECONDS`). A previous copy
    (``.old``) of a writer killed mid-swap is put back when ``path`` is missing. Returns the removed paths.

    A folder is scanned at most every few seconds per process (writing many files into one folder stays cheap).
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    key, now = f"{parent.resolve()}/{path.name}", time.time()
    if max_age is None and now - _scanned.get(key, 0.0) < STALE_SECONDS:
        return []
    _scanned[key] = now
    age = STALE_SECONDS if max_age is None else max_age
    prefix, removed = f".{path.name}.", []
    try:
        entries = [e for e in os.scandir(parent) if e.name.startswith(prefix)]
    except OSError:
        return []
    for e in entries:
        m = _TMP_RE.fullmatch(e.name[len(prefix) - 1:])
        if not m or _pid_alive(int(m.group(1))):
            continue
        try:
            if now - e.stat(follow_symlinks=False).st_mtime < age:
                continue
            old = Path(e.path) / path.name
            if m.group(2) == "old" and old.exists() and not path.exists():
                os.replace(old, path)  # a writer died between its two renames: put the previous copy back
        except OSError:
            continue
        shutil.rmtree(e.path, ignore_errors=True)
        removed.append(Path(e.path))
    return removed


@contextlib.contextmanager
def _locked(path: Path):
    """Exclusive ``flock`` on ``.NAME.lock`` beside ``path`` (removed by the holder on release)."""
    import fcntl

    lock = path.parent / f".{path.name}.lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            break
        os.close(fd)  # the previous holder removed the file after we opened it: lock the new one
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux ``renameat2``); False where the system cannot."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_dirs(new: Path, path: Path, tmp: Path) -> None:
    """Put folder ``new`` at ``path``; the previous ``path`` ends up inside ``tmp`` (removed by the caller)."""
    if _exchange(new, path):
        return
    old = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".old", dir=path.parent)) / path.name
    os.replace(path, old)
    try:
        os.replace(new, path)
    except BaseException:
        os.replace(old, path)  # put the previous folder back: never leave the target missing
        raise
    finally:
        shutil.rmtree(old.parent, ignore_errors=True)


def _keep_unowned(old: Path, new: Path, owned) -> None:
    """Hard-link (or copy) the entries of ``old`` that ``new`` lacks and the writer does not own into ``new``."""
    is_owned = owned if callable(owned) else set(owned).__contains__
    for e in os.scandir(old):
        if (new / e.name).exists() or (new / e.name).is_symlink() or is_owned(e.name):
            continue
        src, dst = Path(e.path), new / e.name
        if e.is_symlink():
            os.symlink(os.readlink(src), dst)
        elif e.is_dir():
            shutil.copytree(src, dst, symlinks=True, copy_function=_link_or_copy)
        else:
            _link_or_copy(src, dst)


def _link_or_copy(src, dst) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def keep_copy(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Make ``dst`` a copy of file ``src`` (a hard link where possible) atomically; ``src`` stays in place."""
    src, dst = Path(src), Path(dst)
    with atomic_path(dst) as tmp:
        _link_or_copy(src, tmp)
    return dst


def _nearest_existing(p: Path) -> Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def min_free_mb() -> float:
    """The free space an output needs before a long job starts (``TILEGEN_MIN_FREE_MB``, default 64 MB)."""
    try:
        return float(os.environ.get("TILEGEN_MIN_FREE_MB", "64"))
    except ValueError:
        return 64.0


def check_output_dir(path: str | os.PathLike, what: str = "--out", marker=None, kind: str = "output",
                     free_mb: float | None = None) -> Path:
    """Check, before any long work, that ``path`` can become an output folder; returns it as a Path.

    Refused with :class:`~tilegen_mi.errors.OutputError` (one line naming ``what`` and the fix): a file or a
    broken link in the way (also as a parent), a non-empty folder without any of the ``marker`` files (a
    folder holding something else than a previous output of this kind; ``marker=None`` skips this check), a
    place that cannot be written (read-only file system, permissions), or less than ``free_mb`` MB free
    (default :func:`min_free_mb`). Nothing is created (a probe file is written and removed at once).
    """
    p = Path(path)
    label = f"{what} {p}"
    if p.is_symlink() and not p.exists():
        raise OutputError(f"{label}: a broken link is in the way; remove it or choose another {what}")
    if p.exists() and not p.is_dir():
        raise OutputError(f"{label}: a file is in the way (the output is a folder); remove it or choose "
                          f"another {what}")
    if marker is not None and p.is_dir():
        markers = (marker,) if isinstance(marker, str) else tuple(marker)
        visible = [e for e in p.iterdir() if not e.name.startswith(".")]
        if visible and not any((p / m).exists() for m in markers):
            raise OutputError(f"{label}: a non-empty folder that is not a previous {kind} (no {markers[0]}); "
                              f"choose a new or empty folder for {what}")
    _check_writable(_nearest_existing(p), label, what, free_mb)
    return p


def check_output_file(path: str | os.PathLike, what: str = "--out", free_mb: float | None = None) -> Path:
    """Like :func:`check_output_dir` for an output file: not a folder, its folder writable with free space."""
    p = Path(path)
    label = f"{what} {p}"
    if p.is_dir():
        raise OutputError(f"{label}: is a folder, expected a file name; choose a file name for {what}")
    _check_writable(_nearest_existing(p.parent if str(p.parent) else Path(".")), label, what, free_mb)
    return p


def _check_writable(base: Path, label: str, what: str, free_mb: float | None) -> None:
    if not base.is_dir():
        raise OutputError(f"{label}: {base} is a file, not a folder; choose another {what}")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".tilegen-probe.{os.getpid()}-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{label}: cannot write in {base} ({e.strerror or e}); choose a writable folder for "
                          f"{what}") from None
    need = min_free_mb() if free_mb is None else free_mb
    try:
        free = shutil.disk_usage(base).free / 2 ** 20
    except OSError:
        return
    if free < need:
        raise OutputError(f"{label}: only {free:.0f} MB free on {base} (at least {need:.0f} MB needed); free "
                          f"space or choose another {what}")


def check_positive(*pairs) -> None:
    """``check_positive(("--res", 0), ...)``: each value that is not None must be a number > 0 (not NaN);
    :class:`~tilegen_mi.errors.InputError` naming the option otherwise."""
    for flag, v in pairs:
        if v is not None and not (isinstance(v, (int, float)) and v > 0 and v != float("inf")):
            raise InputError(f"{flag} must be a positive number, got {v!r}; pass a value > 0 or leave {flag} out "
                             f"for the default")


def check_finite(*pairs) -> None:
    """``check_finite(("--truncation", x), ...)``: each value that is not None must be a finite number."""
    import math

    for flag, v in pairs:
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise InputError(f"{flag} must be a finite number, got {v!r}; pass a number or leave {flag} out for "
                             f"the default")


def check_threads(n, what: str = "--threads") -> int | None:
    """``None`` passes; else an int >= 1 (:class:`~tilegen_mi.errors.InputError` otherwise)."""
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"{what} must be a positive integer, got {n!r}; use e.g. {what} 2")
    return n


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
