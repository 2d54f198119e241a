"""Procedural, exactly tileable SVBRDF training data for tile, leather, stone and metal, with paired patterns.

Public API:

* :func:`sample_material` (cls, seed, res) -> (Material, pattern or None)
* :func:`sample_batch` (cls, seeds | generator, batch, res) -> (maps (B,C,H,W), pattern (B,1,H,W) or None)
* :class:`ProceduralDataset`, :class:`FolderDataset` (torch datasets of {'maps', 'pattern'} dicts)
* :func:`augment` (the paper's per-class augmentations)

The class generators live in :mod:`tilegen_mi.data.materials` (one module per class); per-class facts
(channels, height scale, augmentation ranges) in :mod:`tilegen_mi.classes`.
"""
from .augment import augment
from .dataset import FolderDataset, ProceduralDataset, item_seed
from .sampling import sample_batch, sample_material

__all__ = ["sample_material", "sample_batch", "ProceduralDataset", "FolderDataset", "augment", "item_seed"]
