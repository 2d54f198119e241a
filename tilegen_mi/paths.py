"""Where the package's own files are: the checkout root, the shipped Mitsuba scenes and the shipped weights."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["repo_root", "scenes_dir", "weights_dir"]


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
