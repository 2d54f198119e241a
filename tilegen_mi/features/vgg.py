"""VGG19 with the torchvision ``features`` layout and average pooling (``"vgg19"`` with a local weights file,
``"vgg19-random"`` with fixed-seed random weights)."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import torch
import torch.nn as nn

from ..errors import InputError, InputFileNotFound
from .base import FeatureExtractor

__all__ = ["VGG19_WEIGHTS_ENV", "VGG19_POOL_INDICES", "VGG19Features", "load_state_dict_file"]

#: Environment variable naming a local torchvision-layout VGG19 state dict (.pth or .safetensors).
VGG19_WEIGHTS_ENV = "TILEGEN_VGG19_WEIGHTS"

# torchvision's VGG19 configuration "E": channel counts, "M" = pooling.
_VGG19_CFG = (64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M",
              512, 512, 512, 512, "M")
#: Indices of the pooling layers in ``vgg19().features`` (pool1..pool5).
VGG19_POOL_INDICES = (4, 9, 18, 27, 36)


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
            InputError: naming ``source`` when keys are missing or shapes differ.
        """
        if not isinstance(state, dict):
            raise InputError(f"{source}: expected a state dict (mapping of tensor names), got {type(state).__name__}")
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
            raise InputError(
                f"{source}: not a torchvision VGG19 state dict; missing {len(missing)} keys such as "
                f"'features.{missing[0]}'. Save `torchvision.models.vgg19(weights=...).state_dict()`.")
        for k, v in picked.items():
            if tuple(v.shape) != tuple(own[k].shape):
                raise InputError(f"{source}: 'features.{k}' has shape {tuple(v.shape)}, expected "
                                 f"{tuple(own[k].shape)} (is this VGG19, not VGG16?)")
        self.features.load_state_dict({k: v.float() for k, v in picked.items()})
        return self


def load_state_dict_file(path: str | os.PathLike) -> dict:
    """Read a tensor state dict from ``.safetensors`` or ``.pth``/``.pt`` (``weights_only=True``: no
    arbitrary objects are unpickled).

    Raises:
        InputFileNotFound: if ``path`` does not exist.
        InputError: if the file cannot be parsed as a tensor state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileNotFound(f"VGG19 weights file not found: {path} (set --vgg-weights or "
                                f"{VGG19_WEIGHTS_ENV} to a torchvision vgg19 .pth or .safetensors)")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt file, pickled objects, ...
        # PyTorch's own message advises weights_only=False, i.e. running the file's code: never repeat that
        why = ("it holds pickled Python objects beyond tensors, which are never loaded (they could run code)"
               if "weights_only" in str(e) or "Unsupported global" in str(e) else
               f"{e.__class__.__name__}: {str(e).splitlines()[0] if str(e) else ''}")
        raise InputError(f"cannot read VGG19 weights {path}: {why}; pass a tensor state dict (torchvision's "
                         f"vgg19 .pth saved with torch.save(model.state_dict())) or a .safetensors file") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    return state
