"""The in-memory training set (:class:`MapBank`) and how it is built (:func:`build_bank`).

``--procedural`` samples it once from :class:`tilegen_mi.data.ProceduralDataset`, ``--data DIR`` reads a
``tilegen dataset`` folder via :class:`tilegen_mi.data.FolderDataset`. The bank is cached in the run folder
as ``data_cache.safetensors`` (tensors ``maps`` and, for conditional classes, ``patterns``, float16 in
[0, 1]; metadata ``height_scale`` and ``count``). Each drawn item gets a random joint circular roll.
"""
from __future__ import annotations

import torch

from ..classes import get_class
from ..errors import InputError
from .options import TrainingOptions

__all__ = ["MapBank", "build_bank"]


class MapBank:
    """In-memory training items: maps (N, C, R, R) and patterns (N, 1, R, R) or None, float16 in [0, 1]."""

    def __init__(self, maps, patterns=None, height_scale: float | None = None):
        self.maps = maps.to(torch.float16)
        self.patterns = None if patterns is None else patterns.to(torch.float16)
        self.height_scale = height_scale

    def __len__(self):
        return self.maps.shape[0]

    def draw(self, batch: int, gen, roll: bool = True, device="cpu"):
        """A random batch (float32 on ``device``) with one random joint circular roll per item."""
        idx = torch.randint(0, len(self), (batch,), generator=gen)
        maps = self.maps[idx].float()
        pats = None if self.patterns is None else self.patterns[idx].float()
        if roll:
            r = maps.shape[-1]
            sh = torch.randint(0, r, (batch, 2), generator=gen)
            for i in range(batch):
                s = (int(sh[i, 0]), int(sh[i, 1]))
                maps[i] = torch.roll(maps[i], s, dims=(1, 2))
                if pats is not None:
                    pats[i] = torch.roll(pats[i], s, dims=(1, 2))
        return maps.to(device), None if pats is None else pats.to(device)

    def save(self, path):
        from ..nets.checkpoint import save_tensors

        t = {"maps": self.maps}
        if self.patterns is not None:
            t["patterns"] = self.patterns
        save_tensors(path, t, {"height_scale": self.height_scale, "count": len(self)})

    @classmethod
    def load(cls, path):
        from ..nets.checkpoint import load_tensors

        t, meta = load_tensors(path)
        return cls(t["maps"], t.get("patterns"), meta.get("height_scale"))

    @classmethod
    def from_items(cls, items, n: int, desc: str, need_pattern: bool, height_scale=None) -> "MapBank":
        """A bank of the first ``n`` of ``items`` (dicts with ``maps`` and, if ``need_pattern``, ``pattern``)."""
        from ..progress import progress

        maps, pats = [], []
        it = iter(items)
        for _ in progress(range(n), desc=desc):
            d = next(it)
            maps.append(torch.as_tensor(d["maps"]).float())
            if need_pattern:
                if "pattern" not in d:
                    raise InputError(f"{desc}: items have no 'pattern' but the class is conditional; pass a "
                                     f"dataset written for a conditional class")
                pats.append(torch.as_tensor(d["pattern"]).float())
        return cls(torch.stack(maps).clamp(0, 1), torch.stack(pats).clamp(0, 1) if need_pattern else None,
                   height_scale)


def build_bank(opts: TrainingOptions) -> MapBank:
    """Sample (procedural) or read (folder) the training items."""
    cls, res, n = opts.material_class, opts.res, opts.cache_size
    if opts.data:
        from ..data import FolderDataset

        ds = FolderDataset(opts.data)
        if ds.cls != cls:
            raise InputError(f"{opts.data} holds {ds.cls!r} samples, not {cls!r}: train `{ds.cls}` on it or "
                             f"pass a {cls} dataset")
        n = min(n, len(ds))
        items = (ds[i] for i in range(n))
        bank = MapBank.from_items(items, n, f"reading {opts.data}", opts.conditional)
        if bank.maps.shape[-1] != res:
            import torch.nn.functional as F

            bank.maps = F.interpolate(bank.maps.float(), size=(res, res), mode="area").half()
            if bank.patterns is not None:
                bank.patterns = F.interpolate(bank.patterns.float(), size=(res, res), mode="area").half()
        # the intensity is per pixel: resampling the maps from ds.res to res scales it by res / ds.res
        bank.height_scale = ds.height_scale * res / (ds.res or res)
    else:
        from ..data import ProceduralDataset

        fs = 1.0 if opts.feature_scale is None else float(opts.feature_scale)
        ds = ProceduralDataset(cls, res, n, opts.seed, augment=True, feature_scale=fs,
                               feature_scale_jitter=float(opts.feature_scale_jitter))
        bank = MapBank.from_items((ds[i] for i in range(n)), n, f"sampling {cls} data", opts.conditional)
        # features fs times larger in pixels: the relief of a material sampled at res * fs
        bank.height_scale = get_class(cls).height_scale_at(res * fs)
    exp_c = get_class(cls).channels
    if bank.maps.shape[1] != exp_c:
        raise InputError(f"training items have {bank.maps.shape[1]} channels, class {cls} needs {exp_c}: pass a "
                         f"{cls} dataset")
    return bank
