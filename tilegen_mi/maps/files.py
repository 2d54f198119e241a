"""Input file checks shared by the image codecs: a missing path (with similar names), a folder or an empty
file where an image is expected, and the one-line error for a bad file."""
from __future__ import annotations

import difflib
import os
from pathlib import Path

from ..errors import InputError, InputFileNotFound

__all__ = ["not_found", "bad_file", "check_file"]


def not_found(path: Path) -> InputFileNotFound:
    """The error for a missing file: names the path, similar names next to it and the working directory."""
    hint = ""
    parent = path.parent if str(path.parent) else Path(".")
    if parent.is_dir():
        near = difflib.get_close_matches(path.name, [p.name for p in parent.iterdir()], n=3, cutoff=0.6)
        if near:
            hint = f" Did you mean: {', '.join(near)}?"
    elif not parent.exists():
        hint = f" (the folder {parent} does not exist either)"
    return InputFileNotFound(f"{path}: no such file.{hint} Check the path (relative paths start at "
                             f"{os.getcwd()}).")


def bad_file(path, problem: str, fix: str = "re-export or re-download the file") -> InputError:
    """``InputError("PATH: PROBLEM; FIX.")``."""
    return InputError(f"{path}: {problem}; {fix}.")


def check_file(path: Path) -> None:
    """Raise unless ``path`` is an existing, non-empty file."""
    if not path.exists():
        raise not_found(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not an image file; pass the path of a file inside it.")
    if path.stat().st_size == 0:
        raise bad_file(path, "the file is empty (0 bytes), probably an interrupted write or download")
