"""Hand-designed texture features: colour plus oriented Gabor energies on a pyramid (the default
extractor, ``"filterbank"``) and the earlier bank (``"filterbank-v1"``)."""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F

from ..nets.ops import pointwise_conv
from ..periodic import pad2d
from ..shapes import check_shape
from .base import FeatureExtractor, gram_and_mean, pyramid, pyramid_depth

__all__ = ["FILTERINGS", "FilterBank"]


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


def _separable_gabor(size: int, sigma: float, wavelength: float, orientations: int = 4
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """The kernels of :func:`_gabor_bank` as two 1-D passes with the same responses.

    The envelope and the carrier are separable: ``env(x, y) exp(i w.(x, y)) = a(y) b(x)`` with complex
    ``a``, ``b``; the even/odd kernels are the real/imaginary parts minus ``m * env`` (the zero-mean term, itself
    separable), divided by their L1 norms. So a horizontal pass with ``(Re b_k, Im b_k)`` per orientation and
    the envelope's row factor, then a vertical pass that combines them (complex product, zero-mean term,
    norm), gives every even/odd response.

    Returns:
        ``wh`` (2 O + 1, 1, 1, size) and ``wv`` (2 O, 2 O + 1, size, 1) float32, O = ``orientations``, for
        ``conv2d(conv2d(padded, wh), wv)``; output channels in the order of :func:`_gabor_bank`.
    """
    r = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    e = torch.exp(-r ** 2 / (2 * sigma ** 2))
    env = e[:, None] * e[None, :]
    o = int(orientations)
    wh = torch.zeros(2 * o + 1, 1, 1, size, dtype=torch.float64)
    wv = torch.zeros(2 * o, 2 * o + 1, size, 1, dtype=torch.float64)
    wh[2 * o, 0, 0] = e
    for k in range(o):
        th = math.pi * k / o
        wx, wy = 2 * math.pi * math.cos(th) / wavelength, 2 * math.pi * math.sin(th) / wavelength
        bx = e * torch.exp(1j * wx * r)  # row factor (along x)
        ay = e * torch.exp(1j * wy * r)  # column factor (along y)
        full = ay[:, None] * bx[None, :]
        wh[2 * k, 0, 0], wh[2 * k + 1, 0, 0] = bx.real, bx.imag
        for j, part in enumerate((full.real, full.imag)):  # even, odd
            m = part.sum() / env.sum()
            norm = (part - m * env).abs().sum()
            sign = (1.0, -1.0) if j == 0 else (1.0, 1.0)
            re_a, im_a = (ay.real, ay.imag) if j == 0 else (ay.imag, ay.real)
            wv[2 * k + j, 2 * k, :, 0] = sign[0] * re_a / norm   # Re: Hr Re a - Hi Im a; Im: Hr Im a + Hi Re a
            wv[2 * k + j, 2 * k + 1, :, 0] = sign[1] * im_a / norm
            wv[2 * k + j, 2 * o, :, 0] = -m * e / norm
    return wh.float(), wv.float()


def _separable_filter(x: torch.Tensor, banks: list[tuple[torch.Tensor, torch.Tensor]], mode: str
                      ) -> list[torch.Tensor]:
    """Filter every channel of ``x`` (B, C, H, W) with every separable bank (:func:`_separable_gabor`):
    returns, per bank, (B, C * 2O, H, W) ordered channel-major, the same values as
    ``F.conv2d(pad2d(x, k//2, k//2, mode), bank)`` per channel."""
    b, c, h, w = x.shape
    xr = x.reshape(b * c, 1, h, w)
    out = []
    for wh, wv in banks:
        p = wh.shape[-1] // 2
        r = F.conv2d(F.conv2d(pad2d(xr, p, p, mode), wh), wv)
        out.append(r.reshape(b, c * wv.shape[0], h, w))
    return out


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


#: Smallest image side filtered through the FFT (smaller pyramid levels use direct convolution).
FFT_MIN_SIDE = 32
#: The ways :class:`FilterBank` can compute its Gabor responses (see its ``filtering`` argument).
FILTERINGS = ("separable", "fft", "direct")


def _nice(n: int) -> int:
    """The smallest even integer >= n whose only prime factors are 2, 3 and 5 (fast FFT sizes)."""
    n += n % 2
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 2


def _kernel_spectrum(bank: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(O, h, w//2+1) conjugate spectrum of the (O, 1, k, k) kernels embedded around the origin, so that
    ``irfft2(rfft2(x) * S)`` is the circular cross-correlation that ``F.conv2d`` computes."""
    o, _, kh, kw = bank.shape
    emb = torch.zeros(o, h, w, dtype=bank.dtype, device=bank.device)
    emb[:, :kh, :kw] = bank[:, 0]
    emb = torch.roll(emb, (-(kh // 2), -(kw // 2)), dims=(1, 2))
    return torch.fft.rfft2(emb).conj()


class _SpectrumCache:
    """Kernel spectra per (bank, FFT size, dtype); the banks are frozen buffers, so they never go stale."""

    def __init__(self):
        self._d: dict = {}

    def get(self, name: str, bank: torch.Tensor, h: int, w: int) -> torch.Tensor:
        key = (name, h, w, bank.dtype, bank.device)
        s = self._d.get(key)
        if s is None:
            s = self._d[key] = _kernel_spectrum(bank, h, w)
        return s


def _fft_filter(x: torch.Tensor, banks: list[tuple[str, torch.Tensor]], pad: int, mode: str,
                cache: _SpectrumCache) -> list[torch.Tensor]:
    """Filter every channel of ``x`` (B, C, H, W) with every bank (O, 1, k, k) (k <= 2 pad + 1) through
    one FFT: returns, per bank, (B, C * O, H, W) ordered channel-major (channel 0's O responses first), the
    same values as ``F.conv2d(pad2d(x, k//2, k//2, mode), bank)`` per channel.

    Circular mode transforms the image as it is. Reflection pads by ``pad`` on every side (plus a few
    reflected pixels to reach a fast FFT size), so the circular wrap of the transform never reaches the
    pixels that are kept.
    """
    b, c, h, w = x.shape
    if mode == "circular":
        xp, oy, ox = x, 0, 0
    else:
        hh, ww = _nice(h + 2 * pad), _nice(w + 2 * pad)
        xp = F.pad(x, (pad, ww - w - pad, pad, hh - h - pad), mode="reflect")
        oy, ox = pad, pad
    hp, wp = xp.shape[-2:]
    spec = torch.fft.rfft2(xp)  # (B, C, hp, wp//2+1)
    out = []
    for name, bank in banks:
        s = cache.get(name, bank.to(x.dtype), hp, wp)  # (O, hp, wp//2+1)
        r = torch.fft.irfft2(spec.unsqueeze(2) * s, s=(hp, wp))  # (B, C, O, hp, wp)
        out.append(r[..., oy:oy + h, ox:ox + w].reshape(b, c * bank.shape[0], h, w))
    return out


def _energy(r: torch.Tensor) -> torch.Tensor:
    """Even/odd pairs (B, 2K, H, W) -> local energy (B, K, H, W) = sqrt(even^2 + odd^2)."""
    return torch.sqrt(r.unflatten(1, (-1, 2)).square().sum(2) + 1e-8)  # no strided slices: a cheap backward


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
        filtering: how the Gabor responses are computed, all with the same values up to float rounding:
            ``"fft"`` (the default: levels of side >= :data:`FFT_MIN_SIDE` through one FFT, direct
            convolution below), ``"separable"`` (each oriented Gabor pair is a complex separable kernel:
            two thin 1-D passes per band, :func:`_separable_gabor`) or ``"direct"`` (2-D convolutions).
            Selectable so that ``scripts/bench_speed.py --levers`` can time each on the machine at hand.
    """

    name = "filterbank"
    #: The pyramid stops before pooling a level whose smaller side is below this.
    MIN_SIDE = 12

    def __init__(self, levels: int = 4, texture_weight: float = 3.0, colour_weight: float = 3.0,
                 norm_sigma: float = 8.0, padding: str = "reflect", orientations: int = 4,
                 lum_bands: Sequence[tuple[int, float, float]] = _LUM_BANDS,
                 opp_bands: Sequence[tuple[int, float, float]] = _OPP_BANDS, moments: bool = True,
                 stat_scale: float = 0.55, filtering: str = "fft"):
        super().__init__()
        if filtering not in FILTERINGS:
            raise ValueError(f"filtering must be one of {FILTERINGS}, got {filtering!r}")
        self.filtering = filtering
        self._spectra = _SpectrumCache()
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
        for names, prefix, bands in ((self._lum, "g_lum", lum_bands), (self._opp, "g_opp", opp_bands)):
            for i, (k, sg, wl) in enumerate(bands):
                args = (int(k), float(sg), float(wl), orientations)
                self.register_buffer(f"{prefix}{i}", _gabor_bank(*args), persistent=False)
                wh, wv = _separable_gabor(*args)
                self.register_buffer(f"{prefix}{i}_h", wh, persistent=False)
                self.register_buffer(f"{prefix}{i}_v", wv, persistent=False)
                names.append(f"{prefix}{i}")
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
        return [self._level_features(x) for x in pyramid(x, self.levels, self.MIN_SIDE)]

    def _level_features(self, x: torch.Tensor) -> torch.Tensor:
        """The (B, C, H, W) feature channels of one pyramid level ``x`` (display values in [0, 1])."""
        lum = x.mean(1, keepdim=True)
        chrom = x[:, :2] / (x.sum(1, keepdim=True) + 0.03)
        resp = [lum, chrom * self.kc]
        ln = lum / (_local_mean(lum, self.norm_sigma, self.padding) + 0.02)
        resp += [_energy(r) * self.kt for r in self._filter(ln, self._lum)]
        if self._opp:
            opp = pointwise_conv((x - self.mean) / self.std, self.opp)
            # channel-major (both opponent channels' even/odd pairs in turn): one energy per band
            resp += [_energy(r) * self.kt for r in self._filter(opp, self._opp)]
        return torch.cat(resp, 1)

    def _filter(self, x: torch.Tensor, names: list[str]) -> list[torch.Tensor]:
        """Gabor responses of every channel of ``x`` for the banks ``names``, per bank (B, C * 2O, H, W)
        channel-major, computed as :attr:`filtering` says (same values every way)."""
        if self.filtering == "separable":
            return _separable_filter(x, [(getattr(self, f"{n}_h"), getattr(self, f"{n}_v")) for n in names],
                                     self.padding)
        banks = [(n, getattr(self, n)) for n in names]
        if self.filtering == "fft" and min(x.shape[-2:]) >= FFT_MIN_SIDE:
            pad = max(b.shape[-1] // 2 for _, b in banks)
            return _fft_filter(x, banks, pad, self.padding, self._spectra)
        c = x.shape[1]
        return [F.conv2d(pad2d(x, b.shape[-1] // 2, b.shape[-1] // 2, self.padding), b.repeat(c, 1, 1, 1), groups=c)
                for _, b in banks]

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
        return torch.cat([self._level_stats(f) for f in self(x)], 1) * self.stat_scale

    def _level_stats(self, f: torch.Tensor) -> torch.Tensor:
        """(B, C^2 + 2C): the weighted Gram entries, channel means and standard deviations of one level."""
        g, mu = gram_and_mean(f)
        # the variance from the Gram diagonal (mean square - squared mean): no further full-size pass
        sd = torch.sqrt((torch.diagonal(g, dim1=1, dim2=2) - mu.square()).clamp_min(0.0) + 1e-8)
        sw = _STAT_WEIGHTS
        return torch.cat([(g * self.gram_weight.to(f.dtype)).flatten(1), mu * sw["mean"], sd * sw["std"]], 1)

    def style_statistics(self, img: torch.Tensor, scales: Sequence[float]) -> torch.Tensor:
        """The style vector over ``scales`` with one shared pyramid when every rescale is a halving.

        A rescale by 2^-k then meets the same 2x2 average pyramid as the full image from its level k on, so
        each distinct level is filtered once and its statistics are repeated where every rescale reaches it:
        the vector has the layout and length of the general path (one pyramid per rescale), so vectors of
        either path compare. The rescale itself is the 2x2 mean of the pyramid here instead of an
        antialiased bilinear resize. Other scales, sizes not divisible by the deepest halving, or
        ``moments=False`` take the general path.
        """
        check_shape(img, "B,3,H,W", "feature extractor input")
        h, w = img.shape[-2:]
        ks = [round(-math.log2(s)) if s > 0 else -1 for s in scales]
        if (not self.moments or any(k < 0 or 2.0 ** -k != s for k, s in zip(ks, scales))
                or h % 2 ** max(ks) or w % 2 ** max(ks)):
            return super().style_statistics(img, scales)
        # (rescale, level) -> shared level k + level, in the general path's order
        order = [k + lev for k in ks for lev in range(pyramid_depth(min(h, w) >> k, self.levels, self.MIN_SIDE))]
        x = img.to(self.mean.dtype).clamp(0.0, 1.0)
        stats = {}
        for lev in range(max(order) + 1):
            if lev:
                x = F.avg_pool2d(x, 2)
            if lev in order:
                stats[lev] = self._level_stats(self._level_features(x))
        return torch.cat([stats[lev] for lev in order], 1) * self.stat_scale
