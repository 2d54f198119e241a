"""Progress bars for long work (tqdm on stderr)."""
from __future__ import annotations

import os
import sys

__all__ = ["progress"]


def progress(iterable=None, total=None, desc: str | None = None, disable: bool | None = None, **kw):
    """A tqdm progress bar on stderr (quiet when stderr is not a terminal unless TILEGEN_PROGRESS=1)."""
    from tqdm.auto import tqdm

    if disable is None:
        disable = not (sys.stderr.isatty() or os.environ.get("TILEGEN_PROGRESS") == "1")
    return tqdm(iterable, total=total, desc=desc, disable=disable, dynamic_ncols=True, **kw)
