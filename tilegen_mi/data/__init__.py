"""Procedural, exactly tileable SVBRDF training data for tile, leather, stone and metal, with paired patterns.

Public API:

* :func:`sample_material` (cls, seed, res) -> (Material, pattern or None)
* :func:`sample_batch` (cls, seeds | generator, batch, res) -> (maps (B,C,H,W), pattern (B,1,H,W) or None)
* :class:`ProceduralDataset`, :class:`FolderDataset` (torch datasets of {'maps', 'pattern'} dicts)
* :func:`augment` (the paper's per-class augmentations), :data:`HEIGHT_SCALE_512`, :func:`height_scale_for`
"""
from .augment import AUG_CONFIG, augment
from .dataset import FolderDataset, ProceduralDataset, item_seed
from .procedural import HEIGHT_SCALE_512, height_scale_for
from .sampling import num_channels, sample_batch, sample_material

__all__ = ["sample_material", "sample_batch", "ProceduralDataset", "FolderDataset", "augment", "AUG_CONFIG",
           "HEIGHT_SCALE_512", "height_scale_for", "num_channels", "item_seed"]
