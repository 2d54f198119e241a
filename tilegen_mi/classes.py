"""The material classes: one table of every per-class fact, read from here and nowhere else.

Each :class:`MaterialClass` says whether the class is pattern-conditioned, which map channels it has
(albedo RGB, height, roughness, plus metallic for metals), its normal intensity at the 512² reference
resolution, how a capture initialises its latent, and the ranges of the training augmentations.

>>> from tilegen_mi.classes import get_class
>>> get_class("metal").channels
6
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from .errors import TilegenError

__all__ = ["MaterialClass", "CLASS_TABLE", "CLASSES", "CONDITIONAL_CLASSES", "get_class",
           "num_channels", "height_scale_for", "UnknownClassError"]


class UnknownClassError(TilegenError, ValueError):
    """A material class name that is not in :data:`CLASS_TABLE`."""


@dataclass(frozen=True)
class MaterialClass:
    """Facts about one material class.

    Attributes:
        name: class name (``"tile"``, ``"leather"``, ``"stone"``, ``"metal"``).
        conditional: pattern-conditioned generator (a structure pattern fixes the layout).
        metallic: the class has a metallic map (6 channels instead of 5).
        height_scale_512: per-pixel normal intensity at 512² pixels per tile; at ``res`` pixels the intensity
            is ``height_scale_512 * res / 512`` (the same relief over fewer pixels is steeper per pixel).
        capture_init: latent initialisation of a capture (``"mean"``, ``"random"``, ``"embed"``, ``"best"`` or
            ``"race"``): the reference projector's, except tile's ``"best"`` (docs/capture.md, "Starting from
            the best of several latents") and metal's ``"race"`` (docs/capture.md, "A race of two starts").
        capture_region_weight: weight of a one-photo capture's region term when a pattern is given (0 = off;
            tile 0.1, measured on the real brick photos in docs/capture.md).
        height_init_ratio: initial capture normal intensity relative to the generator's training intensity.
        embed_target: flat neutral material fitted by ``capture_init="embed"``: albedo, roughness and
            metallic (``None`` for dielectrics).
        augment: ranges of the training augmentations: ``hue`` (max hue shift, turns), ``power``
            (albedo gamma range) and ``rotate`` (random 90° rotations / flips).
        feature_scale_128: the procedural feature scale that gives 128² training data the feature sizes (in
            pixels) of real flash photos resized to the capture resolution 256² (measured by
            ``scripts/feature_scale.py``; at training resolution R the scale is ``feature_scale_128 * R / 128``).
    """

    name: str
    conditional: bool
    metallic: bool
    height_scale_512: float
    capture_init: str
    height_init_ratio: float
    capture_region_weight: float = 0.0
    embed_target: dict = field(default_factory=dict)
    augment: dict = field(default_factory=dict)
    feature_scale_128: float = 1.0

    @property
    def channels(self) -> int:
        """Number of map channels: albedo (3), height, roughness, plus metallic for metals."""
        return 6 if self.metallic else 5

    @property
    def map_names(self) -> tuple:
        """Names of the single-channel maps after albedo."""
        return ("height", "roughness", "metallic") if self.metallic else ("height", "roughness")

    def feature_scale_at(self, res: int) -> float:
        """Procedural feature scale of training data at ``res`` pixels (capture-scale features)."""
        return max(0.25, self.feature_scale_128 * float(res) / 128.0)

    def height_scale_at(self, res: int) -> float:
        """Per-pixel normal intensity at ``res`` pixels per tile."""
        return self.height_scale_512 * float(res) / 512.0


CLASS_TABLE: dict = {
    "tile": MaterialClass(
        "tile", conditional=True, metallic=False, height_scale_512=10.0, capture_init="best",
        height_init_ratio=2.0, capture_region_weight=0.1, embed_target={"albedo": 0.5, "roughness": 0.5, "metallic": None},
        augment={"hue": 0.05, "power": (0.9, 1.1), "rotate": False}, feature_scale_128=3.0),
    "leather": MaterialClass(
        "leather", conditional=True, metallic=False, height_scale_512=5.0, capture_init="random",
        height_init_ratio=1.0, embed_target={"albedo": 0.5, "roughness": 0.5, "metallic": None},
        augment={"hue": 0.1, "power": (0.8, 1.2), "rotate": True}, feature_scale_128=2.0),
    "stone": MaterialClass(
        "stone", conditional=False, metallic=False, height_scale_512=10.0, capture_init="embed",
        height_init_ratio=1.0, embed_target={"albedo": 0.5, "roughness": 0.5, "metallic": None},
        augment={"hue": 0.1, "power": (0.8, 1.2), "rotate": True}, feature_scale_128=1.5),
    "metal": MaterialClass(
        "metal", conditional=False, metallic=True, height_scale_512=5.0, capture_init="race",
        height_init_ratio=1.0, embed_target={"albedo": 0.5, "roughness": 0.3, "metallic": 0.9},
        augment={"hue": 0.1, "power": (0.9, 1.1), "rotate": True}, feature_scale_128=1.5),
}

#: Class names in a fixed order (the order is part of the procedural seeding).
CLASSES = tuple(CLASS_TABLE)
#: Pattern-conditioned classes.
CONDITIONAL_CLASSES = tuple(c for c, m in CLASS_TABLE.items() if m.conditional)


def get_class(name: Optional[str]) -> MaterialClass:
    """The :class:`MaterialClass` called ``name``; :class:`UnknownClassError` names the valid ones."""
    try:
        return CLASS_TABLE[name]
    except (KeyError, TypeError):
        raise UnknownClassError(f"unknown material class {name!r}; expected one of {', '.join(CLASSES)}") from None


def num_channels(name: str) -> int:
    """Number of map channels of a class: 6 for metal (albedo3, height, roughness, metallic), else 5."""
    return get_class(name).channels


def height_scale_for(name: str, res: int) -> float:
    """Per-pixel normal intensity of class ``name`` at ``res`` pixels per tile (``I_512 * res / 512``)."""
    return get_class(name).height_scale_at(res)
