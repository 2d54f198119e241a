"""Frozen image-feature extractors and the Gram-matrix style distance used by capture.

No pretrained network can be downloaded, so the package ships extractors that need no learned weights and
uses torchvision-layout VGG19 weights only when the user points to a local file.

Extractors (``get_extractor(name)``):

* ``"default"`` — ``"vgg19"`` when VGG19 weights are given (argument or ``TILEGEN_VGG19_WEIGHTS``), else
  :data:`DEFAULT_EXTRACTOR`, the weight-free extractor chosen by the photo-half retrieval measurement of
  ``scripts/feature_retrieval.py`` (see ``docs/capture.md``).
* ``"vgg19"`` — VGG19 (torchvision ``vgg19().features`` layout) with every max-pool replaced by a 2x2
  average pool, as in the paper's texture descriptor; features at pool1-pool5. Needs a local state dict.
* ``"vgg19-random"`` — the same network with fixed-seed random (Kaiming) weights.
* ``"random-multiscale"`` — one layer of fixed-seed random filters of several sizes (3..11 px) with
  ReLU, evaluated on a 4-level average-pooled pyramid. Random single-layer features are known to carry
  usable second-order texture statistics.
* ``"filterbank"`` — a hand-designed bank: luminance and chromaticity plus oriented Gabor energies
  (4 orientations, 2 half-octave-spaced frequencies) of contrast-normalised luminance and of the
  colour-opponent channels (2 frequencies), on a 4-level pyramid; its style statistics are block-weighted
  Gram matrices plus per-channel means and standard deviations (the default: best retrieval).
* ``"filterbank-v1"`` — the earlier bank (octave-spaced frequencies, one opponent frequency, plain Gram
  vector).

All extractors take display-encoded (gamma 2.2 / sRGB-like) RGB in [0, 1], shape (B, 3, H, W), apply the
ImageNet mean/std normalisation and return a list of feature maps (B, C_i, H_i, W_i); their style statistics
(``FeatureExtractor.style_vector``) are the Gram entries of those maps unless the extractor says otherwise. They are frozen
(``requires_grad=False``, eval mode) but differentiable with respect to their input.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Iterable, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..periodic import pad2d

#: The weight-free extractor used when no VGG19 weights are configured (chosen by measurement).
DEFAULT_EXTRACTOR = "filterbank"
#: Environment variable naming a local torchvision-layout VGG19 state dict (.pth or .safetensors).
VGG19_WEIGHTS_ENV = "TILEGEN_VGG19_WEIGHTS"
#: Image rescales at which Gram matrices are computed (the reference uses x1, x1/2, x1/4).
DEFAULT_SCALES = (1.0, 0.5, 0.25)
EXTRACTORS = ("default", "vgg19", "vgg19-random", "random-multiscale", "filterbank", "filterbank-v1")

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)

# torchvision's VGG19 configuration "E": channel counts, "M" = pooling.
_VGG19_CFG = (64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M",
              512, 512, 512, 512, "M")
#: Indices of the pooling layers in ``vgg19().features`` (pool1..pool5).
VGG19_POOL_INDICES = (4, 9, 18, 27, 36)


class FeatureExtractor(nn.Module):
    """Base class: ImageNet normalisation, freezing, input checks.

    Subclasses implement :meth:`_features` on the normalised input.
    """

    name = "base"

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def freeze(self) -> "FeatureExtractor":
        for p in self.parameters():
            p.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True):  # always frozen: batch statistics never change
        return super().train(False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Features of a display-encoded image.

        Args:
            x: (B, 3, H, W) display-encoded RGB in [0, 1] (H, W >= 16).

        Returns:
            A list of feature maps (B, C_i, H_i, W_i).
        """
        if not isinstance(x, torch.Tensor) or x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"feature extractor expects a (B, 3, H, W) image, got "
                             f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")
        x = (x.to(self.mean.dtype) - self.mean) / self.std
        return self._features(x)

    def _features(self, x: torch.Tensor) -> list[torch.Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def style_vector(self, x: torch.Tensor) -> torch.Tensor:
        """Style statistics of one image rescale: all Gram entries of every feature map, concatenated.

        Subclasses may weight the entries or append further statistics; :func:`style_features`
        concatenates this vector over the rescales.

        Args:
            x: (B, 3, H, W) display-encoded RGB in [0, 1].

        Returns:
            (B, N) statistics (N depends only on the image size through the number of feature maps).
        """
        return torch.cat([g.flatten(1) for g in gram_matrices(self(x))], 1)


# ------------------------------------------------------------------------------------------------
# VGG19 (torchvision layout, average pooling)
# ------------------------------------------------------------------------------------------------
class VGG19Features(FeatureExtractor):
    """VGG19 convolutional trunk with the torchvision ``features`` layout and average pooling.

    The submodule is called ``features`` so the state-dict keys are ``features.0.weight`` ... exactly as in
    ``torchvision.models.vgg19().state_dict()``. Max pools are replaced by ``AvgPool2d(2)`` (paper /
    Gatys et al. texture descriptor). Outputs are taken after each pool listed in ``layers``.

    Args:
        layers: pool indices in ``features`` to output (default pool1..pool5).
        random_seed: if not None, initialise with fixed-seed Kaiming-normal weights (zero biases).
    """

    name = "vgg19"

    def __init__(self, layers: Sequence[int] = VGG19_POOL_INDICES, random_seed: int | None = None):
        super().__init__()
        mods: list[nn.Module] = []
        c_in = 3
        for v in _VGG19_CFG:
            if v == "M":
                mods.append(nn.AvgPool2d(2))
            else:
                mods += [nn.Conv2d(c_in, v, 3, padding=1), nn.ReLU(inplace=False)]
                c_in = v
        self.features = nn.Sequential(*mods)
        self.layers = tuple(int(i) for i in layers)
        bad = [i for i in self.layers if not isinstance(self.features[i], nn.AvgPool2d)]
        if bad:
            raise ValueError(f"VGG19 output layers must be pooling indices {VGG19_POOL_INDICES}, got {bad}")
        self._last = max(self.layers)
        if random_seed is not None:
            self.name = "vgg19-random"
            g = torch.Generator().manual_seed(int(random_seed))
            for m in self.features:
                if isinstance(m, nn.Conv2d):
                    fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1]
                    with torch.no_grad():
                        m.weight.copy_(torch.randn(m.weight.shape, generator=g) * math.sqrt(2.0 / fan_in))
                        m.bias.zero_()

    def _features(self, x):
        out = []
        for i, m in enumerate(self.features):
            if isinstance(m, nn.AvgPool2d) and min(x.shape[-2:]) < 2:
                break  # image too small for the deeper pools: fewer feature maps
            x = m(x)
            if i in self.layers:
                out.append(x)
            if i >= self._last:
                break
        return out

    def load_torchvision_state_dict(self, state: dict, source: str = "state dict") -> "VGG19Features":
        """Load torchvision ``vgg19`` weights.

        Accepts the keys of ``vgg19().state_dict()`` (``features.N.weight``; ``classifier.*`` keys are
        ignored) or of ``vgg19().features.state_dict()`` (``N.weight``).

        Raises:
            ValueError: naming ``source`` when keys are missing or shapes differ.
        """
        if not isinstance(state, dict):
            raise ValueError(f"{source}: expected a state dict (mapping of tensor names), got {type(state).__name__}")
        own = self.features.state_dict()
        picked = {}
        for k, v in state.items():
            if not isinstance(v, torch.Tensor):
                continue
            kk = k[len("features."):] if k.startswith("features.") else k
            if kk.startswith("module."):
                kk = kk[len("module."):]
            if kk in own:
                picked[kk] = v
        missing = sorted(set(own) - set(picked))
        if missing:
            raise ValueError(
                f"{source}: not a torchvision VGG19 state dict; missing {len(missing)} keys such as "
                f"'features.{missing[0]}'. Save `torchvision.models.vgg19(weights=...).state_dict()`.")
        for k, v in picked.items():
            if tuple(v.shape) != tuple(own[k].shape):
                raise ValueError(f"{source}: 'features.{k}' has shape {tuple(v.shape)}, expected "
                                 f"{tuple(own[k].shape)} (is this VGG19, not VGG16?)")
        self.features.load_state_dict({k: v.float() for k, v in picked.items()})
        return self


def load_state_dict_file(path: str | os.PathLike) -> dict:
    """Read a tensor state dict from ``.safetensors`` or ``.pth``/``.pt`` (``weights_only=True``: no
    arbitrary objects are unpickled).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the file cannot be parsed as a tensor state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"VGG19 weights file not found: {path} (set --vgg-weights or "
                                f"{VGG19_WEIGHTS_ENV} to a torchvision vgg19 .pth or .safetensors)")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt file, pickled objects, ...
        raise ValueError(f"cannot read VGG19 weights {path}: {e.__class__.__name__}: {e}. Expected a tensor "
                         f"state dict saved with torch.save(model.state_dict()) or safetensors.") from e
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    return state


# ------------------------------------------------------------------------------------------------
# weight-free extractors
# ------------------------------------------------------------------------------------------------
class RandomMultiscale(FeatureExtractor):
    """One layer of fixed-seed random filters of several sizes, ReLU, on a 4-level pyramid.

    At each pyramid level (average pooling by 2 between levels) the normalised image is convolved with
    ``filters`` random zero-mean filters of each size in ``sizes`` (circular padding, so a periodic image
    gives periodic features) followed by ReLU; the channel concatenation of one level is one feature map.

    Args:
        sizes: kernel sizes (odd).
        filters: number of filters per size.
        levels: number of pyramid levels.
        seed: generator seed for the filter weights.
    """

    name = "random-multiscale"

    def __init__(self, sizes: Sequence[int] = (3, 5, 7, 11), filters: int = 32, levels: int = 4, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(int(seed))
        self.sizes = tuple(int(s) for s in sizes)
        self.levels = int(levels)
        for s in self.sizes:
            w = torch.randn(filters, 3, s, s, generator=g)
            w = w - w.mean(dim=(1, 2, 3), keepdim=True) * 0.5  # partly zero-mean: keeps colour, adds texture
            w = w / w.flatten(1).norm(dim=1).view(-1, 1, 1, 1)
            b = torch.randn(filters, generator=g) * 0.1
            self.register_buffer(f"w{s}", w)
            self.register_buffer(f"b{s}", b)

    def _features(self, x):
        out = []
        for lev in range(self.levels):
            if lev:
                if min(x.shape[-2:]) < 4:
                    break
                x = F.avg_pool2d(x, 2)
            maps = []
            for s in self.sizes:
                p = s // 2
                xp = F.pad(x, (p, p, p, p), mode="circular") if min(x.shape[-2:]) > p else \
                    F.pad(x, (p, p, p, p), mode="replicate")
                maps.append(F.relu(F.conv2d(xp, getattr(self, f"w{s}"), getattr(self, f"b{s}"))))
            out.append(torch.cat(maps, 1))
        return out


def _gabor_bank(size: int, sigma: float, wavelength: float, orientations: int = 4) -> torch.Tensor:
    """(2*orientations, 1, size, size) even/odd zero-mean, unit-L1 Gabor kernels."""
    r = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    yy, xx = torch.meshgrid(r, r, indexing="ij")
    env = torch.exp(-(xx ** 2 + yy ** 2) / (2 * sigma ** 2))
    ks = []
    for k in range(orientations):
        th = math.pi * k / orientations
        u = xx * math.cos(th) + yy * math.sin(th)
        for phase in (torch.cos, torch.sin):
            g = env * phase(2 * math.pi * u / wavelength)
            g = g - env * (g.sum() / env.sum())  # zero mean
            ks.append(g / g.abs().sum())
    return torch.stack(ks)[:, None].float()


def _gauss_blur(x: torch.Tensor, sigma: float, mode: str = "circular") -> torch.Tensor:
    """Separable Gaussian blur; ``mode`` is the boundary handling of :func:`_pad`."""
    r = max(1, int(round(3 * sigma)))
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-t ** 2 / (2 * sigma ** 2))
    k = k / k.sum()
    c = x.shape[1]
    x = F.conv2d(pad2d(x, 0, r, mode), k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    return F.conv2d(pad2d(x, r, 0, mode), k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def _local_mean(x: torch.Tensor, sigma: float, mode: str = "circular") -> torch.Tensor:
    """Gaussian local mean of width ``sigma`` px, computed on a 4x average-pooled copy and upsampled
    bilinearly with wrap-around (the blur is wide, so this loses nothing visible and is cheaper)."""
    h, w = x.shape[-2:]
    if min(h, w) < 64 or sigma < 4 or h % 4 or w % 4:
        return _gauss_blur(x, sigma, mode)
    small = _gauss_blur(F.avg_pool2d(x, 4), sigma / 4, mode)
    up = F.interpolate(pad2d(small, 1, 1, mode), scale_factor=4, mode="bilinear",
                       align_corners=False)  # padding first: the upsampled border follows ``mode``
    return up[..., 4:4 + h, 4:4 + w]


def _energy(r: torch.Tensor) -> torch.Tensor:
    """Even/odd pairs (B, 2K, H, W) -> local energy (B, K, H, W) = sqrt(even^2 + odd^2)."""
    return torch.sqrt(r[:, 0::2] ** 2 + r[:, 1::2] ** 2 + 1e-8)


#: Gabor bands (kernel size, envelope sigma px, wavelength px) of the filter banks.
_V1_LUM_BANDS = ((7, 1.2, 3.5), (11, 2.2, 7.0))
_V1_OPP_BANDS = ((7, 1.2, 3.5),)
_LUM_BANDS = ((7, 1.4, 3.5), (11, 2.0, 4.95))  # half an octave apart, narrower than v1
_OPP_BANDS = ((7, 1.2, 3.5), (9, 2.2, 7.0))
#: Weights of the style statistics of :class:`FilterBank` per channel group: Gram blocks
#: (colour x colour, colour x luminance texture, luminance texture x itself, colour texture x everything),
#: channel means and channel standard deviations. They bring each block's typical |difference| between
#: natural-photo textures to a comparable share of the style distance, so that no block dominates.
_STAT_WEIGHTS = {"cc": 3.0, "ct": 3.0, "tt": 2.0, "o": 1.0, "mean": 6.0, "std": 8.0}


class FilterBank(FeatureExtractor):
    """Hand-designed texture features: colour plus oriented Gabor energies on a 4-level pyramid.

    Per pyramid level (2x2 average pooling between levels), on the display-encoded image:

    * colour (3 ch): luminance and two chromaticity coordinates r/(r+g+b), g/(r+g+b)
      (x ``colour_weight``). Chromaticity does not change with the flash falloff, so halves of one photo
      agree.
    * luminance texture (2 x ``orientations`` ch): local energy of even/odd Gabor pairs in ``lum_bands``
      (default: periods 3.5 and 4.95 px, half an octave apart, so with the pyramid the texture scale is
      sampled every half octave) on contrast-normalised luminance ``lum / (blur_8px(lum) + 0.02)``.
    * colour texture (2 x 2 x ``orientations`` ch): Gabor energies of the two opponent channels (R-G,
      Y-B) in ``opp_bands`` (default periods 3.5 and 7 px).

    Texture channels are weighted by ``texture_weight``. Padding is circular or by reflection; with
    ``padding="circular"`` a periodic image gives periodic features.

    Style statistics (:meth:`style_vector`): with ``moments=True`` (the default) every level contributes
    its Gram matrix with fixed per-block weights (:data:`_STAT_WEIGHTS`; colour-texture blocks have
    weight 1) plus the mean and the standard deviation of every channel (first-order statistics: the
    exposure, white balance and texture-energy levels directly, not only through second moments). With
    ``moments=False`` it is the plain Gram vector of the feature maps.

    The defaults were chosen by the photo-half retrieval measurement (``scripts/feature_retrieval.py``);
    ``FilterBank.v1()`` is the earlier design (octave-spaced bands, one opponent band, plain Gram vector).

    Args:
        levels: pyramid levels (a level is skipped once the image side is below 12 px).
        texture_weight: factor of the texture channels.
        colour_weight: factor of the chromaticity channels.
        norm_sigma: width in px of the local mean used for contrast normalisation.
        padding: ``"reflect"`` or ``"circular"``.
        orientations: Gabor orientations (over 180 degrees).
        lum_bands: (size, sigma, wavelength) of the luminance Gabor bands.
        opp_bands: (size, sigma, wavelength) of the colour-opponent Gabor bands.
        moments: weighted Gram blocks plus channel means/stds (True) or the plain Gram vector (False).
        stat_scale: overall factor of the weighted statistics (keeps the distance in the range of the
            plain Gram distance of the v1 bank, which the capture's L1 weight was set against).
    """

    name = "filterbank"

    def __init__(self, levels: int = 4, texture_weight: float = 3.0, colour_weight: float = 3.0,
                 norm_sigma: float = 8.0, padding: str = "reflect", orientations: int = 4,
                 lum_bands: Sequence[tuple[int, float, float]] = _LUM_BANDS,
                 opp_bands: Sequence[tuple[int, float, float]] = _OPP_BANDS, moments: bool = True,
                 stat_scale: float = 0.55):
        super().__init__()
        if padding not in ("reflect", "circular"):
            raise ValueError(f"padding must be 'reflect' or 'circular', got {padding!r}")
        if not lum_bands:
            raise ValueError("lum_bands must name at least one Gabor band")
        self.padding = padding
        self.levels = int(levels)
        self.kt = float(texture_weight)
        self.kc = float(colour_weight)
        self.norm_sigma = float(norm_sigma)
        self.moments = bool(moments)
        self.stat_scale = float(stat_scale)
        opp = torch.tensor([[1.0, -1.0, 0.0], [0.5, 0.5, -1.0]])
        self.register_buffer("opp", opp.view(2, 3, 1, 1), persistent=False)
        self._lum = []
        self._opp = []
        for i, (k, sg, wl) in enumerate(lum_bands):
            self.register_buffer(f"g_lum{i}", _gabor_bank(int(k), float(sg), float(wl), orientations),
                                 persistent=False)
            self._lum.append(f"g_lum{i}")
        for i, (k, sg, wl) in enumerate(opp_bands):
            self.register_buffer(f"g_opp{i}", _gabor_bank(int(k), float(sg), float(wl), orientations),
                                 persistent=False)
            self._opp.append(f"g_opp{i}")
        n_tex = orientations * len(lum_bands)
        n_opp = 2 * orientations * len(opp_bands)
        c = 3 + n_tex + n_opp
        grp = torch.zeros(c, dtype=torch.long)  # 0 colour, 1 luminance texture, 2 colour texture
        grp[3:3 + n_tex] = 1
        grp[3 + n_tex:] = 2
        sw = _STAT_WEIGHTS
        block = torch.tensor([[sw["cc"], sw["ct"], sw["o"]],
                              [sw["ct"], sw["tt"], sw["o"]],
                              [sw["o"], sw["o"], sw["o"]]])
        self.register_buffer("gram_weight", block[grp][:, grp], persistent=False)  # (C, C)
        self.channels = c

    @classmethod
    def v1(cls, padding: str = "reflect") -> "FilterBank":
        """The earlier bank: octave-spaced bands (3.5, 7 px), one fine opponent band, plain Gram vector."""
        fb = cls(padding=padding, orientations=4, lum_bands=_V1_LUM_BANDS, opp_bands=_V1_OPP_BANDS,
                 moments=False)
        fb.name = "filterbank-v1"
        return fb

    def _features(self, xn):
        x = (xn * self.std + self.mean).clamp(0.0, 1.0)  # the bank works on display values
        out = []
        for lev in range(self.levels):
            if lev:
                if min(x.shape[-2:]) < 12:
                    break
                x = F.avg_pool2d(x, 2)
            lum = x.mean(1, keepdim=True)
            chrom = x[:, :2] / (x.sum(1, keepdim=True) + 0.03)
            resp = [lum, chrom * self.kc]
            ln = lum / (_local_mean(lum, self.norm_sigma, self.padding) + 0.02)
            for name in self._lum:
                bank = getattr(self, name)
                p = bank.shape[-1] // 2
                resp.append(_energy(F.conv2d(pad2d(ln, p, p, self.padding), bank)) * self.kt)
            if self._opp:
                opp = F.conv2d((x - self.mean) / self.std, self.opp)
                for name in self._opp:
                    bank = getattr(self, name)
                    p, nb = bank.shape[-1] // 2, bank.shape[0]
                    r = F.conv2d(pad2d(opp, p, p, self.padding), bank.repeat(2, 1, 1, 1), groups=2)
                    resp += [_energy(r[:, :nb]) * self.kt, _energy(r[:, nb:]) * self.kt]
            out.append(torch.cat(resp, 1))
        return out

    def style_vector(self, x: torch.Tensor) -> torch.Tensor:
        """Weighted Gram entries plus channel means and standard deviations of every level.

        Args:
            x: (B, 3, H, W) display-encoded RGB in [0, 1].

        Returns:
            (B, N) with N = levels_used * (C^2 + 2 C), C = :attr:`channels` (plain Gram vector, levels * C^2,
            when ``moments`` is False).
        """
        if not self.moments:
            return super().style_vector(x)
        feats = self(x)
        parts = []
        w = self.gram_weight.to(feats[0].dtype)
        sw = _STAT_WEIGHTS
        for f, g in zip(feats, gram_matrices(feats)):
            b, c, h, wd = f.shape
            m = f.reshape(b, c, h * wd)
            mu = m.mean(2)
            sd = torch.sqrt((m - mu.unsqueeze(2)).pow(2).mean(2) + 1e-8)
            parts += [(g * w).flatten(1), mu * sw["mean"], sd * sw["std"]]
        return torch.cat(parts, 1) * self.stat_scale


# ------------------------------------------------------------------------------------------------
# factory, Gram matrices, style distance
# ------------------------------------------------------------------------------------------------
_CACHE: dict = {}


def get_extractor(name: str = "default", weights: str | os.PathLike | dict | None = None) -> FeatureExtractor:
    """Build (and cache) a frozen feature extractor.

    Args:
        name: one of :data:`EXTRACTORS`. ``"default"`` means ``"vgg19"`` when weights are available
            (``weights`` or the ``TILEGEN_VGG19_WEIGHTS`` environment variable), else
            :data:`DEFAULT_EXTRACTOR`.
        weights: for ``"vgg19"``: a path to a torchvision-layout state dict (``.pth`` read with
            ``weights_only=True``, or ``.safetensors``) or an already loaded state dict.

    Returns:
        A frozen :class:`FeatureExtractor` (input (B, 3, H, W) display-encoded [0, 1]; output list of
        feature maps). Instances are cached per (name, weights path).

    Raises:
        ValueError: unknown name, ``"vgg19"`` without weights, or an unusable weights file.
        FileNotFoundError: a weights path that does not exist.
    """
    if weights is None and name in ("default", "vgg19"):
        env = os.environ.get(VGG19_WEIGHTS_ENV)
        weights = env if env else None
    if name == "default":
        name = "vgg19" if weights is not None else DEFAULT_EXTRACTOR
    if name not in EXTRACTORS:
        raise ValueError(f"unknown feature extractor {name!r}; choose one of {EXTRACTORS}")
    if name == "vgg19" and weights is None:
        raise ValueError(f"the 'vgg19' extractor needs local weights: pass --vgg-weights FILE or set "
                         f"{VGG19_WEIGHTS_ENV} (torchvision vgg19 state dict, .pth or .safetensors); "
                         f"weight-free choices: 'vgg19-random', 'random-multiscale', 'filterbank', "
                         f"'filterbank-v1'")
    key = (name, str(Path(weights).resolve()) if isinstance(weights, (str, os.PathLike)) else id(weights))
    if key in _CACHE:
        return _CACHE[key]
    if name == "vgg19":
        net = VGG19Features()
        if isinstance(weights, dict):
            net.load_torchvision_state_dict(weights, "given state dict")
        else:
            net.load_torchvision_state_dict(load_state_dict_file(weights), str(weights))
    elif name == "vgg19-random":
        net = VGG19Features(random_seed=0)
    elif name == "random-multiscale":
        net = RandomMultiscale()
    elif name == "filterbank-v1":
        net = FilterBank.v1()
    else:
        net = FilterBank()
    net.freeze()
    if not isinstance(weights, dict):
        _CACHE[key] = net
    return net


def gram_matrices(feats: Iterable[torch.Tensor]) -> list[torch.Tensor]:
    """Gram matrices ``F F^T / (H W)`` of feature maps.

    Args:
        feats: feature maps (B, C, H, W).

    Returns:
        List of (B, C, C) tensors.
    """
    out = []
    for f in feats:
        b, c, h, w = f.shape
        m = f.reshape(b, c, h * w)
        out.append(torch.bmm(m, m.transpose(1, 2)) / (h * w))
    return out


def _rescale(img: torch.Tensor, s: float) -> torch.Tensor:
    if s == 1.0:
        return img
    h, w = img.shape[-2:]
    size = (max(1, round(h * s)), max(1, round(w * s)))
    return F.interpolate(img, size=size, mode="bilinear", align_corners=False, antialias=s < 1.0)


def style_features(img: torch.Tensor, extractor: nn.Module, scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """The style vector of ``img``: the extractor's style statistics at every rescale, concatenated.

    For a :class:`FeatureExtractor` the statistics of one rescale are :meth:`FeatureExtractor.style_vector`
    (all Gram entries of its feature maps; :class:`FilterBank` weights them and adds channel means and
    standard deviations); any other module's outputs give their Gram entries.

    Args:
        img: (B, 3, H, W) display-encoded [0, 1].
        extractor: a feature extractor (see :func:`get_extractor`).
        scales: image rescale factors (bilinear, antialiased when shrinking).

    Returns:
        (B, N) style vector; :func:`style_distance` is the mean absolute difference of two of these.
    """
    parts = []
    for s in scales:
        x = _rescale(img, s)
        if isinstance(extractor, FeatureExtractor):
            parts.append(extractor.style_vector(x))
        else:
            parts += [g.flatten(1) for g in gram_matrices(extractor(x))]
    return torch.cat(parts, 1)


def style_distance_to(img: torch.Tensor, target_grams: torch.Tensor, extractor: nn.Module,
                      scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """Style distance of ``img`` to precomputed target Gram vectors (saves re-encoding a fixed target).

    Args:
        img: (B, 3, H, W) display-encoded [0, 1].
        target_grams: (B or 1, N) from :func:`style_features` with the same extractor and scales.

    Returns:
        (B,) mean absolute Gram difference.
    """
    g = style_features(img, extractor, scales)
    if g.shape[1] != target_grams.shape[1]:
        raise ValueError(f"target Gram vector has {target_grams.shape[1]} entries, image gives {g.shape[1]}: "
                         f"extractor or scales differ")
    return (g - target_grams).abs().mean(1)


def style_distance(img_a: torch.Tensor, img_b: torch.Tensor, extractor: nn.Module | None = None,
                   scales: Sequence[float] = DEFAULT_SCALES) -> torch.Tensor:
    """Gram-matrix style distance (mean |ΔGram| over all layers and rescales), differentiable.

    The images need not be aligned or of equal size (Gram matrices are spatial averages).

    Args:
        img_a: (B, 3, H, W) display-encoded RGB in [0, 1].
        img_b: (B or 1, 3, H', W') display-encoded RGB in [0, 1].
        extractor: feature extractor; ``None`` uses ``get_extractor()``.
        scales: image rescale factors.

    Returns:
        (B,) tensor of distances (0 for identical images).
    """
    extractor = get_extractor() if extractor is None else extractor
    ga = style_features(img_a, extractor, scales)
    gb = style_features(img_b, extractor, scales)
    return (ga - gb).abs().mean(1)


__all__ = [
    "DEFAULT_EXTRACTOR", "DEFAULT_SCALES", "EXTRACTORS", "VGG19_WEIGHTS_ENV", "VGG19_POOL_INDICES",
    "FeatureExtractor", "VGG19Features", "RandomMultiscale", "FilterBank", "get_extractor", "gram_matrices",
    "style_features", "style_distance", "style_distance_to", "load_state_dict_file",
]
