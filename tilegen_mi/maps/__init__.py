"""Material maps: the typed container, colour spaces, and I/O (material folders, photos)."""
from .color import linear_to_srgb, srgb_to_linear, tonemap
from .material import CLASSES, CONDITIONAL_CLASSES, Material, height_to_normal

__all__ = ["Material", "height_to_normal", "CLASSES", "CONDITIONAL_CLASSES",
           "srgb_to_linear", "linear_to_srgb", "tonemap"]
