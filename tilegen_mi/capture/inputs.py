"""The inputs of a capture: files to tensors (:func:`load_inputs`) and the checks every capture makes on
its photo and pattern tensors (:func:`check_inputs`), with the one pattern-size rule (:func:`pattern_multiple`).
"""
from __future__ import annotations

from typing import Any, Callable, Optional

import torch

from ..classes import CLASSES, CONDITIONAL_CLASSES
from ..errors import InputError
from ..maps import load_pattern, load_photo
from ..maps.resample import center_crop, resize
from ..shapes import check_shape

__all__ = ["pattern_multiple", "check_inputs", "load_inputs"]


def pattern_multiple(pattern_hw: tuple[int, int], side: int, scale: Optional[int] = None,
                     name: str = "pattern") -> int:
    """How many photo sides a pattern spans: the material is ``k`` times larger than the photo.

    The pattern must be square (its aspect cannot match the square capture otherwise), at least as large as
    the photo and an integer multiple ``k`` of the photo's side; ``scale``, when given, must equal ``k``.

    Args:
        pattern_hw: (height, width) of the pattern.
        side: the photo's side in the same pixels.
        scale: the requested material scale (``--scale``) or None.
        name: what to call the pattern in messages (its file name).

    Raises:
        InputError: naming the pattern, the sizes and what to use instead.
    """
    ph, pw = (int(v) for v in pattern_hw)
    if ph != pw:
        raise InputError(f"{name}: pattern is {pw}x{ph} but the capture is square (photo {side}x{side}); give a "
                         f"square pattern of the photo's extent")
    k = pw / side
    if k < 1 - 1e-6:
        raise InputError(f"{name}: pattern is {pw}x{ph}, smaller than the photo ({side}x{side}); resize it to "
                         f"{side}x{side} (same extent as the photo) or to a multiple for a larger material")
    if abs(k - round(k)) > 1e-6:
        raise InputError(f"{name}: pattern side {pw} is not an integer multiple of the photo side {side}; use "
                         f"{side} (same extent) or {side * max(2, round(k))} ({max(2, round(k))}x larger material)")
    k = int(round(k))
    if scale not in (None, k):
        raise InputError(f"scale {scale} (--scale) disagrees with the pattern, which is {k}x the photo "
                         f"({pw} px for a {side} px photo)")
    return k


def check_inputs(photo: torch.Tensor, cls: str, pattern: Optional[torch.Tensor], method: str, size: int,
                 scale: Optional[int] = None) -> tuple[torch.Tensor, Optional[torch.Tensor], int, list[str]]:
    """Check the tensors of a capture and bring them to the capture resolution.

    Args:
        photo: (1, 3, H, W) display-encoded, square, finite.
        cls: material class.
        pattern: (1, 1, M, M) for a GAN capture of a conditional class, M an integer multiple of ``size``;
            ignored (with a notice) otherwise.
        method, size, scale: the capture's options.

    Returns:
        (target (1, 3, size, size) in [0, 1], pattern or None, material side M, notices).

    Raises:
        InputError: naming the problem and the fix.
    """
    if cls not in CLASSES:
        raise InputError(f"unknown material class {cls!r}; expected one of {CLASSES}")
    check_shape(photo, "1,3,H,W", "photo")
    if photo.shape[-1] != photo.shape[-2]:
        raise InputError(f"photo must be square, got {photo.shape[-1]}x{photo.shape[-2]}; crop it first "
                         f"(tilegen capture centre-crops automatically)")
    if not torch.isfinite(photo).all():
        raise InputError("photo contains NaN or Inf")
    n = int(size)
    target = resize(photo.detach().float().clamp(0, 1), n, "bilinear").clamp(0, 1)
    events: list[str] = []
    if method == "gan" and cls in CONDITIONAL_CLASSES:
        if pattern is None:
            raise InputError(f"class {cls!r} is conditional: the GAN capture needs a pattern "
                             f"(--pattern FILE: 1 = brick face, 0 = grout for tile; a crease map for leather)")
        check_shape(pattern, "1,1,M,M", "pattern")
        m = n * pattern_multiple(pattern.shape[-2:], n, scale)
        return target, pattern.detach().float().clamp(0, 1), m, events
    if pattern is not None:
        events.append(f"pattern ignored: {'the pixel method' if method == 'pixel' else cls} takes no pattern")
    return target, None, n * int(scale or 1), events


def load_inputs(photo_path, cls: str, pattern_path=None, size: int = 256, method: str = "gan",
                scale: Optional[int] = None, notice: Callable[[str], Any] = print) -> tuple:
    """Read and check the photo (and pattern) of a capture.

    The photo is decoded with :func:`tilegen_mi.maps.load_photo` (PNG/JPEG as stored, EXR tone-mapped); a
    non-square photo is centre-cropped with a notice and resized to ``size`` by area averaging. The pattern
    (:func:`tilegen_mi.maps.load_pattern`) must pass :func:`pattern_multiple` against the (cropped) photo; a
    pattern k times the photo's side gives a k times larger material (side ``k * size``). It is checked
    against the class conventions (:func:`tilegen_mi.data.patterns.validate_pattern`).

    Returns:
        (photo (1, 3, size, size) display [0, 1], pattern (1, 1, M, M) or None, info dict).

    Raises:
        InputFileNotFound, InputError: naming the file and the fix.
    """
    info: dict = {"photo": str(photo_path)}
    img = load_photo(photo_path, crop="none")
    h, w = img.shape[-2:]
    info["photo_size"] = [int(w), int(h)]
    if h != w:
        s = min(h, w)
        notice(f"notice: {photo_path} is {w}x{h}, not square; using the centred {s}x{s} crop")
        img = center_crop(img)
        info["cropped"] = True
    side = img.shape[-1]
    if side < size:
        notice(f"notice: {photo_path} is only {side}x{side}: upscaled to the capture size {size}x{size}, fine detail "
               f"is made up; use a photo of at least {size}x{size} pixels (or a smaller --size)")
    photo = resize(img, size, "area").clamp(0, 1)
    conditional = cls in CONDITIONAL_CLASSES and method == "gan"
    pattern = None
    if pattern_path is not None and not conditional:
        notice(f"notice: --pattern is ignored ({'pixel method' if method == 'pixel' else cls + ' is unconditional'})")
    if conditional:
        if pattern_path is None:
            raise InputError(f"class {cls!r} is conditional: pass --pattern FILE (tile: 1 = brick face, 0 = "
                             f"grout; leather: crease map), of the photo's extent or an integer multiple of it")
        pat = load_pattern(pattern_path, crop="none")
        info["pattern"] = str(pattern_path)
        info["pattern_size"] = [int(pat.shape[-1]), int(pat.shape[-2])]
        k = pattern_multiple(pat.shape[-2:], side, scale, str(pattern_path))
        from ..data.patterns import prepare_pattern

        pat = prepare_pattern(cls, pat, str(pattern_path), notice)
        pattern = resize(pat, size * k, "area").clamp(0, 1)
        info["material_scale"] = k
    return photo, pattern, info
