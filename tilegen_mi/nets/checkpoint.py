"""Safetensors checkpoints (never pickles) and loading of shipped generators.

Two formats:

* **Generator file** ``<name>.safetensors`` (+ ``<name>.json`` sidecar): the EMA generator's state dict,
  with the metadata JSON (architecture config, class, training progress) also embedded in the safetensors
  header under the key ``"tilegen"``. Shipped models live in ``tilegen_mi/weights/<class>.safetensors``.
* **Training checkpoint** ``checkpoint.safetensors`` (+ ``checkpoint.json``): G, G_ema, D, both Adam states,
  and the RNG states (torch, the training generator, numpy, python) needed to resume bit-exactly.

All writes are atomic (:func:`tilegen_mi.atomic.atomic_path`).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from ..errors import InputError, InputFileNotFound
from ..atomic import atomic_path
from ..paths import weights_dir
from ..jsonio import json_default, write_json

META_KEY = "tilegen"
FORMAT = "tilegen_mi.generator.v1"


# ------------------------------------------------------------------------------------------------
# low-level safetensors helpers
# ------------------------------------------------------------------------------------------------
def save_tensors(path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Atomically write ``tensors`` with ``meta`` (JSON) embedded in the header, plus a ``.json`` sidecar."""
    from safetensors.torch import save_file

    path = Path(path)
    clean = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(clean, str(tmp), metadata={META_KEY: json.dumps(meta, default=json_default)})
        os.chmod(tmp, 0o644)
    write_json(path.with_suffix(".json"), meta)


def load_tensors(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a file written by :func:`save_tensors` -> (tensors, meta)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise InputFileNotFound(f"{path}: no such checkpoint file; check the path or train one with `tilegen train`")
    try:
        out = {}
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            for k in f.keys():
                out[k] = f.get_tensor(k)
    except Exception as e:  # corrupt / not safetensors
        raise InputError(f"{path}: not a readable safetensors file ({e}); re-export or re-download it") from e
    meta: dict = {}
    if META_KEY in header:
        try:
            meta = json.loads(header[META_KEY])
        except ValueError as e:
            raise InputError(f"{path}: metadata is not valid JSON ({e}); re-export or re-download it") from e
    elif path.with_suffix(".json").is_file():
        meta = json.loads(path.with_suffix(".json").read_text())
    return out, meta


def prefixed(prefix: str, sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v for k, v in sd.items()}


def unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    p = prefix + "."
    return {k[len(p):]: v for k, v in tensors.items() if k.startswith(p)}


# ------------------------------------------------------------------------------------------------
# optimiser and RNG state <-> tensors + JSON
# ------------------------------------------------------------------------------------------------
def optimizer_to_tensors(opt: torch.optim.Optimizer, prefix: str) -> tuple[dict, dict]:
    """Flatten an optimiser state dict into tensors (by parameter index) and JSON-able metadata."""
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"{prefix}.{idx}.{k}"] = v
            else:
                scalars[f"{idx}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def optimizer_from_tensors(opt: torch.optim.Optimizer, prefix: str, tensors: dict, meta: dict) -> None:
    state: dict[int, dict] = {}
    p = prefix + "."
    for k, v in tensors.items():
        if k.startswith(p):
            idx, name = k[len(p):].split(".", 1)
            state.setdefault(int(idx), {})[name] = v.clone()
    for k, v in meta.get("scalars", {}).items():
        idx, name = k.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def rng_to_tensors(gen: torch.Generator | None) -> tuple[dict, dict]:
    """Capture torch / training-generator / numpy / python RNG states."""
    import random

    import numpy as np

    tensors = {"rng.torch": torch.get_rng_state()}
    if gen is not None:
        tensors["rng.gen"] = gen.get_state()
    np_state = np.random.get_state()
    tensors["rng.numpy"] = torch.from_numpy(np.asarray(np_state[1], dtype=np.int64))
    py = random.getstate()
    meta = {"numpy": [np_state[0], int(np_state[2]), int(np_state[3]), float(np_state[4])],
            "python": [py[0], list(py[1]), py[2]]}
    return tensors, meta


def rng_from_tensors(tensors: dict, meta: dict, gen: torch.Generator | None) -> None:
    import random

    import numpy as np

    torch.set_rng_state(tensors["rng.torch"])
    if gen is not None and "rng.gen" in tensors:
        gen.set_state(tensors["rng.gen"])
    n = meta["numpy"]
    np.random.set_state((n[0], tensors["rng.numpy"].numpy().astype(np.uint32), n[1], n[2], n[3]))
    p = meta["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


# ------------------------------------------------------------------------------------------------
# generators
# ------------------------------------------------------------------------------------------------
def save_generator(path: str | os.PathLike, G, extra: dict | None = None) -> dict:
    """Write ``G``'s state dict + metadata (config, format) to ``path`` (.safetensors) and ``.json``."""
    meta = {"format": FORMAT, "config": G.cfg.to_dict(), "material_class": G.cfg.material_class,
            "num_ws": G.num_ws}
    meta.update(extra or {})
    save_tensors(path, G.state_dict(), meta)
    return meta


def generator_from_tensors(tensors: dict, meta: dict, source: str = "checkpoint"):
    from .generator import GeneratorConfig, TileGenerator

    if "config" not in meta:
        raise InputError(f"{source}: metadata has no 'config'; it is not a tilegen generator file")
    try:
        G = TileGenerator(GeneratorConfig.from_dict(meta["config"]))
        missing, unexpected = G.load_state_dict(tensors, strict=False)
    except (TypeError, ValueError, KeyError, RuntimeError) as e:  # a config or weights from elsewhere
        raise InputError(f"{source}: config and weights do not make a tilegen generator ({e}); re-export "
                         f"or re-download it") from e
    if missing or unexpected:
        raise InputError(f"{source}: weights do not match the stored config (missing {missing[:4]}, "
                         f"unexpected {unexpected[:4]})")
    return G.eval().requires_grad_(False)


def _is_path(name: str) -> bool:
    """Whether a model argument names a path (it has a path separator or a ``.safetensors`` suffix) rather than
    a shipped model (a bare class name)."""
    return "/" in name or os.sep in name or name.endswith(".safetensors") or os.path.isabs(name)


def resolve_generator_path(name_or_path: str | os.PathLike) -> Path:
    """The one rule that turns a model argument into a file.

    * A bare name (no path separator, no ``.safetensors``) is a shipped model:
      ``weights_dir()/<name>.safetensors``. A folder or file of that name in the working directory is never
      picked up (write ``./stone`` to mean it).
    * A path to a file is used as is; a run folder resolves to its ``G_ema.safetensors`` (or
      ``checkpoint.safetensors``).

    Raises:
        InputFileNotFound: naming what is missing and how to get it.
    """
    if isinstance(name_or_path, Path) or _is_path(str(name_or_path)):
        p = Path(name_or_path)
        if p.is_dir():
            for cand in ("G_ema.safetensors", "checkpoint.safetensors"):
                if (p / cand).is_file():
                    return p / cand
            raise InputFileNotFound(f"{p}: folder has no G_ema.safetensors or checkpoint.safetensors; pass a "
                                    f"training run folder, a generator file or a class name")
        if not p.is_file():
            raise InputFileNotFound(f"{p}: no such generator file; check the path or pass a class name")
        return p
    name = str(name_or_path)
    cand = weights_dir() / f"{name}.safetensors"
    if not cand.is_file():
        have = sorted(q.stem for q in weights_dir().glob("*.safetensors")) if weights_dir().is_dir() else []
        raise InputFileNotFound(
            f"no shipped generator {name!r}: {cand} is missing (shipped: {have or 'none'}); pass a class name, "
            f"a path such as ./{name}/ or a .safetensors file (or --generator PATH), train one with `tilegen train {name} --procedural "
            f"--out runs/{name}`, or reinstall tilegen_mi (`tilegen doctor` checks the weights)")
    return cand


def load_generator(name_or_path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[Any, dict]:
    """Load a generator by class name (shipped weights, no download), file path or run folder.

    Args:
        name_or_path: ``"tile"``, ``"leather"``, ``"stone"``, ``"metal"`` (looked up in
            ``tilegen_mi/weights/``), a ``.safetensors`` generator/training checkpoint, or a run folder.
        device: torch device for the returned model.

    Returns:
        (G, meta): a frozen :class:`~tilegen_mi.nets.generator.TileGenerator` in eval mode, and its metadata
        dict (``config``, ``material_class``, training progress, ...). ``G.source`` records where it came
        from: ``{"path", "name" (as asked for), "kimg" (training progress, or None), "sha256" (of the file)}``.

    Raises:
        FileNotFoundError: unknown class / missing file (the message says how to produce it).
        ValueError: the file is not a tilegen generator.
    """
    path = resolve_generator_path(name_or_path)
    tensors, meta = load_tensors(path)
    if meta.get("format") == "tilegen_mi.train.v1":  # a training checkpoint: use the EMA generator
        tensors = unprefixed("G_ema", tensors)
        if "G_config" not in meta:
            raise InputError(f"{path}: training checkpoint without G_config; pass the run's G_ema.safetensors")
        meta = dict(meta, config=meta["G_config"])
    G = generator_from_tensors(tensors, meta, str(path)).to(device)
    meta = dict(meta, path=str(path))
    G.source = {"path": str(path), "name": str(name_or_path), "kimg": meta.get("kimg"), "sha256": file_sha256(path)}
    return G, meta


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def export_generator(run_dir: str | os.PathLike, out_path: str | os.PathLike | None = None,
                     expect_class: str | None = None) -> Path:
    """Copy a run's EMA generator into a shippable generator file (default ``weights_dir()/<class>``).

    Reads ``RUN/G_ema.safetensors`` (written with every checkpoint; ``run_dir`` may also name one generator
    file, e.g. a snapshot), re-saves it with its training progress in the metadata and returns the written path.
    """
    import datetime

    run_dir = Path(run_dir)
    G, meta = load_generator(run_dir)
    cls = G.cfg.material_class
    if expect_class is not None and cls != expect_class:
        raise InputError(f"{run_dir} holds a {cls!r} generator, not {expect_class!r}")
    if out_path is None:
        if not cls:
            raise InputError(f"{run_dir}: generator has no material class; pass an output path")
        out_path = weights_dir() / f"{cls}.safetensors"
    training = meta.get("training", {})
    source = run_dir.name if run_dir.is_dir() else f"{run_dir.parent.name}/{run_dir.name}"  # a run or a snapshot
    extra = {"kimg": meta.get("kimg"), "iteration": meta.get("iteration"), "source_run": source,
             "exported": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
             "training": {k: training.get(k) for k in ("res", "batch", "lr", "r1_gamma", "shift_weight", "ema_kimg",
                                                       "cache_size", "seed", "procedural", "data", "r1_every",
                                                       "feature_scale", "feature_scale_jitter", "recipe_changes")
                          if k in training}}
    if "post_training" in meta:  # e.g. an average of snapshots (scripts/average_generators.py)
        extra["post_training"] = meta["post_training"]
    save_generator(out_path, G, extra)
    return Path(out_path)


def model_target(name: str, generator: str | os.PathLike | None = None) -> str | Path:
    """What :func:`load_model` loads for ``name`` and ``generator`` (before :func:`resolve_generator_path`):
    ``name`` without ``generator``; else the generator, or its ``<name>`` model when it is a folder of
    per-class models.

    Raises:
        InputFileNotFound: a folder of per-class models without one for ``name``.
    """
    if not generator:
        return name
    g = Path(generator)
    if g.is_dir() and not any((g / c).is_file() for c in ("G_ema.safetensors", "checkpoint.safetensors")):
        inside = [g / f"{name}.safetensors", g / name]
        found = next((c for c in inside if c.exists()), None)
        if found is None:
            raise InputFileNotFound(f"{g}: no generator for {name!r} ({name}.safetensors, {name}/G_ema.safetensors "
                                    f"or a run folder {name}/); pass a generator file or run folder")
        return found
    return g


def model_file(name: str, generator: str | os.PathLike | None = None) -> Path:
    """The file :func:`load_model` reads for ``name`` and ``generator`` (nothing is loaded; its
    :func:`file_sha256` is the ``sha256`` the loaded generator records)."""
    return resolve_generator_path(model_target(name, generator))


def load_model(name: str, generator: str | os.PathLike | None = None):
    """The generator of every command and of :func:`tilegen_mi.capture.capture`: the one model resolver.

    Args:
        name: a class name (the shipped model, see :func:`resolve_generator_path`) or a model path.
        generator: an explicit generator (``--generator``): a file, a run folder, or a folder holding one
            model per class (``<name>.safetensors``, ``<name>/G_ema.safetensors`` or a run folder ``<name>/``).

    Returns:
        (G, meta) as :func:`load_generator`; ``G.source["name"]`` is ``name``.
    """
    target = model_target(name, generator)
    try:
        G, meta = load_generator(target)
    except InputFileNotFound:
        raise
    except FileNotFoundError as e:
        raise InputFileNotFound(str(e)) from None
    G.source["name"] = name
    return G, meta
