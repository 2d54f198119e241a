"""Checks made before any long work: an output folder that can really be written (:func:`check_out_dir`) and
the export formats asked for (:func:`check_export_formats`), so that a capture or a generation never fails only
after it has done its work. Scenes are checked by :func:`tilegen_mi.render.scenes.check_scene`."""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputError, OutputError

__all__ = ["check_out_dir", "check_export_formats", "MIN_FREE_BYTES"]

#: free space an output folder must have before a long job starts (a capture folder is a few MB)
MIN_FREE_BYTES = 64 << 20


def check_out_dir(path: str | os.PathLike, option: str = "--out", min_free: int = MIN_FREE_BYTES) -> Path:
    """Check that ``path`` can become (or be replaced by) an output folder, without creating it.

    The path must not be a file (or a link to one); its nearest existing ancestor must be a folder in which a
    file can actually be created (tested with a temporary file, which also covers read-only mounts) and
    that has at least ``min_free`` bytes free.

    Returns:
        The absolute path.

    Raises:
        OutputError: naming the option, the path and the fix.
    """
    p = Path(os.path.abspath(os.path.expanduser(str(path))))
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {p}: a file is in the way (an output folder is needed); choose another "
                          f"{option} or remove the file")
    anc = p if p.is_dir() else p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{option} {p}: {anc} is a file, so the folder cannot be created; choose another "
                          f"{option}")
    # the folder is written next to itself and moved into place, so its parent must be writable too
    probe = p.parent if anc == p else anc
    try:
        with tempfile.NamedTemporaryFile(dir=probe, prefix=".tilegen-probe-"):
            pass
    except OSError as e:
        raise OutputError(f"{option} {p}: cannot write in {probe} ({e.strerror or e}); choose another {option} or "
                          f"make {probe} writable") from None
    free = shutil.disk_usage(probe).free
    if free < min_free:
        raise OutputError(f"{option} {p}: only {free / 2**20:.1f} MB free on {probe} (need {min_free / 2**20:.0f} "
                          f"MB); free some space or choose another {option}")
    return p


def check_export_formats(spec) -> list[str]:
    """``--export`` value -> list of formats (``gltf|mtlx|usd|mitsuba|all`` or a comma list); [] for None."""
    if not spec:
        return []
    from .export.common import check_formats

    try:
        fmts = list(check_formats(spec))
    except InputError as e:
        raise InputError(f"--export {spec}: {e}") from None
    import importlib.util

    for fmt in fmts:  # the optional packages, checked now rather than after the work
        module, package = _EXPORT_NEEDS.get(fmt, (None, None))
        if module and importlib.util.find_spec(module) is None:
            raise InputError(f"--export {fmt} needs the Python package {package!r}: pip install {package} (or "
                             f"pip install 'tilegen_mi[export]'), or choose another format")
    return fmts


_EXPORT_NEEDS = {"gltf": ("pygltflib", "pygltflib"), "mtlx": ("MaterialX", "materialx"), "usd": ("pxr", "usd-core")}


#: Capture memory model (measured on this project's CPU runs): a fixed part for torch, Dr.Jit and the
#: models, plus bytes per material pixel for the generator activations kept for backward, the renderer's
#: wavefront state and the loss pyramids.
CAPTURE_BASE_BYTES = 400 * 2 ** 20
CAPTURE_BYTES_PER_PIXEL = 2048


def capture_memory_bytes(size: int, scale: int = 1) -> int:
    """Estimated peak memory of a capture at ``size`` pixels with a material ``scale`` times larger."""
    return int(CAPTURE_BASE_BYTES + CAPTURE_BYTES_PER_PIXEL * (int(size) * int(scale)) ** 2)


def check_capture_memory(size: int, scale: int = 1, available: int | None = None) -> None:
    """Refuse a capture whose estimated peak memory exceeds the memory available, naming the largest size
    that fits (:class:`~tilegen_mi.errors.InputError`)."""
    from .nets.tiled import available_memory_bytes

    avail = int(available if available is not None else available_memory_bytes())
    need = capture_memory_bytes(size, scale)
    if need <= avail:
        return
    fit = int(((avail - CAPTURE_BASE_BYTES) / CAPTURE_BYTES_PER_PIXEL) ** 0.5 / max(1, scale)) // 64 * 64
    raise InputError(f"--size {size}{f' x {scale}' if scale > 1 else ''} needs about {need / 2 ** 30:.1f} GiB, "
                     f"{avail / 2 ** 30:.1f} GiB are available: use --size {max(fit, 64)} or less (the optimisation "
                     f"runs at the photo's size), then `tilegen edit CAPTURE --size N` or a larger --pattern for a "
                     f"larger material")
