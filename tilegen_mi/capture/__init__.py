"""Capture: a tileable material from one flash photograph by inverse rendering (paper section 4).

* :mod:`.options` — :class:`CaptureOptions` (with ``validate``) and :class:`CaptureResult`.
* :mod:`.inputs` — photo/pattern files to checked tensors (:func:`load_inputs`), the pattern-size rule.
* :mod:`.params` — the two parametrisations: the generator's W+ and noise, or per-pixel maps.
* :mod:`.losses` — the capture loss (style + 0.1 x L1 of 16x16 downsamples).
* :mod:`.start` — the starting latent (``--init``: w_avg, a random latent, the embedding fit, the best of
  several, a race of two).
* :mod:`.loop` — :func:`capture` (the optimisation), :func:`periodicity_error`.
* :mod:`.target` — photo-like targets rendered from procedural materials.
* :mod:`.report` — loss plot, ``report.html`` and the capture folder.
* :mod:`.cli` — ``tilegen capture``.

The style features are :mod:`tilegen_mi.features`.
"""
import importlib

# public name -> module (loaded on first use: the capture loop pulls in the generator and the renderers)
_PUBLIC = {
    "CaptureOptions": "options", "CaptureResult": "options", "METHODS": "options", "INITS": "options",
    "RENDERERS": "options", "CLASS_INIT": "options", "CLASS_REGION_WEIGHT": "options",
    "load_inputs": "inputs", "check_inputs": "inputs", "pattern_multiple": "inputs",
    "CaptureLoss": "losses",
    "capture": "loop", "embed_neutral": "start", "initial_height_scale": "loop",
    "initial_ws": "start", "select_start": "start", "make_renderer": "loop", "periodicity_error": "loop",
}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name in _PUBLIC:
        return getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
