"""tilegen_mi: tileable, controllable SVBRDF generation and flash-photo capture with Mitsuba 3 in the loop."""
__version__ = "0.1.0"

from .maps import Material, height_to_normal  # noqa: E402  (torch only; Mitsuba is loaded lazily)

__all__ = ["Material", "height_to_normal", "__version__"]
