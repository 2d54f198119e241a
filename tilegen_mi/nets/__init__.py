"""Tileable StyleGAN2 generator and discriminator for SVBRDF maps (paper §3).

Public API:
    TileGenerator, GeneratorConfig: the generator (see :mod:`tilegen_mi.nets.generator`).
    TileDiscriminator, DiscriminatorConfig: the residual discriminator.
    load_generator(class_name_or_path) -> (G, meta): shipped weights by class name, no download.
    save_generator(path, G, extra=None): write a generator file (safetensors + JSON).

Modules: :mod:`.ops` (tileable ops), :mod:`.generator`, :mod:`.encoder` (the pattern encoder), :mod:`.phase`
(phase alignment), :mod:`.discriminator`, :mod:`.checkpoint`, :mod:`.tiled` (tiled synthesis), :mod:`.memory`
(its memory model).
"""
from .checkpoint import file_sha256, load_generator, load_model, model_file, save_generator
from .discriminator import DiscriminatorConfig, TileDiscriminator
from .generator import GeneratorConfig, TileGenerator

__all__ = ["TileGenerator", "GeneratorConfig", "TileDiscriminator", "DiscriminatorConfig", "load_generator", "load_model",
           "save_generator", "model_file", "file_sha256"]
