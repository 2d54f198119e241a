"""Material maps: the typed container, colour spaces, resampling, and I/O (material folders, image files).

Modules: :mod:`.material` (:class:`Material`), :mod:`.color`, :mod:`.resample`, :mod:`.io` (material
folders), :mod:`.images` (loading and saving single images), :mod:`.png` / :mod:`.exr` (codecs) and
:mod:`.files` (input file checks). The I/O names are loaded on first use.
"""
from .color import linear_to_srgb, srgb_to_linear, tonemap
from .material import Material, height_to_normal
from .resample import center_crop, resize

_LAZY = {
    "save_material": "io", "save_materials": "io", "load_material": "io", "read_material_info": "io",
    "is_material_dir": "io",
    "load_image": "images", "load_photo": "images", "load_pattern": "images", "save_image": "images",
    "decode_image": "images", "list_images": "images",
    "read_exr": "exr", "write_exr": "exr", "is_exr": "exr",
    "encode_png": "png",
}

__all__ = ["Material", "height_to_normal", "srgb_to_linear", "linear_to_srgb", "tonemap", "resize",
           "center_crop", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'tilegen_mi.maps' has no attribute {name!r}")
