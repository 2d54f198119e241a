"""Style features: frozen image-feature extractors, Gram matrices and the style distance used by capture.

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

Modules: :mod:`.base` (the extractor base class, Gram matrices, style vector and distance),
:mod:`.filterbank`, :mod:`.random` and :mod:`.vgg` (the extractors); this module holds the registry
:func:`get_extractor`.
"""
from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError
from .base import DEFAULT_SCALES, FeatureExtractor, gram_and_mean, gram_matrices, style_distance, style_distance_to, style_features
from .filterbank import FilterBank
from .random import RandomMultiscale
from .vgg import VGG19_POOL_INDICES, VGG19_WEIGHTS_ENV, VGG19Features, load_state_dict_file

#: The weight-free extractor used when no VGG19 weights are configured (chosen by measurement).
DEFAULT_EXTRACTOR = "filterbank"
#: Extractors that need no weights, by name.
_WEIGHT_FREE = {
    "vgg19-random": lambda: VGG19Features(random_seed=0),
    "random-multiscale": RandomMultiscale,
    "filterbank": FilterBank,
    "filterbank-v1": FilterBank.v1,
}
EXTRACTORS = ("default", "vgg19", *_WEIGHT_FREE)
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
        InputError: unknown name, ``"vgg19"`` without weights, or an unusable weights file.
        InputFileNotFound: a weights path that does not exist.
    """
    if weights is None and name in ("default", "vgg19"):
        env = os.environ.get(VGG19_WEIGHTS_ENV)
        weights = env if env else None
    if name == "default":
        name = "vgg19" if weights is not None else DEFAULT_EXTRACTOR
    if name not in EXTRACTORS:
        raise InputError(f"unknown feature extractor {name!r}; choose one of {EXTRACTORS}")
    if name == "vgg19" and weights is None:
        raise InputError(f"the 'vgg19' extractor needs local weights: pass --vgg-weights FILE or set "
                         f"{VGG19_WEIGHTS_ENV} (torchvision vgg19 state dict, .pth or .safetensors); "
                         f"weight-free choices: {', '.join(repr(n) for n in _WEIGHT_FREE)}")
    key = (name, str(Path(weights).resolve()) if isinstance(weights, (str, os.PathLike)) else id(weights))
    if key in _CACHE:
        return _CACHE[key]
    if name == "vgg19":
        net = VGG19Features()
        if isinstance(weights, dict):
            net.load_torchvision_state_dict(weights, "given state dict")
        else:
            net.load_torchvision_state_dict(load_state_dict_file(weights), str(weights))
    else:
        net = _WEIGHT_FREE[name]()
    net.freeze()
    if not isinstance(weights, dict):
        _CACHE[key] = net
    return net


__all__ = [
    "DEFAULT_EXTRACTOR", "DEFAULT_SCALES", "EXTRACTORS", "VGG19_WEIGHTS_ENV", "VGG19_POOL_INDICES",
    "FeatureExtractor", "VGG19Features", "RandomMultiscale", "FilterBank", "get_extractor", "gram_and_mean", "gram_matrices",
    "style_features", "style_distance", "style_distance_to", "load_state_dict_file",
]
