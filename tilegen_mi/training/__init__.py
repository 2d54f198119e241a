"""Training of the tileable (conditional or unconditional) SVBRDF generator: ``tilegen train``.

Modules, in the order they build on each other:

* :mod:`~tilegen_mi.training.options`: :class:`TrainingOptions` (every option with its default, checks,
  ``options.json``) and the resume rules;
* :mod:`~tilegen_mi.training.bank`: :class:`MapBank`, the in-memory training set, and :func:`build_bank`;
* :mod:`~tilegen_mi.training.distributed`: torchrun set-up, device choice, gradient all-reduce;
* :mod:`~tilegen_mi.training.trainer`: :class:`Trainer` (models, one G+D iteration, EMA, checkpoints);
* :mod:`~tilegen_mi.training.loop`: :func:`train` (the loop, stats, snapshots, time limits, signals);
* :mod:`~tilegen_mi.training.cli`: the ``tilegen train`` command.

``--resume`` continues bit-exactly where the last checkpoint left off (single process). Multi-process data
parallel training works with ``torchrun --nproc_per_node N -m tilegen_mi train ...`` (gradients are averaged
with all-reduce; rank 0 writes the run folder).

>>> from tilegen_mi import training
>>> opts = training.TrainingOptions.for_class("stone", procedural=True, res=32, batch=4)
>>> opts.start_res, opts.out_channels
(4, 5)
"""
from .bank import MapBank, build_bank
from .loop import train
from .options import RESUME_OVERRIDABLE, RESUME_RECIPE, TrainingOptions, load_options, resolve_options
from .trainer import Trainer, build_models

__all__ = ["TrainingOptions", "resolve_options", "load_options", "RESUME_OVERRIDABLE", "RESUME_RECIPE",
           "MapBank", "build_bank", "Trainer", "build_models", "train"]
