"""The tileable StyleGAN2-style SVBRDF generator (conditional and unconditional).

Layout (all spatial ops wrap around, see :mod:`tilegen_mi.nets.ops`):

* **Mapping**: PixelNorm + ``map_layers`` equalised linear layers (lr multiplier 0.01, leaky ReLU),
  z (B, z_dim) ~ N(0, I) -> w (B, w_dim). A running mean ``w_avg`` is tracked in training mode and used
  for truncation and as the mean initialisation of inverse rendering.
* **Start grid** F0 of shape (B, C0, S, S) with ``S = size / 2**n_up``:

  - conditional (tile, leather): a CollageGAN-like encoder maps the pattern (B, 1, H, W) in [0, 1]
    (mapped to [-1, 1]) through a 1x1 conv and residual stride-2 down blocks to H/2**n_down, then a
    small U-Net up path (upsample + conv, concatenate the encoder feature of the same size) back to S.
    The result replaces StyleGAN2's constant; z stays random (no KL term).
  - unconditional (stone, metal): a learned constant (C0, S0, S0) tiled k x k for a k-times larger output,
    plus a learned 1x1 projection of a random periodic *spatial latent* field (B, L, S, S) (the first
    entry of the noise list), which varies the layout that the tiled constant alone would repeat k x k.
* **Synthesis**: ``n_up`` blocks of [upsampling modulated 3x3 conv, modulated 3x3 conv, ToMaps 1x1
  (modulated, no demodulation) added to the upsampled skip]. Each conv gets its own noise map scaled by a
  learned scalar (initialised to 0). Block i uses w indices 2i, 2i+1, 2i+2, so ``num_ws = 2 n_up + 1``.
* **Output**: ``clamp(0.55 tanh(0.4 skip) + 0.5, 0, 1)`` -> (B, C, H, W) in [0, 1], channels [albedo RGB (linear), height,
  roughness] plus metallic for the metal class (C = 6).

The network is fully convolutional: a pattern (or requested ``size``) k times larger gives maps k times
larger with the same feature size in pixels. It is exactly periodic for any input size that is a multiple
of the total stride. The network is shift-equivariant for shifts that are multiples of the total stride s
(the encoder's stride-2 steps see a shift by a non-multiple as a different sub-pixel phase). Conditional
models close that gap with **phase alignment** (``phase_align``, :mod:`tilegen_mi.nets.phase`): pattern and
noise are rolled to a canonical phase computed from the pattern, the network runs, and the maps are rolled
back, so G(roll(p, r), roll(noise, r)) == roll(G(p, noise), r) for every integer r.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import torch
import torch.nn as nn

from .encoder import PatternEncoder
from .ops import CircConv2d, ConfigDict, EqualLinear, PixelNorm, StyledConv, ToMaps
from .phase import align_inputs, broadcast_phase, canonical_phase, roll_each, unalign
from ..errors import InputError
from ..periodic import shift_periodic


@dataclasses.dataclass
class GeneratorConfig(ConfigDict):
    """Architecture hyper-parameters (stored verbatim in checkpoint metadata).

    Attributes:
        res: training resolution (output size for a training-size pattern), a power of two.
        out_channels: 5 (albedo3, height, roughness) or 6 (+ metallic).
        conditional: pattern-conditioned (tile, leather) or unconditional (stone, metal).
        start_res: start-grid size S at the training resolution (n_up = log2(res / start_res)).
        enc_bottom: smallest encoder feature size at the training resolution (conditional only).
        z_dim, w_dim: latent sizes.
        map_layers: mapping-network depth.
        channel_base, channel_max: feature channels at size r are ``min(channel_max, channel_base // r)``.
        spatial_latent: channels of the unconditional spatial latent field (0 disables it).
        material_class: class name written into generated materials.
        height_scale: normal intensity (slope per pixel) of generated materials.
        phase_align: conditional models only: align the pattern to its canonical sub-stride phase before
            the network and shift the result back (see :meth:`TileGenerator.pattern_phase`), which makes
            the generator exactly equivariant to *every* integer shift, not only to multiples of the
            encoder stride. Noise maps are then full-resolution fields, subsampled per layer.
        noise_per_channel: one noise strength per feature channel of each conv, not one per layer (StyleGAN2).
    """

    res: int = 64
    out_channels: int = 5
    conditional: bool = True
    start_res: int = 8
    enc_bottom: int = 4
    z_dim: int = 128
    w_dim: int = 128
    map_layers: int = 4
    channel_base: int = 4096
    channel_max: int = 128
    spatial_latent: int = 8
    material_class: Optional[str] = None
    height_scale: float = 10.0
    phase_align: bool = True
    noise_per_channel: bool = False

    def channels(self, r: int) -> int:
        return int(min(self.channel_max, max(8, self.channel_base // r)))

    @property
    def n_up(self) -> int:
        return int(round(math.log2(self.res // self.start_res)))

    @property
    def n_down(self) -> int:
        return int(round(math.log2(self.res // self.enc_bottom)))

    @property
    def total_stride(self) -> int:
        """Shift equivariance holds exactly for shifts that are multiples of this many output pixels."""
        return self.res // self.enc_bottom if self.conditional else self.res

    def validate(self) -> "GeneratorConfig":
        for name in ("res", "start_res", "enc_bottom"):
            v = getattr(self, name)
            if v < 1 or v & (v - 1):
                raise ValueError(f"{name} must be a power of two, got {v}")
        if not self.start_res < self.res:
            raise ValueError(f"start_res ({self.start_res}) must be smaller than res ({self.res})")
        if self.conditional and self.enc_bottom > self.start_res:
            raise ValueError(f"enc_bottom ({self.enc_bottom}) must not exceed start_res ({self.start_res})")
        if self.out_channels not in (5, 6):
            raise ValueError(f"out_channels must be 5 or 6, got {self.out_channels}")
        return self


class MappingNetwork(nn.Module):
    """z (B, z_dim) -> w (B, w_dim); PixelNorm + MLP with lr multiplier 0.01."""

    def __init__(self, z_dim: int, w_dim: int, layers: int, lr_mul: float = 0.01):
        super().__init__()
        mods = [PixelNorm()]
        for i in range(layers):
            mods.append(EqualLinear(z_dim if i == 0 else w_dim, w_dim, lr_mul=lr_mul, activation=True))
        self.net = nn.Sequential(*mods)

    def forward(self, z):
        return self.net(z)


class TileGenerator(nn.Module):
    """Tileable StyleGAN2 generator producing SVBRDF maps in [0, 1].

    Args:
        cfg: a :class:`GeneratorConfig` (or keyword arguments for one).

    Attributes:
        num_ws: number of w vectors consumed by :meth:`synthesis`.
        w_avg: (w_dim,) running mean of mapped w (buffer).
    """

    def __init__(self, cfg: GeneratorConfig | None = None, **kw):
        super().__init__()
        cfg = dataclasses.replace(cfg, **kw) if cfg is not None else GeneratorConfig(**kw)
        self.cfg = cfg.validate()
        self.z_dim, self.w_dim = cfg.z_dim, cfg.w_dim
        self.mapping = MappingNetwork(cfg.z_dim, cfg.w_dim, cfg.map_layers)
        self.register_buffer("w_avg", torch.zeros(cfg.w_dim))
        c0 = cfg.channels(cfg.start_res)
        if cfg.conditional:
            self.encoder = PatternEncoder(cfg)
        else:
            self.const = nn.Parameter(torch.randn(1, c0, cfg.start_res, cfg.start_res))
            if cfg.spatial_latent > 0:
                self.latent_proj = CircConv2d(cfg.spatial_latent, c0, 1, activation=False)
        self.convs = nn.ModuleList()
        self.to_maps = nn.ModuleList()
        r = cfg.start_res
        for _ in range(cfg.n_up):
            cin, cout, npc = cfg.channels(r), cfg.channels(2 * r), cfg.noise_per_channel
            self.convs.append(StyledConv(cin, cout, cfg.w_dim, upsample=True, noise_per_channel=npc))
            self.convs.append(StyledConv(cout, cout, cfg.w_dim, noise_per_channel=npc))
            self.to_maps.append(ToMaps(cout, cfg.out_channels, cfg.w_dim))
            r *= 2
        self.num_ws = 2 * cfg.n_up + 1
        self.w_avg_beta = 0.995
        self.out_gain = 0.4  # keeps tanh out of saturation at initialisation (pre-activation std ~1)
        # tanh range slightly beyond [0, 1], then clamped: exact 0/1 values (binary metallic masks, clipped
        # albedo) are reachable at finite pre-activations instead of only asymptotically
        self.out_range = 0.55

    # -- latent side --------------------------------------------------------------------------
    def mapping_forward(self, z: torch.Tensor, truncation: float = 1.0, update_w_avg: bool | None = None):
        """Map z (B, z_dim) to ws (B, num_ws, w_dim), with truncation toward ``w_avg``; in training mode (or
        with ``update_w_avg=True``) the running ``w_avg`` is updated."""
        if z.ndim != 2 or z.shape[1] != self.z_dim:
            raise ValueError(f"z must have shape (B, {self.z_dim}), got {tuple(z.shape)}")
        w = self.mapping(z)
        if update_w_avg if update_w_avg is not None else self.training:
            with torch.no_grad():
                self.w_avg.copy_(w.detach().mean(0).lerp(self.w_avg, self.w_avg_beta))
        if truncation != 1.0:
            w = self.w_avg.lerp(w, truncation)
        return w.unsqueeze(1).repeat(1, self.num_ws, 1)

    def mean_w(self, n: int = 4096, seed: int = 0) -> torch.Tensor:
        """(w_dim,) mean of mapped w over ``n`` random z (a fresh estimate, independent of ``w_avg``)."""
        g = torch.Generator().manual_seed(seed)
        z = torch.randn(n, self.z_dim, generator=g).to(self.w_avg.device)
        with torch.no_grad():
            return self.mapping(z).mean(0)

    # -- spatial side -------------------------------------------------------------------------
    def _stride(self) -> int:
        return 2 ** self.cfg.n_up

    def check_size(self, size: int | Sequence[int]) -> tuple[int, int]:
        """Validate an output size (int or (H, W)); it must be a positive multiple of the total stride."""
        h, w = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        m = self.cfg.total_stride
        if h % m or w % m or h <= 0 or w <= 0:
            raise InputError(f"size: output size {h}x{w} must be a positive multiple of {m} for this model "
                             f"(trained at {self.cfg.res}); pass e.g. --size {max(m, (h // m) * m)}")
        return h, w

    def fit_size(self, n: int, notice=None, what: str = "--size") -> int:
        """The side nearest ``n`` that this model draws (a positive multiple of the total stride). A change is
        announced through ``notice`` (a callable taking one line; ``what`` names the value), so that every
        command accepts any size the same way."""
        m = self.cfg.total_stride
        if (fit := max(m, round(n / m) * m)) != n and notice is not None:
            notice(f"notice: {what} {n} rounded to {fit} (the {self.cfg.material_class or 'given'} model draws "
                   f"multiples of {m} px)")
        return fit

    def noise_shapes(self, size: int | Sequence[int]) -> list[tuple[int, int, int]]:
        """(C, h, w) of each noise entry for an output of ``size``: [spatial latent,] then one per conv.

        Phase-aligned models take every conv noise map at the output resolution (a layer of stride f reads
        the field at every f-th pixel), so that an integer output shift is an exact roll of all noise."""
        h, w = self.check_size(size)
        s = self._stride()
        shapes = []
        if not self.cfg.conditional and self.cfg.spatial_latent > 0:
            shapes.append((self.cfg.spatial_latent, h // s, w // s))
        for i in range(self.cfg.n_up):
            f = 1 if self.phase_aligned else self._block_stride(i)
            shapes += [(1, h // f, w // f)] * 2
        return shapes

    def _block_stride(self, block: int) -> int:
        """Output pixels per feature pixel in synthesis block ``block`` (after its upsampling)."""
        return self._stride() // 2 ** (block + 1)

    def make_noise(self, batch: int, size: int | Sequence[int] | None = None,
                   generator: torch.Generator | None = None) -> list[torch.Tensor]:
        """Fresh N(0, 1) noise inputs for an output of ``size`` (default: the training resolution): a list of
        (B, C, h, w), the (B, L, S, S) spatial latent first (unconditional models with one), then one per conv."""
        size = self.cfg.res if size is None else size
        dev = self.w_avg.device
        return [torch.randn(batch, *shp, generator=generator).to(dev) for shp in self.noise_shapes(size)]

    def shift_noise(self, noise: list[torch.Tensor], dy: float, dx: float, size) -> list[torch.Tensor]:
        """Translate every noise entry consistently with an output shift of (dy, dx) output pixels: an entry of
        height h by ``dy * h / H`` (integer part rolled, fraction bilinear, periodic; phase-aligned models'
        full-resolution conv noise is rolled exactly for integer shifts)."""
        h, w = self.check_size(size)
        return [shift_periodic(n, dy * n.shape[-2] / h, dx * n.shape[-1] / w) for n in noise]

    @property
    def phase_aligned(self) -> bool:
        """True for conditional models built with ``phase_align`` (exact equivariance to integer shifts)."""
        return bool(self.cfg.conditional and self.cfg.phase_align)

    def pattern_phase(self, pattern: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Canonical sub-stride phase (B, 2) int64 in [0, s) of each pattern (B, 1, H, W), covariant with
        circular shifts, ties broken by the optional ``noise`` field: :func:`tilegen_mi.nets.phase.canonical_phase`
        with ``s = cfg.total_stride``."""
        return canonical_phase(pattern, self.cfg.total_stride, noise)

    def start_grid(self, pattern: torch.Tensor | None, batch: int, size, noise0=None,
                   offset: tuple[int, int] | None = None) -> torch.Tensor:
        """Start features F0 (B, C0, h / 2**n_up, w / 2**n_up) for an output (crop) of ``size`` = (h, w).

        Conditional models encode ``pattern``. Unconditional models tile the learned constant; with
        ``offset`` = (oy, ox) output pixels (multiples of ``2**n_up``) the grid is the periodic crop of the
        tiled constant that starts at that output position, and ``size`` may be any multiple of ``2**n_up``
        (used by tiled synthesis; ``offset=None`` is the whole-image grid and needs a multiple of ``res``).
        ``noise0`` is the spatial latent (crop) of the same start-grid size."""
        cfg = self.cfg
        if cfg.conditional:
            if pattern is None:
                raise InputError("pattern: this generator is conditional; pass a pattern (B, 1, H, W) in [0, 1]")
            return self.encoder(pattern)
        if offset is None:
            h, w = self.check_size(size)
            x = self.const.repeat(batch, 1, h // cfg.res, w // cfg.res)
        else:
            s = self._stride()
            h, w = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
            if h % s or w % s or offset[0] % s or offset[1] % s:
                raise InputError(f"offset/size: start-grid crops need multiples of {s} output pixels, got "
                                 f"offset {tuple(offset)} size {h}x{w}")
            sr = cfg.start_res
            rows = (torch.arange(h // s, device=self.const.device) + offset[0] // s) % sr
            cols = (torch.arange(w // s, device=self.const.device) + offset[1] // s) % sr
            x = self.const.index_select(2, rows).index_select(3, cols).expand(batch, -1, -1, -1)
        if cfg.spatial_latent > 0:
            x = x + self.latent_proj(noise0)
        return x

    def check_synthesis_inputs(self, ws: torch.Tensor, pattern: torch.Tensor | None = None,
                               noise: list[torch.Tensor] | None = None,
                               size: int | Sequence[int] | None = None, generator: torch.Generator | None = None):
        """Validate and broadcast the arguments of :meth:`synthesis`: returns (ws (B, num_ws, w_dim), pattern
        (B, 1, H, W) or None, noise list with batch B, (H, W)), fresh noise (drawn with ``generator``) for None."""
        if ws.ndim == 2:
            ws = ws.unsqueeze(1).repeat(1, self.num_ws, 1)
        if ws.ndim != 3 or ws.shape[1] != self.num_ws or ws.shape[2] != self.w_dim:
            raise InputError(f"ws must have shape (B, {self.num_ws}, {self.w_dim}), got {tuple(ws.shape)}")
        b = ws.shape[0]
        if self.cfg.conditional:
            if pattern is None:
                raise InputError("pattern: this generator is conditional; pass a pattern (B, 1, H, W) in [0, 1]")
            if pattern.ndim != 4 or pattern.shape[1] != 1:
                raise InputError(f"pattern must have shape (B, 1, H, W), got {tuple(pattern.shape)}")
            if pattern.shape[0] not in (1, b):
                raise InputError(f"pattern batch {pattern.shape[0]} does not match ws batch {b}")
            pattern = pattern.expand(b, -1, -1, -1)
            size = tuple(pattern.shape[-2:])
        size = self.check_size(self.cfg.res if size is None else size)
        if noise is None:
            noise = self.make_noise(b, size, generator=generator)
        expected = self.noise_shapes(size)
        if len(noise) != len(expected):
            raise InputError(f"noise: expected {len(expected)} entries for size {size}, got {len(noise)}")
        for n, shp in zip(noise, expected):
            if tuple(n.shape[1:]) != shp:
                raise InputError(f"noise entry of shape {tuple(n.shape)} does not match (B, *{shp}) for size "
                                 f"{size}; use make_noise(batch, size)")
        noise = [n.expand(b, -1, -1, -1) if n.shape[0] == 1 and b > 1 else n for n in noise]
        return ws, pattern, noise, size

    def scale_field(self, s: float) -> "TileGenerator":
        """Scale the spatial latent field's effect by ``s`` in place (its 1x1 projection's weights, the bias kept:
        ``s < 1`` weakens the large-scale variation it paints, 0 removes it); returns self."""
        if getattr(self, "latent_proj", None) is None:
            raise InputError(f"field scale {s:g}: the model has no spatial latent field (conditional, or spatial_latent 0)")
        with torch.no_grad():
            self.latent_proj.weight.mul_(float(s))
        return self

    @property
    def noise_offset(self) -> int:
        """Index of the first per-conv noise map in the noise list (1 after an unconditional spatial latent)."""
        return int(not self.cfg.conditional and self.cfg.spatial_latent > 0)

    def resolve_phase(self, phase, pattern: torch.Tensor, noise: list[torch.Tensor], batch: int) -> torch.Tensor:
        """Phase-aligned models: the (B, 2) int64 phase, :meth:`pattern_phase` of ``pattern`` (ties broken by
        the first conv noise map) when ``phase`` is None, else ``phase`` ((B, 2) or (1, 2)) broadcast."""
        k = self.noise_offset
        if phase is None:
            phase = self.pattern_phase(pattern, noise[k] if len(noise) > k else None)
        return broadcast_phase(phase, batch)

    def layer_noise_strides(self) -> list[int]:
        """Output pixels per feature pixel of the layer each noise entry feeds (spatial latent: ``2**n_up``)."""
        return [self._stride()] * self.noise_offset + [self._block_stride(i // 2) for i in range(2 * self.cfg.n_up)]

    def synthesis_network(self, ws: torch.Tensor, pattern: torch.Tensor | None, noise: list[torch.Tensor],
                          size, offset: tuple[int, int] | None = None, start: torch.Tensor | None = None) -> torch.Tensor:
        """The network proper on (phase-aligned) inputs: start grid (or the given ``start`` features), synthesis
        blocks, output activation. ``noise`` holds one entry per layer at that layer's resolution (phase-aligned
        fields already subsampled); ``size`` and ``offset`` as in :meth:`start_grid`. No validation, no rolls:
        :meth:`synthesis` and tiled synthesis (:mod:`tilegen_mi.nets.tiled`) call it."""
        k = self.noise_offset
        x = start if start is not None else self.start_grid(pattern, ws.shape[0], size, noise[0] if k else None, offset)
        skip = None
        for i, tm in enumerate(self.to_maps):
            x = self.convs[2 * i](x, ws[:, 2 * i], noise[k + 2 * i])
            x = self.convs[2 * i + 1](x, ws[:, 2 * i + 1], noise[k + 2 * i + 1])
            skip = tm(x, ws[:, 2 * i + 2], skip)
        return (torch.tanh(skip * self.out_gain) * self.out_range + 0.5).clamp(0.0, 1.0)

    def synthesis(self, ws: torch.Tensor, pattern: torch.Tensor | None = None,
                  noise: list[torch.Tensor] | None = None, size: int | Sequence[int] | None = None,
                  phase: torch.Tensor | None = None, start: torch.Tensor | None = None) -> torch.Tensor:
        """Generate maps from style vectors.

        Args:
            ws: (B, num_ws, w_dim) or (B, w_dim) (broadcast to all layers).
            pattern: (B, 1, H, W) in [0, 1] (conditional models; H, W multiples of ``cfg.total_stride``).
            noise: list from :meth:`make_noise` of matching size, or None for fresh random noise.
            size: output size for unconditional models (default ``cfg.res``; multiples of ``cfg.res``).
                Ignored for conditional models (the pattern defines the size).
            phase: phase-aligned models: (B, 2) or (1, 2) integer phase to align the pattern with; default
                :meth:`pattern_phase` of ``pattern``. Pass a fixed phase when the pattern is fixed and the
                phase must not be recomputed (it is piecewise constant in the pattern anyway).
            start: conditional models: :meth:`encode` of this pattern and phase, reused while both stay fixed.

        Returns:
            (B, C, H, W) maps in [0, 1]: albedo RGB (linear), height, roughness(, metallic).
        """
        ws, pattern, noise, size = self.check_synthesis_inputs(ws, pattern, noise, size)
        if self.phase_aligned:
            phase = self.resolve_phase(phase, pattern, noise, ws.shape[0])
            pattern, noise = align_inputs(pattern, noise, phase, self.layer_noise_strides())
        out = self.synthesis_network(ws, pattern, noise, size, start=start)
        if self.phase_aligned:
            out = unalign(out, phase)
        return out

    def encode(self, pattern: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        """Conditional models: the start features that :meth:`synthesis` computes from ``pattern`` (aligned to
        ``phase`` first; phase-aligned models need it), to pass back as ``start=`` while the pattern is fixed."""
        if self.phase_aligned:
            if phase is None:
                raise InputError("encode: a phase-aligned generator needs the pattern's phase (see pattern_phase)")
            pattern = roll_each(pattern, broadcast_phase(phase, pattern.shape[0]), -1)
        return self.start_grid(pattern, pattern.shape[0], pattern.shape[-2:])

    def synthesis_tiled(self, ws: torch.Tensor, pattern: torch.Tensor | None = None,
                        noise: list[torch.Tensor] | None = None, size: int | Sequence[int] | None = None,
                        tile: int | None = 512, margin: int | None = None, phase: torch.Tensor | None = None,
                        **kw) -> torch.Tensor:
        """:meth:`synthesis` computed in overlapping tiles (bounded memory, no gradients); same maps to float
        rounding. See :func:`tilegen_mi.nets.tiled.synthesize_tiled` for the arguments."""
        from .tiled import synthesize_tiled

        return synthesize_tiled(self, ws, pattern, noise, size, tile=tile, margin=margin, phase=phase, **kw)

    def forward(self, z: torch.Tensor, pattern: torch.Tensor | None = None, noise=None, size=None,
                truncation: float = 1.0) -> torch.Tensor:
        """z (B, z_dim) [+ pattern] -> maps (B, C, H, W) in [0, 1]; see :meth:`synthesis`."""
        return self.synthesis(self.mapping_forward(z, truncation), pattern, noise, size)

    def to_material(self, x: torch.Tensor, **meta):
        """Wrap generator output (B, 5|6, H, W) in [0, 1] as a :class:`~tilegen_mi.maps.material.Material`
        with this model's class and height scale."""
        from ..maps.material import Material

        return Material.from_channels(x, height_scale=float(self.cfg.height_scale),
                                      material_class=self.cfg.material_class, meta=dict(meta))
