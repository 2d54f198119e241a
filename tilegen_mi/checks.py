"""Checks of option values given on the command line: seed lists, positive and finite numbers, thread counts.
Each raises :class:`~tilegen_mi.errors.InputError` with one line naming the option and the fix."""
from __future__ import annotations

from typing import Iterable

from .errors import InputError

__all__ = ["SEEDS_HINT", "parse_seeds", "check_positive", "check_finite", "check_threads"]

SEEDS_HINT = "use e.g. '0-7' or '1,4,10-12'"


def parse_seeds(spec: str | int | Iterable[int], max_count: int = 100_000) -> list[int]:
    """``"0-7"`` -> [0..7]; ``"1,4,10-12"`` -> [1, 4, 10, 11, 12]; ints and lists pass through. More than
    ``max_count`` seeds are refused before any list is built."""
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
                if len(out) + b - a + 1 > max_count:
                    raise InputError(f"seed range {part!r} holds {b - a + 1} seeds, more than {max_count} in one "
                                     f"run; use several runs (e.g. --seeds 0-{max_count - 1})")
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
