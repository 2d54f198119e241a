"""The error contract: every failure a user can cause or fix is a :class:`TilegenError`.

The command line prints such an error as one line (``tilegen CMD: error: MESSAGE``, the message naming the
file or option and the fix) and exits with status 2; anything else is a bug and keeps its traceback.
Subclasses also derive from the matching built-in exception (``ValueError``, ``FileNotFoundError``, ...),
so library callers that catch those keep working.

Reasonable input that a command changes (a size rounded to one the model draws, ...) is accepted with a
one-line :func:`notice` on stderr instead.
"""
from __future__ import annotations

import sys

__all__ = ["notice", "TilegenError", "InputError", "InputFileNotFound", "OutputError", "SceneError",
           "CaptureDiverged", "TrainingDiverged"]


def notice(message: str) -> None:
    """Print one line on stderr: what a command changed in its input and why."""
    print(message, file=sys.stderr)


class TilegenError(Exception):
    """Base of every user-facing failure: the message says what is wrong and how to fix it."""

    exit_code = 2


class InputError(TilegenError, ValueError):
    """A bad option value or a bad input file (corrupt, wrong shape, out of range)."""


class InputFileNotFound(TilegenError, FileNotFoundError):
    """An input file or folder that does not exist."""


class OutputError(TilegenError, OSError):
    """An output path that cannot be written (read-only, a file in the way, no space)."""


class SceneError(TilegenError, ValueError):
    """A Mitsuba scene that cannot be used (missing parameters, bad XML, unknown include)."""


class CaptureDiverged(TilegenError, FloatingPointError):
    """The capture optimisation kept producing NaN/Inf after repeated roll-backs."""


class TrainingDiverged(TilegenError, FloatingPointError):
    """Training produced a non-finite loss or state; the last good checkpoint is kept."""
