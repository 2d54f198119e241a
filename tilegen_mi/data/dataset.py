"""Torch datasets of procedural materials: generated on the fly, or read from a ``tilegen dataset`` folder.

Items are dicts ``{"maps": (C, H, W), "pattern": (1, H, W)}`` (``pattern`` absent for the unconditional
classes): maps channels are [albedo(3, linear), height, roughness(, metallic)] in [0, 1]; C = 5, or 6 for
metal.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..classes import CLASSES, CONDITIONAL_CLASSES, height_scale_for
from ..errors import InputError, InputFileNotFound
from ..jsonio import json_default
from .augment import augment as augment_sample
from .sampling import sample_batch, sample_generator

__all__ = ["ProceduralDataset", "FolderDataset", "item_seed", "write_sample", "read_sample", "SAMPLE_SUFFIX"]

SAMPLE_SUFFIX = ".npz"


def item_seed(seed: int, index: int) -> int:
    """The material seed of item ``index`` of a dataset with base ``seed`` (decorrelated hash)."""
    s = np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, int(index), 0x7E57])
    return int(s.generate_state(1, dtype=np.uint64)[0] >> np.uint64(2))


class ProceduralDataset(Dataset):
    """Procedural materials generated on the fly, deterministic in (cls, res, seed, index).

    Args:
        cls: material class.
        res: square resolution.
        length: number of items (any size; nothing is stored).
        seed: base seed; item i uses material seed :func:`item_seed` (seed, i).
        augment: apply the class augmentations (hue, power, roll, rotation), seeded per item.
        pattern_mode: ``"binary"`` or ``"color"`` (tile only).
        feature_scale: features this many times larger in pixels than the class generators' native sizes.
        feature_scale_jitter: per-item scale ``feature_scale * jitter**u``, u uniform in [-1, 1].
    """

    def __init__(self, cls: str, res: int = 128, length: int = 10000, seed: int = 0, augment: bool = True,
                 pattern_mode: str = "binary", feature_scale: float = 1.0, feature_scale_jitter: float = 1.0):
        if cls not in CLASSES:
            raise InputError(f"unknown material class {cls!r}; expected one of {CLASSES}")
        if length < 1:
            raise InputError(f"length must be >= 1, got {length}")
        self.cls, self.res, self.length, self.seed = cls, int(res), int(length), int(seed)
        self.augment, self.pattern_mode = bool(augment), pattern_mode
        if not feature_scale > 0 or not feature_scale_jitter >= 1:
            raise InputError(f"feature_scale must be > 0 and feature_scale_jitter >= 1, got {feature_scale!r}, "
                             f"{feature_scale_jitter!r}")
        self.feature_scale, self.feature_scale_jitter = float(feature_scale), float(feature_scale_jitter)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict:
        if not -self.length <= i < self.length:
            raise IndexError(i)
        i = i % self.length
        s = item_seed(self.seed, i)
        maps, pat = sample_batch(self.cls, [s], res=self.res, pattern_mode=self.pattern_mode, augment=False,
                                 feature_scale=self.feature_scale, feature_scale_jitter=self.feature_scale_jitter)
        m = maps[0]
        p = pat[0] if pat is not None else None
        if self.augment:
            m, p = augment_sample(self.cls, m, p, sample_generator(self.cls, s, stream=1))
        item = {"maps": m}
        if p is not None:
            item["pattern"] = p
        return item


def write_sample(path: Path, maps: torch.Tensor, pattern: torch.Tensor | None, meta: dict) -> None:
    """Write one sample as an ``.npz`` (float16 maps/pattern in [0, 1] + JSON metadata), atomically."""
    from ..atomic import atomic_path

    arrays = {"maps": maps.detach().cpu().numpy().astype(np.float16)}
    if pattern is not None:
        arrays["pattern"] = pattern.detach().cpu().numpy().astype(np.float16)
    arrays["meta"] = np.frombuffer(json.dumps(meta, default=json_default).encode(), dtype=np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def read_sample(path: Path) -> dict:
    """Read a sample written by :func:`write_sample`: {'maps', 'pattern'?, 'meta'} (float32 tensors)."""
    path = Path(path)
    try:
        with np.load(path) as z:
            out = {"maps": torch.from_numpy(z["maps"].astype(np.float32))}
            if "pattern" in z.files:
                out["pattern"] = torch.from_numpy(z["pattern"].astype(np.float32))
            out["meta"] = json.loads(bytes(z["meta"]).decode()) if "meta" in z.files else {}
    except FileNotFoundError:
        raise
    except Exception as e:  # corrupt or foreign file
        raise InputError(f"{path}: not a readable tilegen sample ({e}); regenerate it with `tilegen dataset`") from e
    return out


class FolderDataset(Dataset):
    """Reads a folder written by ``tilegen dataset`` (``manifest.json`` + one ``.npz`` per sample).

    Args:
        root: the dataset folder.
        augment: apply the class augmentations on read (seeded by ``seed`` and the index).
        seed: augmentation seed.
    """

    def __init__(self, root, augment: bool = False, seed: int = 0):
        self.root = Path(root)
        man = self.root / "manifest.json"
        if not man.exists():
            raise InputFileNotFound(f"{man} not found; create the dataset with `tilegen dataset CLASS --out {root}`")
        try:
            self.manifest = json.loads(man.read_text())
        except json.JSONDecodeError as e:
            raise InputError(f"{man}: invalid JSON ({e}); regenerate the dataset") from e
        self.cls = self.manifest.get("class")
        if self.cls not in CLASSES:
            raise InputError(f"{man}: unknown class {self.cls!r}")
        self.files = [self.root / f for f in self.manifest.get("files", [])]
        if not self.files:
            raise InputError(f"{man} lists no samples; regenerate the dataset")
        missing = [f for f in self.files if not f.exists()]
        if missing:
            raise InputFileNotFound(f"{missing[0]} (listed in {man}) is missing; regenerate the dataset")
        self.res = int(self.manifest.get("res", 0))
        self.augment, self.seed = bool(augment), int(seed)

    @property
    def height_scale(self) -> float:
        """Per-pixel normal intensity of the samples at their stored resolution (the manifest's value;
        the class value at ``res`` for manifests that lack it)."""
        hs = self.manifest.get("height_scale")
        if isinstance(hs, (int, float)) and hs > 0:
            return float(hs)
        return height_scale_for(self.cls, self.res)

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        d = read_sample(self.files[i])
        m, p = d["maps"], d.get("pattern")
        if self.augment:
            m, p = augment_sample(self.cls, m, p, sample_generator(self.cls, item_seed(self.seed, i), stream=2))
        item = {"maps": m}
        if p is not None and self.cls in CONDITIONAL_CLASSES:
            item["pattern"] = p
        return item
