"""OpenEXR files through the ``OpenEXR`` package: every channel as float32, NaN/Inf refused; atomic writes."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import OutputError
from .files import bad_file, check_file

__all__ = ["EXR_MAGIC", "read_exr", "write_exr", "image_channels", "is_exr"]

EXR_MAGIC = b"\x76\x2f\x31\x01"



@contextlib.contextmanager
def _quiet_stderr():
    """Collect what native code writes to file descriptor 2 (the text is in the yielded dict's ``"text"``)."""
    said: dict = {}
    try:
        fd = os.dup(2)
    except OSError:  # no stderr to redirect
        yield said
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(fd, 2)
            os.close(fd)
            tmp.seek(0)
            said["text"] = tmp.read().decode(errors="replace")

def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """All channels of a single-part EXR as separate (H, W) float32 arrays, plus the header.

    Raises:
        InputFileNotFound: missing file.
        InputError: not a readable EXR, or any channel holds NaN/Inf.
    """
    import OpenEXR

    path = Path(path)
    check_file(path)
    try:
        with _quiet_stderr() as said:  # OpenEXR's C++ core prints its own lines for a damaged file
            with OpenEXR.File(str(path), separate_channels=True) as f:
                header = dict(f.header())
                chans = {k: np.asarray(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as e:  # OpenEXR raises RuntimeError for unreadable/truncated files
        detail = " ".join((str(e) + " " + said.get("text", "")).split())[:300]
        raise bad_file(path, f"cannot read it as OpenEXR ({detail})") from None
    bad = [k for k, v in chans.items() if not np.isfinite(v).all()]
    if bad:
        n = sum(int((~np.isfinite(chans[k])).sum()) for k in bad)
        raise bad_file(path, f"{n} NaN/Inf values in channel(s) {', '.join(sorted(bad))}",
                   "replace them (e.g. with 0) in the file before using it")
    return chans, header


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], header: dict | None = None,
              half: bool = False) -> Path:
    """Write (H, W) float arrays as one EXR (ZIP compression, float32 or half), atomically.

    Channel names are used as given (``"R"``, ``"albedo.R"``, ``"height"``...). ``header`` adds string
    attributes. This uses the OpenEXR package (synchronous), never Mitsuba's asynchronous Bitmap writer.
    """
    import OpenEXR

    path = Path(path)
    dt = np.float16 if half else np.float32
    chans = {k: np.ascontiguousarray(v, dtype=dt) for k, v in channels.items()}
    shapes = {v.shape for v in chans.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"write_exr: channels must be equal (H, W) arrays, got { {k: v.shape for k, v in chans.items()} }")
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header or {})
    with atomic_path(path) as tmp:
        try:
            with OpenEXR.File(hdr, chans) as f:
                f.write(str(tmp))
        except RuntimeError as e:  # OpenEXR reports a full disk or a failed write as a C++ exception
            raise OutputError(f"{path}: cannot write the EXR ({' '.join(str(e).split())}); free space or choose "
                              f"another output path") from None
    return path


def image_channels(path, chans: dict[str, np.ndarray]) -> np.ndarray:
    """(H, W, C) from EXR channels: RGB(A) or Y (or the only channel)."""
    names = set(chans)
    if {"R", "G", "B"} <= names:
        arr = np.stack([chans["R"], chans["G"], chans["B"]] + ([chans["A"]] if "A" in names else []), -1)
    elif "Y" in names:
        arr = np.stack([chans["Y"]] + ([chans["A"]] if "A" in names else []), -1)
    elif len(names) == 1:
        arr = next(iter(chans.values()))[..., None]
    else:
        raise bad_file(path, f"EXR has channels {sorted(names)} but no R,G,B or Y",
                   "use load_material() for a material's maps.exr, or save the image with R,G,B channels")
    return arr



def is_exr(path: str | os.PathLike) -> bool:
    """True when the file starts with the OpenEXR magic number (whatever its name)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == EXR_MAGIC
    except OSError:
        return False
