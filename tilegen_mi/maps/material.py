"""The typed material container shared by every part of tilegen_mi."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

import torch

from ..classes import CLASSES
from ..periodic import shift_periodic
from ..shapes import check_shape


def height_to_normal(height: torch.Tensor, scale: float | torch.Tensor = 10.0, convention: str = "gl") -> torch.Tensor:
    """Tangent-space normals from a height map by wrap-around central differences.

    ``dx = (h[x-1] - h[x+1]) / 2`` and ``dy = (h[y-1] - h[y+1]) / 2`` (y = row, increasing downward), then
    ``n = normalize(scale*dx, -scale*dy, 1)`` for OpenGL (y up); DirectX flips the y component.
    A periodic height map gives an exactly periodic normal map.

    Args:
        height: (B, 1, H, W) height in [0, 1].
        scale: the per-pixel slope multiplier (paper's "intensity"), scalar or (B,) tensor.
        convention: ``"gl"`` (default) or ``"dx"``.

    Returns:
        (B, 3, H, W) unit normals, components in [-1, 1].
    """
    _check_bchw(height, 1, "height")
    if convention not in ("gl", "dx"):
        raise ValueError(f"normal convention must be 'gl' or 'dx', got {convention!r}")
    dx = (shift_periodic(height, 0, 1) - shift_periodic(height, 0, -1)) * 0.5
    dy = (shift_periodic(height, 1, 0) - shift_periodic(height, -1, 0)) * 0.5
    if isinstance(scale, torch.Tensor) and scale.ndim > 0:
        scale = scale.reshape(-1, 1, 1, 1)
    nx = scale * dx
    ny = -scale * dy if convention == "gl" else scale * dy
    inv = torch.rsqrt(1.0 + nx * nx + ny * ny)  # |(nx, ny, 1)| >= 1: no epsilon needed
    return torch.cat([nx * inv, ny * inv, inv], dim=1)


def _check_bchw(t: torch.Tensor, c: int, name: str) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    check_shape(t, f"B,{c},H,W", name)


@dataclass
class Material:
    """A batch of tileable SVBRDF maps (linear, torch, channels first).

    Attributes:
        albedo: (B, 3, H, W) linear RGB base colour in [0, 1].
        height: (B, 1, H, W) height in [0, 1]; relief is ``height * height_scale`` per pixel step.
        roughness: (B, 1, H, W) perceptual roughness in [0, 1]; GGX alpha = roughness**2.
        metallic: optional (B, 1, H, W) in [0, 1]; ``None`` means dielectric (0).
        height_scale: the paper's normal intensity: slope multiplier per pixel (10 by default). The physical
            relief depth of a unit height step is ``height_scale / W`` tile widths.
        material_class: one of :data:`CLASSES` or ``None``.
        meta: free-form provenance (seed, model, ...), written to ``material.json``.
    """

    albedo: torch.Tensor
    height: torch.Tensor
    roughness: torch.Tensor
    metallic: Optional[torch.Tensor] = None
    height_scale: float = 10.0
    material_class: Optional[str] = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        _check_bchw(self.albedo, 3, "albedo")
        _check_bchw(self.height, 1, "height")
        _check_bchw(self.roughness, 1, "roughness")
        if self.metallic is not None:
            _check_bchw(self.metallic, 1, "metallic")
        shapes = {tuple(t.shape[-2:]) for t in self.maps().values()}
        batches = {t.shape[0] for t in self.maps().values()}
        if len(shapes) != 1 or len(batches) != 1:
            raise ValueError(f"maps disagree in size: { {k: tuple(v.shape) for k, v in self.maps().items()} }")
        if self.material_class is not None and self.material_class not in CLASSES:
            raise ValueError(f"unknown material class {self.material_class!r}; expected one of {CLASSES}")

    # -- basic properties ------------------------------------------------------------------------
    def maps(self) -> dict:
        """The map tensors by name: albedo, height, roughness (and metallic when present)."""
        d = {"albedo": self.albedo, "height": self.height, "roughness": self.roughness}
        if self.metallic is not None:
            d["metallic"] = self.metallic
        return d

    @property
    def batch(self) -> int:
        return self.albedo.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        """(H, W)."""
        return tuple(self.albedo.shape[-2:])

    @property
    def device(self) -> torch.device:
        return self.albedo.device

    def metallic_or_zero(self) -> torch.Tensor:
        return self.metallic if self.metallic is not None else torch.zeros_like(self.roughness)

    def normal(self, convention: str = "gl", scale: float | torch.Tensor | None = None) -> torch.Tensor:
        """(B, 3, H, W) unit normals derived from height (see :func:`height_to_normal`)."""
        return height_to_normal(self.height, self.height_scale if scale is None else scale, convention)

    # -- conversions -----------------------------------------------------------------------------
    def replace(self, **kw) -> "Material":
        return replace(self, **kw)

    def map_tensors(self, fn) -> "Material":
        """Apply ``fn`` to every map tensor (e.g. roll, crop, to(device))."""
        kw = {k: fn(v) for k, v in self.maps().items()}
        return replace(self, **kw)

    def to(self, *a, **k) -> "Material":
        m = self.map_tensors(lambda t: t.to(*a, **k))
        if isinstance(self.height_scale, torch.Tensor):  # keep a tensor intensity next to its maps
            m = replace(m, height_scale=self.height_scale.to(device=m.albedo.device))
        return m

    def detach(self) -> "Material":
        return self.map_tensors(lambda t: t.detach())

    def roll(self, dy: int, dx: int) -> "Material":
        """Circular shift by (dy, dx) pixels (the material is periodic, so this is lossless)."""
        return self.map_tensors(lambda t: shift_periodic(t, dy, dx))

    def tile(self, ny: int, nx: int | None = None) -> "Material":
        """Repeat the maps ny x nx times (exactly seamless for a tileable material)."""
        nx = ny if nx is None else nx
        return self.map_tensors(lambda t: t.repeat(1, 1, ny, nx))

    def __getitem__(self, i) -> "Material":
        """Index/slice the batch dimension, keeping (B, C, H, W) shapes."""
        if isinstance(i, int):
            if not -self.batch <= i < self.batch:
                raise IndexError(f"material index {i} out of range for a batch of {self.batch}")
            i = i % self.batch
            i = slice(i, i + 1)
        m = self.map_tensors(lambda t: t[i])
        s = self.height_scale
        if isinstance(s, torch.Tensor) and s.ndim > 0 and s.numel() == self.batch and self.batch > 1:
            m = replace(m, height_scale=s.reshape(-1)[i])  # per-material intensity follows its maps
        return m

    def stack_channels(self) -> torch.Tensor:
        """(B, C, H, W) with channels [albedo(3), height, roughness(, metallic)] in [0, 1]."""
        return torch.cat(list(self.maps().values()), dim=1)

    @classmethod
    def from_channels(cls, x: torch.Tensor, **kw) -> "Material":
        """Inverse of :meth:`stack_channels` for 5 (dielectric) or 6 (metal) channels."""
        check_shape(x, "B,5|6,H,W", "map channels")
        return cls(
            albedo=x[:, 0:3], height=x[:, 3:4], roughness=x[:, 4:5],
            metallic=x[:, 5:6] if x.shape[1] == 6 else None, **kw,
        )

    @classmethod
    def constant(cls, size=(64, 64), albedo=(0.5, 0.5, 0.5), roughness=0.5, metallic=None, height=0.5,
                 batch: int = 1, **kw) -> "Material":
        """A flat, uniform material (useful as a neutral initialisation and in tests)."""
        h, w = size
        a = torch.tensor(albedo, dtype=torch.float32).view(1, 3, 1, 1).expand(batch, 3, h, w).clone()
        full = lambda v: torch.full((batch, 1, h, w), float(v))
        return cls(a, full(height), full(roughness), None if metallic is None else full(metallic), **kw)

    def validate(self, name: str = "material") -> "Material":
        """Raise ValueError if any map has NaN/Inf or leaves [0, 1]."""
        for k, v in self.maps().items():
            if not torch.isfinite(v).all():
                raise ValueError(f"{name}: map '{k}' contains NaN or Inf")
            lo, hi = float(v.min()), float(v.max())
            if lo < -1e-4 or hi > 1 + 1e-4:
                raise ValueError(f"{name}: map '{k}' has values in [{lo:.4g}, {hi:.4g}], expected [0, 1]")
        return self
