"""The in-memory training set (:class:`MapBank`) and how it is built (:func:`build_bank`).

``--procedural`` samples it from :class:`tilegen_mi.data.ProceduralDataset` (:func:`procedural_source`),
``--data DIR`` reads a ``tilegen dataset`` folder via :class:`tilegen_mi.data.FolderDataset`. The bank is
cached in the run folder as ``data_cache.safetensors`` (tensors ``maps`` and, for conditional classes,
``patterns``, float16 in [0, 1]; metadata ``height_scale`` and ``count``): the first ``cache_size`` items.
Each drawn item gets a random joint circular roll.

A procedural bank can be refreshed (``--bank-refresh R``: R items per thousand images seen): replacement ``k``
(k = 0, 1, ...) puts item ``cache_size + k`` of the same stream into slot ``k mod cache_size``, so the bank after
``k`` replacements is a function of ``k`` alone (:meth:`MapBank.restore` rebuilds it on resume) and no item is
drawn twice. (With a fixed bank of 2048 items, each is seen ~60 times by 120 kimg; the stone run's discriminator had
begun to tell its bank from fresh items by then: docs/generator.md.)
"""
from __future__ import annotations

import torch

from ..classes import get_class
from ..errors import InputError
from .options import TrainingOptions

__all__ = ["MapBank", "build_bank", "procedural_source"]


class MapBank:
    """In-memory training items: maps (N, C, R, R) and patterns (N, 1, R, R) or None, float16 in [0, 1]."""

    def __init__(self, maps, patterns=None, height_scale: float | None = None, source=None):
        self.maps = maps.to(torch.float16)
        self.patterns = None if patterns is None else patterns.to(torch.float16)
        self.height_scale = height_scale
        #: the item stream a refresh draws from (a ProceduralDataset whose first len(self) items are the bank)
        self.source = source
        #: replacements made so far (see the module docstring)
        self.replaced = 0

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

    def _put(self, k: int) -> None:
        item = self.source[len(self) + k]
        slot = k % len(self)
        self.maps[slot] = torch.as_tensor(item["maps"]).clamp(0, 1).to(torch.float16)
        if self.patterns is not None:
            self.patterns[slot] = torch.as_tensor(item["pattern"]).clamp(0, 1).to(torch.float16)

    def refresh(self, count: int) -> None:
        """Replace the next ``count`` items by fresh ones from :attr:`source`."""
        if count > 0 and self.source is None:
            raise InputError("this training bank has no item source to refresh from: --bank-refresh needs "
                             "--procedural data")
        for _ in range(count):
            self._put(self.replaced)
            self.replaced += 1

    @staticmethod
    def held_items(size: int, replaced: int) -> list[int]:
        """The stream index of the item in each of ``size`` slots after ``replaced`` replacements."""
        return [s if replaced <= s else size + s + size * ((replaced - 1 - s) // size) for s in range(size)]

    def restore(self, replaced: int) -> None:
        """Bring a bank that holds the first ``len(self)`` items to its state after ``replaced`` replacements
        (resampling each slot's latest item: at most ``len(self)`` items)."""
        if replaced <= 0:
            return
        if self.replaced:
            raise ValueError("restore() needs the initial bank")
        if self.source is None:
            raise InputError("the checkpoint's training bank was refreshed from procedural data, this run's "
                             "bank has no such source; resume with the run's own options")
        n = len(self)
        for i in self.held_items(n, replaced):
            if i >= n:
                self._put(i - n)
        self.replaced = int(replaced)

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
        ds = procedural_source(opts)
        bank = MapBank.from_items((ds[i] for i in range(n)), n, f"sampling {cls} data", opts.conditional)
        # features fs times larger in pixels: the relief of a material sampled at res * fs
        bank.height_scale = get_class(cls).height_scale_at(res * float(ds.feature_scale))
        bank.source = ds
    exp_c = get_class(cls).channels
    if bank.maps.shape[1] != exp_c:
        raise InputError(f"training items have {bank.maps.shape[1]} channels, class {cls} needs {exp_c}: pass a "
                         f"{cls} dataset")
    return bank


def procedural_source(opts: TrainingOptions):
    """The procedural item stream of a ``--procedural`` run: its first ``cache_size`` items are the initial
    bank, the rest feed ``--bank-refresh``."""
    from ..data import ProceduralDataset

    fs = 1.0 if opts.feature_scale is None else float(opts.feature_scale)
    return ProceduralDataset(opts.material_class, opts.res, 2 ** 62, opts.seed, augment=True, feature_scale=fs,
                             feature_scale_jitter=float(opts.feature_scale_jitter))
