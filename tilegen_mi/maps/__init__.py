"""Material maps: the typed container, colour spaces, and I/O (material folders, photos)."""
from .color import linear_to_srgb, srgb_to_linear, tonemap
from .material import CLASSES, CONDITIONAL_CLASSES, Material, height_to_normal

_IO = ("save_material", "save_materials", "load_material", "load_image", "load_photo", "load_pattern", "save_image")

__all__ = ["Material", "height_to_normal", "CLASSES", "CONDITIONAL_CLASSES",
           "srgb_to_linear", "linear_to_srgb", "tonemap", *_IO]


def __getattr__(name):
    if name in _IO:
        from . import io

        return getattr(io, name)
    raise AttributeError(f"module 'tilegen_mi.maps' has no attribute {name!r}")
