"""Capture: a tileable material from one flash photograph by inverse rendering (paper section 4).

* :mod:`.features` — frozen feature extractors, Gram matrices and the style distance.
* :mod:`.losses` — the capture loss (style + 0.1 x L1 of 16x16 downsamples).
* :mod:`.optimize` — :func:`capture` (GAN W+N method and the per-pixel baseline).
* :mod:`.target` — photo-like targets rendered from procedural materials.
* :mod:`.report` — loss plot and ``report.html``.
* :mod:`.cli` — ``tilegen capture``.
"""
from .features import gram_matrices, get_extractor, style_distance  # noqa: F401

__all__ = ["get_extractor", "gram_matrices", "style_distance", "capture"]


def __getattr__(name):  # keep `import tilegen_mi.capture` light: the optimiser pulls in the renderers
    if name in ("capture", "CaptureResult", "CaptureOptions"):
        from . import optimize

        return getattr(optimize, name)
    raise AttributeError(name)
