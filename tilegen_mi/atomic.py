"""Atomic writes: a file or folder replaces its previous version only once it is complete.

:func:`atomic_path` yields a temporary sibling and swaps it in (folders under a per-folder lock, with the
user's own files kept); temp siblings a killed writer left are removed by the next write beside them
(:func:`clean_stale`). :func:`keep_copy` makes an atomic copy. Write errors (full disk, read-only file system,
permissions) become :class:`~tilegen_mi.errors.OutputError`.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator

from .errors import OutputError, TilegenError

__all__ = ["atomic_path", "clean_stale", "keep_copy", "STALE_SECONDS"]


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
