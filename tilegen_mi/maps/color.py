"""Colour-space conversions (torch and numpy alike). Linear is the internal space; sRGB only at I/O."""
from __future__ import annotations


def srgb_to_linear(x):
    """sRGB-encoded values in [0, 1] -> linear. Works on torch tensors and numpy arrays."""
    lib = _lib(x)
    x = lib.clip(x, 0.0, 1.0) if lib.__name__ == "numpy" else x.clamp(0.0, 1.0)
    return lib.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x):
    """Linear values -> sRGB-encoded in [0, 1] (clamped)."""
    lib = _lib(x)
    x = lib.clip(x, 0.0, 1.0) if lib.__name__ == "numpy" else x.clamp(0.0, 1.0)
    return lib.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055)


#: Rec. 709 / sRGB luminance weights of linear RGB.
LUMA = (0.2126, 0.7152, 0.0722)


def luminance(x):
    """Luminance (B, 1, H, W) of linear RGB images (B, 3, H, W), Rec. 709 weights (torch)."""
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"luminance expects (B, 3, H, W) RGB images, got shape {tuple(x.shape)}")
    return (x * x.new_tensor(LUMA).view(1, 3, 1, 1)).sum(1, keepdim=True)


def tonemap(x, gamma: float = 2.2):
    """Linear radiance -> display [0, 1]: clamp then pure gamma (the paper's convention, gamma 2.2)."""
    lib = _lib(x)
    if lib.__name__ == "numpy":
        return lib.clip(x, 1e-6, 1.0) ** (1.0 / gamma)
    return x.clamp(1e-6, 1.0) ** (1.0 / gamma)


def _lib(x):
    import numpy as np

    if isinstance(x, np.ndarray) or isinstance(x, (float, int)):
        return np
    import torch

    return torch
