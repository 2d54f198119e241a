"""Tileable (wrap-around) building blocks for the StyleGAN2-style generator and discriminator.

Every spatial operation here treats its input as one period of an infinite periodic signal:
convolutions pad circularly, upsampling interpolates across the wrap-around border and downsampling is
a circularly padded stride-2 convolution or a 2x2 average pool. Consequently

* a periodic input gives an exactly periodic output (no layer can tell where the image border is), and
* shifting the input by ``s`` pixels shifts the output by ``s * scale`` pixels for every ``s`` that is a
  multiple of the accumulated stride (exact shift equivariance up to float rounding).

All tensors are (B, C, H, W) float; H and W must be even wherever a downsampling op is applied.
"""
from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..periodic import circular_pad

LRELU_GAIN = math.sqrt(2.0)


# ------------------------------------------------------------------------------------------------
# functional helpers
# ------------------------------------------------------------------------------------------------
#: Per-axis weights of periodic bilinear 2x upsampling as a stride-2 transposed convolution: output 2i gets
#: 0.25 x[i-1] + 0.75 x[i], output 2i+1 gets 0.75 x[i] + 0.25 x[i+1].
_BILINEAR_2X = (0.25, 0.75, 0.75, 0.25)
_UP_KERNELS: dict = {}


def _bilinear_kernel(channels: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The (C, 1, 4, 4) depthwise kernel of :func:`upsample2x` (cached per channels, dtype and device)."""
    key = (channels, dtype, device)
    k = _UP_KERNELS.get(key)
    if k is None:
        a = torch.tensor(_BILINEAR_2X, dtype=dtype, device=device)
        k = _UP_KERNELS[key] = (a[:, None] * a[None, :]).expand(channels, 1, 4, 4).contiguous()
    return k


def upsample2x(x: torch.Tensor, border: int = 0) -> torch.Tensor:
    """Periodic bilinear 2x upsampling with pixel-centred sampling (no phase offset).

    ``out[2i] = 0.75 x[i] + 0.25 x[i-1]`` and ``out[2i+1] = 0.75 x[i] + 0.25 x[i+1]`` with indices taken
    modulo the size, along rows and columns. This equals ``F.interpolate(..., mode='bilinear',
    align_corners=False)`` applied to the infinite periodic signal, so a shift of ``s`` input pixels becomes
    exactly ``2 s`` output pixels. Computed as a depthwise stride-2 transposed convolution of the input
    padded by one wrapped pixel (on CPU cheaper forward and backward than ``F.interpolate``).

    Args:
        x: (B, C, H, W).
        border: 0 or 1: also return that many wrapped pixels around the result, the same values as
            ``circular_pad(upsample2x(x), border)`` without a separate padding pass (a 3x3 convolution's input).

    Returns:
        (B, C, 2H + 2 border, 2W + 2 border).
    """
    if border not in (0, 1):
        raise ValueError(f"upsample2x: border must be 0 or 1, got {border}")
    c = x.shape[1]
    y = F.conv_transpose2d(circular_pad(x, 1), _bilinear_kernel(c, x.dtype, x.device), stride=2, groups=c)
    k = 3 - border
    return y[..., k:-k, k:-k]


def pointwise_conv(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """1x1 convolution ``F.conv2d(x, weight)`` (no bias) as one matrix product: the same values, and on CPU
    many times cheaper forward and backward than the convolution routine for few channels.

    Args:
        x: (B, C_in, H, W).
        weight: (C_out, C_in, 1, 1) or (C_out, C_in).

    Returns:
        (B, C_out, H, W).
    """
    w = weight.reshape(weight.shape[0], -1)
    return torch.matmul(w, x.flatten(2)).unflatten(2, x.shape[2:])


def downsample2x(x: torch.Tensor) -> torch.Tensor:
    """2x2 average pooling (periodic for even sizes: each output pixel sees one aligned 2x2 cell)."""
    if x.shape[-1] % 2 or x.shape[-2] % 2:
        raise ValueError(f"downsample2x needs even H and W, got {tuple(x.shape[-2:])}")
    return F.avg_pool2d(x, 2)


def fused_lrelu(x: torch.Tensor, bias: torch.Tensor | None = None, slope: float = 0.2,
                gain: float = LRELU_GAIN) -> torch.Tensor:
    """Bias + leaky ReLU + gain (StyleGAN2's variance-preserving activation)."""
    if bias is not None:
        x = x + bias.view(1, -1, *([1] * (x.ndim - 2)))
    return F.leaky_relu(x, slope) * gain


# ------------------------------------------------------------------------------------------------
# equalised-learning-rate layers
# ------------------------------------------------------------------------------------------------
class EqualLinear(nn.Module):
    """Linear layer with equalised learning rate (weights ~ N(0, 1/lr_mul²), scaled at run time).

    Args:
        in_dim, out_dim: feature sizes.
        bias_init: initial bias value.
        lr_mul: learning-rate multiplier (0.01 for the mapping network).
        activation: apply :func:`fused_lrelu` when True.
    """

    def __init__(self, in_dim: int, out_dim: int, bias: bool = True, bias_init: float = 0.0,
                 lr_mul: float = 1.0, activation: bool = False):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(out_dim, in_dim) / lr_mul)
        self.bias = nn.Parameter(torch.full((out_dim,), float(bias_init))) if bias else None
        self.scale = lr_mul / math.sqrt(in_dim)
        self.lr_mul = lr_mul
        self.activation = activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = self.bias * self.lr_mul if self.bias is not None else None
        if self.activation:
            return fused_lrelu(F.linear(x, self.weight * self.scale), b)
        return F.linear(x, self.weight * self.scale, b)


class CircConv2d(nn.Module):
    """Equalised-lr convolution with circular padding (k odd) and optional stride 2.

    Args:
        in_ch, out_ch: channels.
        kernel: odd kernel size (1 or 3).
        stride: 1, or 2 for periodic downsampling (input H, W even).
        activation: bias + leaky ReLU + gain when True, plain bias otherwise.
    """

    def __init__(self, in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1, bias: bool = True,
                 activation: bool = True):
        super().__init__()
        if kernel % 2 != 1:
            raise ValueError("CircConv2d needs an odd kernel size")
        self.weight = nn.Parameter(torch.randn(out_ch, in_ch, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(out_ch)) if bias else None
        self.scale = 1.0 / math.sqrt(in_ch * kernel * kernel)
        self.pad = kernel // 2
        self.stride = stride
        self.activation = activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride == 2 and (x.shape[-1] % 2 or x.shape[-2] % 2):
            raise ValueError(f"stride-2 convolution needs even H and W, got {tuple(x.shape[-2:])}")
        y = F.conv2d(circular_pad(x, self.pad), self.weight * self.scale, stride=self.stride)
        if self.activation:
            return fused_lrelu(y, self.bias)
        return y if self.bias is None else y + self.bias.view(1, -1, 1, 1)


class ModulatedConv2d(nn.Module):
    """StyleGAN2 modulated convolution with circular padding.

    Implemented in the mathematically equivalent "non-fused" form: the input is scaled per channel by the
    style, convolved with the shared weight, and the output is scaled by the demodulation coefficients.
    This avoids per-sample grouped convolutions (faster on CPU).

    Args:
        in_ch, out_ch: channels.
        kernel: odd kernel size.
        w_dim: style-vector size.
        demodulate: normalise the per-sample effective weights (False for the ToMaps layers).
        upsample: apply :func:`upsample2x` before the convolution.
    """

    def __init__(self, in_ch: int, out_ch: int, kernel: int, w_dim: int, demodulate: bool = True,
                 upsample: bool = False):
        super().__init__()
        if upsample and kernel > 3:
            raise ValueError("an upsampling ModulatedConv2d needs kernel 1 or 3 (upsample2x gives a border of at most 1)")
        self.weight = nn.Parameter(torch.randn(out_ch, in_ch, kernel, kernel))
        self.scale = 1.0 / math.sqrt(in_ch * kernel * kernel)
        self.affine = EqualLinear(w_dim, in_ch, bias_init=1.0)
        self.demodulate = demodulate
        self.upsample = upsample
        self.pad = kernel // 2

    def forward(self, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        styles = self.affine(w)  # (B, in_ch)
        weight = self.weight * self.scale
        s = styles[:, :, None, None]
        if self.upsample:  # the convolution's wrapped border comes with the upsampling
            x = upsample2x(x, self.pad) * s
        else:
            x = circular_pad(x * s, self.pad)
        y = F.conv2d(x, weight) if self.pad else pointwise_conv(x, weight)
        if self.demodulate:  # in float32 also under bf16 autocast (a sum of squares over in_ch * k * k terms)
            s2 = styles.float().square()
            d = (weight.float().square().sum(dim=(2, 3))[None] * s2[:, None, :]).sum(dim=2)  # (B, out)
            y = y * torch.rsqrt(d + 1e-8)[:, :, None, None].to(y.dtype)
        return y


class NoiseInjection(nn.Module):
    """Adds ``weight * noise`` (noise (B, 1, H, W), shared by the channels), the learned weight initialised to 0:
    one scalar for the layer (StyleGAN2), or with ``channels`` one strength per feature channel (StyleGAN), so
    the layer can put grain into some features (e.g. those that make the height map) and keep it out of others."""

    def __init__(self, channels: int | None = None):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(()) if channels is None else torch.zeros(channels))

    def forward(self, x: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        if noise is None:
            return x
        if noise.shape[-2:] != x.shape[-2:]:
            raise ValueError(f"noise map of size {tuple(noise.shape[-2:])} does not match features "
                             f"{tuple(x.shape[-2:])}; use make_noise(batch, size) for the output size")
        w = self.weight if self.weight.ndim == 0 else self.weight.view(1, -1, 1, 1)
        return x + w * noise


class StyledConv(nn.Module):
    """Modulated 3x3 conv (optionally upsampling) + noise (strength per layer, or per channel with
    ``noise_per_channel``) + bias + leaky ReLU."""

    def __init__(self, in_ch: int, out_ch: int, w_dim: int, upsample: bool = False, noise_per_channel: bool = False):
        super().__init__()
        self.conv = ModulatedConv2d(in_ch, out_ch, 3, w_dim, demodulate=True, upsample=upsample)
        self.noise = NoiseInjection(out_ch if noise_per_channel else None)
        self.bias = nn.Parameter(torch.zeros(out_ch))

    def forward(self, x, w, noise=None):
        return fused_lrelu(self.noise(self.conv(x, w), noise), self.bias)


class ToMaps(nn.Module):
    """Modulated 1x1 conv without demodulation to the output channels, added to the upsampled skip."""

    def __init__(self, in_ch: int, out_ch: int, w_dim: int):
        super().__init__()
        self.conv = ModulatedConv2d(in_ch, out_ch, 1, w_dim, demodulate=False)
        self.bias = nn.Parameter(torch.zeros(out_ch))

    def forward(self, x, w, skip=None):
        y = self.conv(x, w) + self.bias.view(1, -1, 1, 1)
        if skip is not None:
            y = y + upsample2x(skip)
        return y


class ResDown(nn.Module):
    """Residual periodic downsampling block: conv3x3 -> conv3x3/stride 2, skip = avg-pool + 1x1 conv."""

    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv1 = CircConv2d(in_ch, in_ch, 3)
        self.conv2 = CircConv2d(in_ch, out_ch, 3, stride=2)
        self.skip = CircConv2d(in_ch, out_ch, 1, bias=False, activation=False)

    def forward(self, x):
        y = self.conv2(self.conv1(x))
        s = self.skip(downsample2x(x))
        return (y + s) * (1.0 / math.sqrt(2.0))


class PixelNorm(nn.Module):
    def forward(self, x):
        return x * torch.rsqrt(x.square().mean(dim=1, keepdim=True) + 1e-8)


class MinibatchStd(nn.Module):
    """Appends the mean (over features) minibatch standard deviation as one extra channel (group size g)."""

    def __init__(self, group: int = 4):
        super().__init__()
        self.group = group

    @staticmethod
    def group_size(group: int, batch: int) -> int:
        """The group size used on a batch: the largest divisor of ``batch`` that is at most ``group``."""
        g = min(group, batch)
        while batch % g:
            g -= 1
        return g

    def forward(self, x):
        b, c, h, w = x.shape
        g = self.group_size(self.group, b)
        y = x.reshape(g, -1, c, h, w)
        y = (y - y.mean(dim=0)).square().mean(dim=0).add(1e-8).sqrt()  # (B/g, C, H, W)
        y = y.mean(dim=(1, 2, 3)).reshape(-1, 1, 1, 1).repeat(g, 1, h, w)
        return torch.cat([x, y], dim=1)


class ConfigDict:
    """Mixin for network config dataclasses: JSON-friendly ``to_dict`` / ``from_dict`` (unknown keys ignored)."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
