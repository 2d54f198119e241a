"""Resampling of images and maps: the one resize helper of the project, and the centre crop."""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["RESAMPLE", "parse_size", "resize", "center_crop"]

#: Resampling filters accepted by :func:`resize`.
RESAMPLE = ("area", "bicubic", "bilinear", "nearest")


def parse_size(size) -> tuple[int, int] | None:
    if size is None:
        return None
    if isinstance(size, int):
        hw = (size, size)
    else:
        hw = tuple(int(s) for s in size)
        if len(hw) != 2:
            raise ValueError(f"size must be an int or (height, width), got {size!r}")
    if min(hw) < 1:
        raise ValueError(f"size must be positive, got {size!r}")
    return hw


def resize(img: torch.Tensor, size, resample: str = "area") -> torch.Tensor:
    """Resize (B, C, H, W) to ``size`` (int or (H, W)) with an antialiased filter.

    ``'area'`` (default) averages boxes when shrinking (exact for integer factors) and uses bicubic when
    enlarging; ``'bicubic'``/``'bilinear'`` are antialiased when shrinking; ``'nearest'`` keeps codes
    (for masks). Bicubic results are clamped back into the input's range.
    """
    hw = parse_size(size)
    if hw is None or tuple(img.shape[-2:]) == hw:
        return img
    if resample not in RESAMPLE:
        raise ValueError(f"resample must be one of {RESAMPLE}, got {resample!r}")
    shrink = hw[0] <= img.shape[-2] and hw[1] <= img.shape[-1]
    if resample == "nearest":
        return F.interpolate(img, size=hw, mode="nearest-exact")
    if resample == "area" and shrink:
        return F.interpolate(img, size=hw, mode="area")
    mode = "bicubic" if resample in ("area", "bicubic") else "bilinear"
    out = F.interpolate(img, size=hw, mode=mode, align_corners=False, antialias=shrink)
    return out.clamp(float(img.min()), float(img.max())) if mode == "bicubic" else out


def center_crop(img: torch.Tensor) -> torch.Tensor:
    """Largest centred square of (B, C, H, W)."""
    h, w = img.shape[-2:]
    s = min(h, w)
    y, x = (h - s) // 2, (w - s) // 2
    return img[..., y:y + s, x:x + s]
