"""The bad-input suite: every command and loader refuses bad input with one line and exit status 2.

Each case of :data:`CASES` runs a command (``tilegen ...`` argv) or a Python loader on prepared bad input and
asserts: the exit status (2 for user errors), one line on stderr naming the file or option and giving a fix,
no traceback, no signal, and no partial or lost output (nothing under the case's folder or the shared inputs
changes, no temp leftovers). The fast tests run the commands in-process (``tilegen_mi.cli.main``); the
``slow`` test runs every command case in its own ``python -m tilegen_mi`` process, as
``scripts/bad_input_table.py`` does for ``docs/bad_input.md``.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

#: words of which a message must hold one: the fix it suggests
HINT = re.compile(r"\b(use|choose|pass|check|re-\w+|remove|drop|fix|restore|start|give|rescale|train|"
                  r"downscale|free|draw|crop|resize|see|delete|make|regenerate|raise|replace|resume|must|expect\w*|needs?|"
                  r"create|write|instead|only|at least)\b", re.I)
TEMP_LEFTOVER = re.compile(r"\.(tmp|old|lock)$|^\.tilegen-probe")


# ------------------------------------------------------------------------------------------------
# inputs
# ------------------------------------------------------------------------------------------------
def _png_bytes(arr: np.ndarray) -> bytes:
    from tilegen_mi.maps.png import encode_png

    return encode_png(arr)


def _material(path: Path, n: int = 16, **json_changes) -> Path:
    from tilegen_mi.maps import Material, save_material

    g = torch.Generator().manual_seed(0)
    m = Material(albedo=torch.rand(1, 3, n, n, generator=g), height=torch.rand(1, 1, n, n, generator=g),
                 roughness=torch.rand(1, 1, n, n, generator=g), height_scale=2.0, material_class="stone")
    save_material(m, path, exr=False)
    if json_changes:
        f = path / "material.json"
        info = json.loads(f.read_text())
        info.update(json_changes)
        f.write_text(json.dumps(info))  # NaN is written as the NaN token, as other tools do
    return path


def build_inputs(a: Path) -> Path:
    """Write every bad (and the few good) inputs into ``a``; returns ``a``."""
    from tilegen_mi.maps import save_image
    from tilegen_mi.maps.exr import write_exr

    a.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    photo = rng.integers(60, 200, (256, 256, 3)).astype(np.uint8)
    (a / "photo.png").write_bytes(_png_bytes(photo))
    (a / "tiny.png").write_bytes(_png_bytes(photo[:1, :1]))
    (a / "empty.png").write_bytes(b"")
    (a / "text.png").write_text("not an image\n")
    good = (a / "photo.png").read_bytes()
    (a / "cut.png").write_bytes(good[: len(good) // 2])
    crc = bytearray(good)
    crc[40] ^= 0xFF
    (a / "crc.png").write_bytes(bytes(crc))
    (a / "folder.png").mkdir()
    write_exr(a / "nan.exr", {"R": np.full((8, 8), np.nan, np.float32), "G": np.zeros((8, 8), np.float32),
                              "B": np.zeros((8, 8), np.float32)})
    for name, value in (("black", 0.0), ("negative", -1.0)):
        write_exr(a / f"{name}.exr", {c: np.full((8, 8), value, np.float32) for c in "RGB"})
    yy, xx = np.mgrid[0:256, 0:256]
    bricks = ((yy % 32 > 3) & (xx % 32 > 3)).astype(np.float32)
    save_image(a / "bricks.png", bricks[..., None])
    save_image(a / "bricks_inverted.png", 1 - bricks[..., None])
    save_image(a / "bricks_wide.png", np.concatenate([bricks, bricks], 1)[..., None])
    save_image(a / "bricks_small.png", bricks[:128, :128, None])
    save_image(a / "bricks_384.png", np.tile(bricks, (2, 2))[:384, :384, None])
    save_image(a / "grey.png", np.full((256, 256, 1), 0.5, np.float32))
    (a / "bad.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all}")
    (a / "no_weights").mkdir()
    _material(a / "mat")
    bad_json = _material(a / "mat_badjson")
    (bad_json / "material.json").write_text("{ not json")
    _material(a / "mat_hs_str", height_scale="abc")
    _material(a / "mat_hs_nan", height_scale=float("nan"))
    _material(a / "mat_hs_neg", height_scale=-3.0)
    _material(a / "mat_hs_huge", height_scale=1e9)
    _material(a / "mat_class", **{"class": "wood"})
    _material(a / "mat_meta", meta=[1, 2])
    (_material(a / "mat_noheight") / "height.png").unlink()
    sizes = _material(a / "mat_sizes")
    (sizes / "roughness.png").write_bytes(_png_bytes(np.zeros((8, 8, 1), np.uint8)))
    exr = _material(a / "mat_exr_range")
    ch = {k: np.full((16, 16), 0.5, np.float32) for k in ("albedo.G", "albedo.B", "height", "roughness")}
    write_exr(exr / "maps.exr", {"albedo.R": np.full((16, 16), 5.0, np.float32), **ch})
    # datasets
    from tilegen_mi.data.cli import write_dataset

    write_dataset("tile", 2, 16, 0, a / "ds_tile", sheet=False)
    (a / "ds_empty").mkdir()
    (a / "ds_empty" / "manifest.json").write_text(json.dumps({"class": "stone", "files": [], "seeds": []}))
    (a / "ds_missing").mkdir()
    (a / "ds_missing" / "manifest.json").write_text(json.dumps({"class": "stone", "files": ["000000.npz"],
                                                                "seeds": [0], "res": 16}))
    (a / "ds_corrupt").mkdir()
    (a / "ds_corrupt" / "manifest.json").write_text(json.dumps({"class": "stone", "files": ["000000.npz"],
                                                                "seeds": [0], "res": 16}))
    (a / "ds_corrupt" / "000000.npz").write_bytes(b"PK\x03\x04 broken")
    (a / "a_file.txt").write_text("in the way\n")
    (a / "foreign").mkdir()
    (a / "foreign" / "thesis.tex").write_text("unrelated\n")
    (a / "scene_bad.xml").write_text("<scene version='3.0.0'><shape type='nosuchshape'/></scene>")
    _marker_crops(a)
    return a


def _marker_crops(a: Path) -> None:
    """Scans of parts of the shipped marker sheet: two markers only, and the left half (the sample square cut)."""
    from PIL import Image

    from tilegen_mi.rectify.sheet import shipped_sheet

    page = Image.open(shipped_sheet(".png")).convert("L")
    mm = page.width / 210.0
    for name, (x0, y0, x1, y1), scale in (("two_markers.png", (28, 62, 72, 84), 2), ("half_sheet.png",
                                                                                   (0, 55, 100, 225), 3)):
        crop = page.crop(tuple(int(round(v * mm)) for v in (x0, y0, x1, y1)))
        crop.resize((crop.width // scale, crop.height // scale), Image.LANCZOS).convert("RGB").save(a / name)


def _dataset_out(t: Path, manifest) -> None:
    (t / "ds").mkdir()
    (t / "ds" / "manifest.json").write_text(manifest if isinstance(manifest, str) else json.dumps(manifest))


def _run_out(t: Path, options: Optional[dict] = None, checkpoint: bool = False) -> None:
    r = t / "run"
    r.mkdir()
    if options is not None:
        (r / "options.json").write_text(json.dumps(options))
    if checkpoint:
        from tilegen_mi.nets.checkpoint import save_tensors

        save_tensors(r / "checkpoint.safetensors", {"x": torch.zeros(2)}, {"format": "tilegen_mi.train.v1"})


# ------------------------------------------------------------------------------------------------
# the table
# ------------------------------------------------------------------------------------------------
@dataclass
class Case:
    id: str
    argv: list = field(default_factory=list)        # tilegen argv; {A} = inputs, {T} = the case's folder
    needles: tuple = ()                              # substrings of the message (file / option names)
    code: int = 2
    env: dict = field(default_factory=dict)
    setup: Optional[Callable] = None                 # setup(T) before the run
    call: Optional[Callable] = None                  # loader cases: call(A, T) must raise a TilegenError
    slow: bool = False

    @property
    def command(self) -> str:
        return self.argv[0] if self.argv else "python"


C = Case
PH = "{A}/photo.png"
CASES: list[Case] = [
    # capture
    C("capture-photo-missing", ["capture", "{A}/nosuch.png", "--class", "stone", "--out", "{T}/o"], ("nosuch.png",)),
    C("capture-photo-folder", ["capture", "{A}/folder.png", "--class", "stone", "--out", "{T}/o"], ("folder.png",)),
    C("capture-photo-empty", ["capture", "{A}/empty.png", "--class", "stone", "--out", "{T}/o"], ("empty.png", "0 bytes")),
    C("capture-photo-text", ["capture", "{A}/text.png", "--class", "stone", "--out", "{T}/o"], ("text.png",)),
    C("capture-photo-truncated", ["capture", "{A}/cut.png", "--class", "stone", "--out", "{T}/o"], ("cut.png", "truncated")),
    C("capture-photo-crc", ["capture", "{A}/crc.png", "--class", "stone", "--out", "{T}/o"], ("crc.png", "CRC")),
    C("capture-photo-too-many-pixels", ["capture", PH, "--class", "stone", "--out", "{T}/o"], ("photo.png", "Mpx"),
      env={"TILEGEN_MAX_PIXELS": "1000"}),
    C("capture-photo-exr-nan", ["capture", "{A}/nan.exr", "--class", "stone", "--out", "{T}/o"], ("nan.exr", "NaN")),
    C("capture-out-is-file", ["capture", PH, "--class", "stone", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("capture-out-foreign-folder", ["capture", PH, "--class", "stone", "--out", "{A}/foreign"], ("--out", "foreign")),
    C("capture-out-unwritable", ["capture", PH, "--class", "stone", "--out", "/proc/tilegen_out"], ("--out", "/proc")),
    C("capture-out-disk-full", ["capture", PH, "--class", "stone", "--out", "{T}/o"], ("--out", "MB free"),
      env={"TILEGEN_MIN_FREE_MB": "1e12"}),
    C("capture-steps-0", ["capture", PH, "--class", "stone", "--steps", "-1", "--out", "{T}/o"], ("steps",)),
    C("capture-size-0", ["capture", PH, "--class", "stone", "--size", "0", "--out", "{T}/o"], ("size",)),
    C("capture-lr-negative", ["capture", PH, "--class", "stone", "--lr", "-1", "--out", "{T}/o"], ("lr",)),
    C("capture-threads-negative", ["capture", PH, "--class", "stone", "--threads", "-1", "--out", "{T}/o"], ("--threads",)),
    C("capture-spp-0", ["capture", PH, "--class", "stone", "--spp", "0", "--out", "{T}/o"], ("spp",)),
    C("capture-refine-lr-0", ["capture", PH, "--class", "stone", "--refine-lr", "0", "--out", "{T}/o"],
      ("--refine-lr", "0")),
    C("capture-coarse-1.5", ["capture", PH, "--class", "stone", "--coarse", "1.5", "--out", "{T}/o"], ("--coarse", "1.5")),
    C("capture-steps-not-int", ["capture", PH, "--class", "stone", "--steps", "many", "--out", "{T}/o"], ("--steps", "many")),
    C("capture-class-unknown", ["capture", PH, "--class", "wood", "--out", "{T}/o"], ("--class", "wood")),
    C("capture-tile-no-pattern", ["capture", PH, "--class", "tile", "--out", "{T}/o"], ("--pattern",)),
    C("capture-tile-pattern-inverted", ["capture", PH, "--class", "tile", "--pattern", "{A}/bricks_inverted.png",
                                        "--out", "{T}/o"], ("bricks_inverted.png", "inverted")),
    C("capture-pattern-not-square", ["capture", PH, "--class", "tile", "--pattern", "{A}/bricks_wide.png",
                                     "--out", "{T}/o"], ("bricks_wide.png", "square")),
    C("capture-pattern-smaller", ["capture", PH, "--class", "tile", "--pattern", "{A}/bricks_small.png",
                                  "--out", "{T}/o"], ("bricks_small.png", "smaller")),
    C("capture-pattern-non-multiple", ["capture", PH, "--class", "tile", "--pattern", "{A}/bricks_384.png",
                                       "--out", "{T}/o"], ("bricks_384.png", "use 256 (same extent) or 512")),
    C("capture-pattern-missing", ["capture", PH, "--class", "tile", "--pattern", "{A}/nosuch_pattern.png",
                                  "--out", "{T}/o"], ("nosuch_pattern.png",)),
    C("capture-leather-grey-pattern", ["capture", PH, "--class", "leather", "--pattern", "{A}/grey.png",
                                       "--out", "{T}/o"], ("grey.png", "median")),
    C("capture-scene-missing", ["capture", PH, "--class", "stone", "--scene", "{A}/nosuch.xml", "--out", "{T}/o"],
      ("--scene", "nosuch.xml")),
    C("capture-generator-missing", ["capture", PH, "--class", "stone", "--generator", "{A}/nosuch.safetensors",
                                    "--out", "{T}/o"], ("nosuch.safetensors",)),
    C("capture-generator-corrupt", ["capture", PH, "--class", "stone", "--generator", "{A}/bad.safetensors",
                                    "--out", "{T}/o"], ("bad.safetensors",)),
    C("capture-generator-empty-folder", ["capture", PH, "--class", "stone", "--generator", "{A}/no_weights",
                                         "--out", "{T}/o"], ("no_weights", "G_ema")),
    # render
    C("render-material-missing", ["render", "{A}/nosuch_mat", "--out", "{T}/r.png"], ("nosuch_mat",)),
    C("render-material-is-file", ["render", "{A}/a_file.txt", "--out", "{T}/r.png"], ("a_file.txt",)),
    C("render-map-missing", ["render", "{A}/mat_noheight", "--out", "{T}/r.png"], ("height.png",)),
    C("render-json-invalid", ["render", "{A}/mat_badjson", "--out", "{T}/r.png"], ("material.json", "JSON")),
    C("render-height-scale-string", ["render", "{A}/mat_hs_str", "--out", "{T}/r.png"], ("material.json", "height_scale")),
    C("render-height-scale-nan", ["render", "{A}/mat_hs_nan", "--out", "{T}/r.png"], ("material.json", "height_scale")),
    C("render-height-scale-negative", ["render", "{A}/mat_hs_neg", "--out", "{T}/r.png"], ("material.json", "height_scale")),
    C("render-height-scale-huge", ["render", "{A}/mat_hs_huge", "--out", "{T}/r.png"], ("material.json", "height_scale")),
    C("render-class-unknown", ["render", "{A}/mat_class", "--out", "{T}/r.png"], ("material.json", "wood")),
    C("render-meta-not-object", ["render", "{A}/mat_meta", "--out", "{T}/r.png"], ("material.json", "meta")),
    C("render-map-sizes-differ", ["render", "{A}/mat_sizes", "--out", "{T}/r.png"], ("mat_sizes", "sizes")),
    C("render-exr-out-of-range", ["render", "{A}/mat_exr_range", "--out", "{T}/r.png"], ("maps.exr", "albedo")),
    C("render-option-height-scale-nan", ["render", "{A}/mat", "--height-scale", "nan", "--out", "{T}/r.png"],
      ("--height-scale",)),
    C("render-out-suffix", ["render", "{A}/mat", "--out", "{T}/r.txt"], ("--out", ".png")),
    C("render-out-is-folder", ["render", "{A}/mat", "--out", "{A}/folder.png"], ("--out", "folder")),
    C("render-tile-0", ["render", "{A}/mat", "--tile", "0", "--out", "{T}/r.png"], ("--tile",)),
    C("render-res-0", ["render", "{A}/mat", "--renderer", "builtin", "--res", "-4", "--out", "{T}/r.png"], ("--res",)),
    # generate
    C("generate-spp-0", ["generate", "stone", "--spp", "0", "--out", "{T}/g"], ("--spp",)),
    C("generate-tiled-res-0", ["generate", "stone", "--tiled-res", "0", "--out", "{T}/g"], ("--tiled-res",)),
    C("generate-size-0", ["generate", "stone", "--size", "-8", "--out", "{T}/g"], ("--size",)),
    C("generate-seeds-reversed", ["generate", "stone", "--seeds", "7-3", "--out", "{T}/g"], ("7-3",)),
    C("generate-seeds-text", ["generate", "stone", "--seeds", "abc", "--out", "{T}/g"], ("abc",)),
    C("generate-unknown-model", ["generate", "nosuchclass", "--out", "{T}/g"], ("nosuchclass",)),
    C("generate-out-is-file", ["generate", "stone", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("generate-pattern-unconditional", ["generate", "stone", "--pattern", "{A}/bricks.png", "--out", "{T}/g"],
      ("--pattern",)),
    C("generate-truncation-nan", ["generate", "stone", "--truncation", "nan", "--out", "{T}/g"], ("--truncation",)),
    # dataset
    C("dataset-count-0", ["dataset", "stone", "--count", "0", "--out", "{T}/ds"], ("--count",)),
    C("dataset-res-8", ["dataset", "stone", "--res", "8", "--out", "{T}/ds"], ("--res",)),
    C("dataset-threads-negative", ["dataset", "stone", "--threads", "-1", "--out", "{T}/ds"], ("--threads",)),
    C("dataset-color-pattern-stone", ["dataset", "stone", "--pattern", "color", "--out", "{T}/ds"], ("--pattern",)),
    C("dataset-out-is-file", ["dataset", "stone", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("dataset-out-foreign", ["dataset", "stone", "--out", "{A}/foreign"], ("--out", "foreign")),
    C("dataset-resume-bad-json", ["dataset", "stone", "--resume", "--out", "{T}/ds"], ("manifest.json", "JSON"),
      setup=lambda t: _dataset_out(t, "{ broken")),
    C("dataset-resume-incomplete", ["dataset", "stone", "--resume", "--out", "{T}/ds"], ("manifest.json", "files"),
      setup=lambda t: _dataset_out(t, {"class": "stone", "res": 256})),
    C("dataset-resume-other-settings", ["dataset", "stone", "--resume", "--res", "32", "--out", "{T}/ds"],
      ("manifest.json", "settings"),
      setup=lambda t: _dataset_out(t, {"class": "stone", "res": 16, "seed": 0, "pattern_mode": "binary",
                                       "augment": False, "files": [], "seeds": []})),
    # train
    C("train-no-source", ["train", "stone", "--out", "{T}/run"], ("--procedural",)),
    C("train-batch-negative", ["train", "stone", "--procedural", "--batch", "-2", "--out", "{T}/run"], ("--batch",)),
    C("train-res-48", ["train", "stone", "--procedural", "--res", "48", "--out", "{T}/run"], ("--res",)),
    C("train-lr-0", ["train", "stone", "--procedural", "--lr", "0", "--out", "{T}/run"], ("--lr",)),
    C("train-ema-kimg-0", ["train", "stone", "--procedural", "--ema-kimg", "0", "--out", "{T}/run"], ("--ema-kimg",)),
    C("train-threads-0", ["train", "stone", "--procedural", "--threads", "0", "--out", "{T}/run"], ("--threads",)),
    C("train-data-other-class", ["train", "stone", "--data", "{A}/ds_tile", "--res", "16", "--cache-size", "2",
                                 "--out", "{T}/run"], ("ds_tile", "tile")),
    C("train-data-missing", ["train", "stone", "--data", "{A}/nosuch_ds", "--out", "{T}/run"], ("nosuch_ds",)),
    C("train-data-empty", ["train", "stone", "--data", "{A}/ds_empty", "--out", "{T}/run"], ("ds_empty",)),
    C("train-out-is-file", ["train", "stone", "--procedural", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("train-out-foreign", ["train", "stone", "--procedural", "--out", "{A}/foreign"], ("--out", "foreign")),
    C("train-resume-no-options", ["train", "stone", "--resume", "--out", "{T}/run"], ("options.json",),
      setup=lambda t: _run_out(t, None, checkpoint=True)),
    C("train-resume-other-class", ["train", "stone", "--resume", "--out", "{T}/run"], ("tile",),
      setup=lambda t: _run_out(t, {"material_class": "tile"})),
    C("train-resume-options-garbage", ["train", "stone", "--resume", "--out", "{T}/run"], ("options.json",),
      setup=lambda t: _run_out(t, [1, 2, 3])),
    C("train-export-missing-run", ["train", "stone", "--export", "{T}/x.safetensors", "--out", "{A}/nosuch_run"],
      ("nosuch_run",)),
    # export
    C("export-material-missing", ["export", "{A}/nosuch_mat", "--out", "{T}/e"], ("nosuch_mat",)),
    C("export-tile-0", ["export", "{A}/mat", "--tile", "0", "--out", "{T}/e"], ("tile",)),
    C("export-out-is-file", ["export", "{A}/mat", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("export-format-unknown", ["export", "{A}/mat", "--format", "fbx", "--out", "{T}/e"], ("fbx",)),
    C("export-height-scale-nan", ["export", "{A}/mat_hs_nan", "--out", "{T}/e"], ("material.json", "height_scale")),
    # doctor, crosscheck, demo
    C("doctor-timeout-text", ["doctor", "--timeout", "soon"], ("--timeout", "soon")),
    C("doctor-timeout-negative", ["doctor", "--no-kernel", "--timeout", "-1"], ("--timeout",)),
    C("crosscheck-res-0", ["crosscheck", "--res", "0"], ("--res",)),
    C("crosscheck-spp-negative", ["crosscheck", "--spp", "-1"], ("--spp",)),
    C("demo-steps-negative", ["demo", "--steps", "-1", "--out", "{T}/demo"], ("steps",)),
    C("demo-out-is-file", ["demo", "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("demo-threads-negative", ["demo", "--threads", "-2", "--out", "{T}/demo"], ("--threads",)),
    C("unknown-command", ["frobnicate"], ("frobnicate",)),
]


def _loader(fn_name: str, *args, **kw):
    def call(a: Path, t: Path):
        import tilegen_mi.data as data
        import tilegen_mi.maps as maps
        import tilegen_mi.nets as nets

        fn = {"load_photo": maps.load_photo, "load_pattern": maps.load_pattern, "load_material": maps.load_material,
              "load_generator": nets.load_generator, "FolderDataset": data.FolderDataset}[fn_name]
        res = fn(*[str(x).format(A=a, T=t) for x in args], **kw)
        if fn_name == "FolderDataset":
            res[0]
    return call


CASES += [
    C("load_photo-missing", needles=("nosuch.png",), call=_loader("load_photo", "{A}/nosuch.png")),
    C("load_photo-exr-nan", needles=("nan.exr", "NaN"), call=_loader("load_photo", "{A}/nan.exr")),
    C("load_photo-truncated", needles=("cut.png",), call=_loader("load_photo", "{A}/cut.png")),
    C("load_pattern-text", needles=("text.png",), call=_loader("load_pattern", "{A}/text.png")),
    C("load_pattern-folder", needles=("folder.png",), call=_loader("load_pattern", "{A}/folder.png")),
    C("load_material-height-scale-nan", needles=("material.json", "height_scale"),
      call=_loader("load_material", "{A}/mat_hs_nan")),
    C("load_material-height-scale-string", needles=("material.json", "height_scale"),
      call=_loader("load_material", "{A}/mat_hs_str")),
    C("load_material-exr-out-of-range", needles=("maps.exr", "[0, 1]"), call=_loader("load_material", "{A}/mat_exr_range")),
    C("load_material-sizes", needles=("sizes",), call=_loader("load_material", "{A}/mat_sizes")),
    C("load_generator-missing", needles=("nosuch.safetensors",), call=_loader("load_generator", "{A}/nosuch.safetensors")),
    C("load_generator-corrupt", needles=("bad.safetensors",), call=_loader("load_generator", "{A}/bad.safetensors")),
    C("load_generator-unknown-class", needles=("nosuchclass",), call=_loader("load_generator", "nosuchclass")),
    C("FolderDataset-no-manifest", needles=("manifest.json",), call=_loader("FolderDataset", "{A}/foreign")),
    C("FolderDataset-empty", needles=("manifest.json", "no samples"), call=_loader("FolderDataset", "{A}/ds_empty")),
    C("FolderDataset-missing-sample", needles=("000000.npz",), call=_loader("FolderDataset", "{A}/ds_missing")),
    C("FolderDataset-corrupt-sample", needles=("000000.npz",), call=_loader("FolderDataset", "{A}/ds_corrupt")),
]


def _params(t: Path, **d) -> None:
    """A MaterialGAN-layout parameters.json in the case folder (defaults: 2 images, valid)."""
    base = {"image_size": 6.85, "camera_pos": [0, 0, 17.0], "light_pos": [[0, 0, 17.0], [1, 0, 17.0]],
            "light_pow": 1500}
    base.update(d)
    (t / "parameters.json").write_text(json.dumps(base))  # float("inf") is written as Infinity, as JS tools do


def _latent(t: Path, **meta_changes) -> None:
    """A capture folder whose latent.safetensors has ``meta_changes`` applied (a tiny real stone capture)."""
    from tilegen_mi.capture.latent import save_latent
    from tilegen_mi.nets import load_generator

    G, _ = load_generator("stone")
    ws = G.w_avg.detach().view(1, 1, -1).repeat(1, G.num_ws, 1)
    noise = G.make_noise(1, G.cfg.res, generator=torch.Generator().manual_seed(0))
    lat = {"ws": ws, "noise": noise, "phase": None, "pattern": None}
    nan_ws = meta_changes.pop("nan_ws", False)
    if nan_ws:
        lat["ws"] = ws.clone().fill_(float("nan"))
    d = t / "cap"
    d.mkdir()
    save_latent(d / "latent.safetensors", lat, "stone", G.source, None, 2.0, 1.0, {})
    if meta_changes:  # edit the metadata as a user might
        from tilegen_mi.nets.checkpoint import load_tensors, save_tensors

        tensors, meta = load_tensors(d / "latent.safetensors")
        meta.update(meta_changes)
        save_tensors(d / "latent.safetensors", tensors, meta)
    (d / "run.json").write_text("{}")


PP = ["{A}/photo.png", "{A}/photo.png"]
CASES += [
    # geometry files (parameters.json)
    C("params-3-lights-2-photos", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                   "{T}/o"], ("light_pos", "3 entries", "2 images"),
      setup=lambda t: _params(t, light_pos=[[0, 0, 17], [1, 0, 17], [2, 0, 17]])),
    C("params-3-lights-2-photos-leave-out", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json",
                                             "--leave-out", "1", "--out", "{T}/o"], ("light_pos", "3 entries"),
      setup=lambda t: _params(t, light_pos=[[0, 0, 17], [1, 0, 17], [2, 0, 17]])),
    C("params-image-size-infinity", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                     "{T}/o"], ("image_size", "finite"), setup=lambda t: _params(t, image_size=float("inf"))),
    C("params-image-size-true", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                 "{T}/o"], ("image_size", "True"), setup=lambda t: _params(t, image_size=True)),
    C("params-light-pos-string", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                  "{T}/o"], ("light_pos", "3 finite numbers"),
      setup=lambda t: _params(t, light_pos=[[0, 0, 17], "up there"])),
    C("params-light-pow-negative", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                    "{T}/o"], ("light_pow", "positive"), setup=lambda t: _params(t, light_pow=-1000)),
    C("params-light-pow-zero", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                "{T}/o"], ("light_pow", "positive"), setup=lambda t: _params(t, light_pow=0)),
    C("params-camera-on-the-plane", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                     "{T}/o"], ("above the plane",),
      setup=lambda t: _params(t, camera_pos=[0, 0, 0.0001])),
    C("params-light-pow-huge", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                "{T}/o"], ("light_pow", "1e+30"), setup=lambda t: _params(t, light_pow=1e30)),
    C("validate-params-light-pos-string", ["validate", "{A}/mat", PH, "--params", "{T}/parameters.json", "--index",
                                           "1", "--out", "{T}/v"], ("light_pos",),
      setup=lambda t: _params(t, light_pos=[[0, 0, 17], "up"])),
    # environment settings
    C("env-min-free-not-a-number", ["capture", PH, "--class", "stone", "--out", "{T}/o"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "abc"}),
    C("env-min-free-nan", ["generate", "stone", "--seeds", "0", "--out", "{T}/o"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "nan"}),
    C("env-max-pixels-not-a-number", ["capture", PH, "--class", "stone", "--out", "{T}/o"], ("TILEGEN_MAX_PIXELS",),
      env={"TILEGEN_MAX_PIXELS": "abc"}),
    # numbers bounded by what the machine can do
    C("render-res-huge", ["render", "{A}/mat", "--res", "100000", "--out", "{T}/r.png"], ("--res", "16384")),
    C("render-spp-huge", ["render", "{A}/mat", "--spp", "2000000000", "--out", "{T}/r.png"], ("--spp",)),
    C("export-tile-huge", ["export", "{A}/mat", "--tile", "1000000000", "--out", "{T}/e"], ("--tile", "4096")),
    C("dataset-res-huge", ["dataset", "stone", "--res", "1000000", "--out", "{T}/ds"], ("--res", "4096")),
    C("dataset-sheet-cell-0", ["dataset", "stone", "--sheet-cell", "0", "--out", "{T}/ds"], ("--sheet-cell",)),
    C("dataset-sheet-count-negative", ["dataset", "stone", "--sheet-count", "-3", "--out", "{T}/ds"],
      ("--sheet-count",)),
    C("generate-seeds-huge", ["generate", "stone", "--seeds", "0-99999999999", "--out", "{T}/g"], ("0-99999999999",)),
    C("generate-truncation-huge", ["generate", "stone", "--seeds", "0", "--truncation", "1e308", "--out", "{T}/g"],
      ("--truncation",)),
    C("validate-light-scale-nan", ["validate", "{A}/mat", PH, "--light-scale", "nan", "--renderer", "builtin",
                                   "--out", "{T}/v"], ("--light-scale",)),
    C("validate-light-scale-negative", ["validate", "{A}/mat", PH, "--light-scale", "-3", "--renderer", "builtin",
                                        "--out", "{T}/v"], ("--light-scale",)),
    C("validate-out-is-file", ["validate", "{A}/mat", PH, "--renderer", "builtin", "--out", "{A}/a_file.txt"],
      ("--out", "a file")),
    # shipped scene parts name parts, never paths
    C("render-bsdf-path", ["render", "{A}/mat", "--bsdf", "../../../../tmp/x/mat", "--out", "{T}/r.png"],
      ("--bsdf", "lambert_ggx")),
    C("render-bsdf-unknown", ["render", "{A}/mat", "--bsdf", "velvet", "--out", "{T}/r.png"], ("--bsdf", "velvet")),
    C("render-light-xml", ["render", "{A}/mat", "--light", "point.xml", "--out", "{T}/r.png"], ("--light",)),
    C("render-scene-device", ["render", "{A}/mat", "--scene", "/dev/zero", "--out", "{T}/r.png"],
      ("/dev/zero", "not a regular file")),
    C("render-scene-folder", ["render", "{A}/mat", "--scene", "{A}/foreign", "--out", "{T}/r.png"],
      ("foreign", "folder")),
    # latents edited by hand
    C("edit-latent-nan-ws", ["edit", "{T}/cap", "--no-tiled", "--out", "{T}/e"], ("latent", "NaN"),
      setup=lambda t: _latent(t, nan_ws=True)),
    C("edit-latent-light-scale-text", ["edit", "{T}/cap", "--no-tiled", "--out", "{T}/e"], ("light_scale", "abc"),
      setup=lambda t: _latent(t, light_scale="abc")),
    C("edit-latent-height-scale-negative", ["edit", "{T}/cap", "--no-tiled", "--out", "{T}/e"], ("height_scale",),
      setup=lambda t: _latent(t, height_scale=-50.0)),
    C("edit-size-huge", ["edit", "{T}/cap", "--size", "131072", "--no-tiled", "--out", "{T}/e"], ("--size", "GiB"),
      setup=lambda t: _latent(t)),
    C("capture-photo-exr-black", ["capture", "{A}/black.exr", "--class", "stone", "--out", "{T}/o"],
      ("black.exr", "no light")),
    C("capture-photo-exr-negative", ["capture", "{A}/negative.exr", "--class", "stone", "--out", "{T}/o"],
      ("negative.exr", "no light")),
    # the one free-space setting and the output owner, for every command
    C("env-min-free-negative-render", ["render", "{A}/mat", "--out", "{T}/r.png"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "-5"}),
    C("env-min-free-text-export", ["export", "{A}/mat", "--out", "{T}/e"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "plenty"}),
    C("env-min-free-text-dataset", ["dataset", "stone", "--out", "{T}/ds"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "abc"}),
    C("env-min-free-text-train", ["train", "stone", "--procedural", "--out", "{T}/run"], ("TILEGEN_MIN_FREE_MB",),
      env={"TILEGEN_MIN_FREE_MB": "abc"}),
    C("env-min-free-text-validate", ["validate", "{A}/mat", PH, "--renderer", "builtin", "--out", "{T}/v"],
      ("TILEGEN_MIN_FREE_MB",), env={"TILEGEN_MIN_FREE_MB": "abc"}),
    C("edit-out-is-file", ["edit", "{T}/cap", "--no-tiled", "--out", "{A}/a_file.txt"], ("--out", "a file"),
      setup=lambda t: _latent(t)),
    C("edit-out-foreign", ["edit", "{T}/cap", "--no-tiled", "--out", "{A}/foreign"], ("--out", "edit output"),
      setup=lambda t: _latent(t)),
    C("generate-out-foreign", ["generate", "stone", "--seeds", "0", "--out", "{A}/foreign"],
      ("--out", "generate output")),
    C("validate-out-foreign", ["validate", "{A}/mat", PH, "--renderer", "builtin", "--out", "{A}/foreign"],
      ("--out", "validation output")),
    C("export-tile-fraction", ["export", "{A}/mat", "--tile", "1.5", "--out", "{T}/e"], ("--tile", "1.5")),
    C("params-not-json", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out", "{T}/o"],
      ("parameters.json", "JSON"), setup=lambda t: (t / "parameters.json").write_text("{ broken")),
    C("params-no-light-pos", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                              "{T}/o"], ("light_pos",),
      setup=lambda t: (t / "parameters.json").write_text(json.dumps({"image_size": 6.85}))),
    C("params-light-pos-empty", ["capture", *PP, "--class", "stone", "--params", "{T}/parameters.json", "--out",
                                 "{T}/o"], ("light_pos",), setup=lambda t: _params(t, light_pos=[])),
    C("render-light-unknown", ["render", "{A}/mat", "--light", "sunset", "--out", "{T}/r.png"], ("--light", "sunset")),
    C("capture-scene-folder", ["capture", PH, "--class", "stone", "--scene", "{A}/foreign", "--out", "{T}/o"],
      ("--scene", "folder")),
    C("capture-scene-device", ["capture", PH, "--class", "stone", "--scene", "/dev/zero", "--out", "{T}/o"],
      ("--scene", "/dev/zero")),
    C("capture-spp-huge", ["capture", PH, "--class", "stone", "--spp", "1000000000", "--out", "{T}/o"], ("spp",)),
    C("load_photo-exr-black", needles=("black.exr", "no light"), call=_loader("load_photo", "{A}/black.exr")),
    C("generate-size-huge", ["generate", "tile", "--seeds", "0", "--size", "131072", "--out", "{T}/g"],
      ("--size", "GiB")),
    C("edit-latent-class-edited", ["edit", "{T}/cap", "--no-tiled", "--out", "{T}/e"], ("metal", "stone"),
      setup=lambda t: _latent(t, **{"class": "metal"})),
]


def _capture_out(t: Path, run_json: str) -> None:
    """A capture folder (material/ and run.json) whose run.json is ``run_json``."""
    _material(t / "cap" / "material")
    (t / "cap" / "run.json").write_text(run_json)


CASES += [
    # tilegen view: the viewer page of a material or capture folder
    C("view-folder-missing", ["view", "{A}/nosuch_mat", "--out", "{T}/v.html"], ("nosuch_mat", "material folder")),
    C("view-folder-is-file", ["view", "{A}/a_file.txt", "--out", "{T}/v.html"], ("a_file.txt", "folder")),
    C("view-not-a-material", ["view", "{A}/foreign", "--out", "{T}/v.html"], ("foreign", "capture folder")),
    C("view-map-missing", ["view", "{A}/mat_noheight", "--out", "{T}/v.html"], ("height.png",)),
    C("view-json-invalid", ["view", "{A}/mat_badjson", "--out", "{T}/v.html"], ("material.json", "JSON")),
    C("view-capture-run-json-invalid", ["view", "{T}/cap", "--out", "{T}/v.html"], ("run.json", "JSON"),
      setup=lambda t: _capture_out(t, "{ broken")),
    C("view-tile-0", ["view", "{A}/mat", "--tile", "0", "--out", "{T}/v.html"], ("--tile", "0")),
    C("view-tile-9", ["view", "{A}/mat", "--tile", "9", "--out", "{T}/v.html"], ("--tile 9", "8")),
    C("view-tile-text", ["view", "{A}/mat", "--tile", "many", "--out", "{T}/v.html"], ("--tile", "many")),
    C("view-out-suffix", ["view", "{A}/mat", "--out", "{T}/v.txt"], ("--out", ".html")),
    C("view-out-is-folder", ["view", "{A}/mat", "--out", "{A}/foreign"], ("--out", "folder")),
    C("view-out-unwritable", ["view", "{A}/mat", "--out", "/proc/tilegen_view.html"], ("--out", "/proc")),
]

MS = ["--marker-size", "1.6"]
CASES += [
    # tilegen rectify: phone photos of the marker sheet
    C("rectify-no-markers", ["rectify", PH, *MS, "--out", "{T}/o"], ("photo.png", "no markers")),
    C("rectify-too-few-markers", ["rectify", "{A}/two_markers.png", *MS, "--out", "{T}/o"],
      ("two_markers.png", "only 2", "at least 4")),
    C("rectify-sample-out-of-frame", ["rectify", "{A}/half_sheet.png", *MS, "--out", "{T}/o"],
      ("half_sheet.png", "out of the frame")),
    C("rectify-photo-unreadable", ["rectify", "{A}/text.png", *MS, "--out", "{T}/o"], ("text.png",)),
    C("rectify-photo-truncated", ["rectify", "{A}/cut.png", *MS, "--out", "{T}/o"], ("cut.png", "truncated")),
    C("rectify-photo-missing", ["rectify", "{A}/nosuch.jpg", *MS, "--out", "{T}/o"], ("nosuch.jpg",)),
    C("rectify-photo-folder-empty", ["rectify", "{A}/folder.png", *MS, "--out", "{T}/o"], ("folder.png", "no images")),
    C("rectify-marker-size-zero", ["rectify", PH, "--marker-size", "0", "--out", "{T}/o"], ("--marker-size 0",)),
    C("rectify-marker-size-negative", ["rectify", PH, "--marker-size", "-1.6", "--out", "{T}/o"],
      ("--marker-size -1.6",)),
    C("rectify-marker-size-nan", ["rectify", PH, "--marker-size", "nan", "--out", "{T}/o"], ("--marker-size nan",)),
    C("rectify-marker-size-missing", ["rectify", PH, "--out", "{T}/o"], ("--marker-size",)),
    C("rectify-out-foreign", ["rectify", PH, *MS, "--out", "{A}/foreign"], ("--out", "rectified photo folder")),
    C("rectify-out-is-file", ["rectify", PH, *MS, "--out", "{A}/a_file.txt"], ("--out", "a file")),
    C("rectify-out-missing", ["rectify", PH, *MS], ("--out",)),
    C("rectify-no-photos", ["rectify", "--out", "{T}/o"], ("photos", "--sheet")),
    C("rectify-sheet-suffix", ["rectify", "--sheet", "{T}/sheet.txt"], ("--sheet", ".pdf")),
    C("rectify-fov-huge", ["rectify", PH, *MS, "--fov", "300", "--out", "{T}/o"], ("--fov 300",)),
    C("rectify-size-huge", ["rectify", PH, *MS, "--size", "100000", "--out", "{T}/o"], ("--size 100000",)),
    C("rectify-light-power-negative", ["rectify", PH, *MS, "--light-power", "-5", "--out", "{T}/o"],
      ("--light-power -5",)),
]


# ------------------------------------------------------------------------------------------------
# running a case
# ------------------------------------------------------------------------------------------------
def snapshot(*roots: Path) -> dict:
    """{path: (size, mtime_ns)} of every entry under ``roots`` (folders with size -1)."""
    out = {}
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(root):
            for n in dirnames + filenames:
                p = Path(dirpath) / n
                st = p.lstat()
                out[str(p)] = (-1 if p.is_dir() else st.st_size, 0 if p.is_dir() else st.st_mtime_ns)
    return out


def argv_of(case: Case, a: Path, t: Path) -> list[str]:
    return [x.format(A=a, T=t) for x in case.argv]


def run_in_process(case: Case, a: Path, t: Path) -> tuple[int, str]:
    """(exit status, stderr) of ``tilegen_mi.cli.main`` (or the loader call) in this process."""
    from tilegen_mi.cli import main, one_line
    from tilegen_mi.errors import TilegenError

    err = io.StringIO()
    old_env = {k: os.environ.get(k) for k in case.env}
    os.environ.update(case.env)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            if case.call is not None:
                try:
                    case.call(a, t)
                    return 0, ""
                except TilegenError as e:
                    return 2, f"{type(e).__name__}: {one_line(e)}\n"
            try:
                code = main(argv_of(case, a, t))
            except SystemExit as e:  # argparse
                code = e.code if isinstance(e.code, int) else 2
    finally:
        for k, v in old_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return code, err.getvalue()


def run_subprocess(case: Case, a: Path, t: Path, timeout: float = 300) -> tuple[int, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **case.env)
    r = subprocess.run([sys.executable, "-m", "tilegen_mi", *argv_of(case, a, t)], capture_output=True, text=True,
                       env=env, timeout=timeout, cwd=t)
    return r.returncode, r.stderr


def check(case: Case, code: int, err: str, before: dict, after: dict) -> list[str]:
    """The problems of one run (empty: the case passes)."""
    problems = []
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("tilegen train: note:")]
    if code < 0:
        problems.append(f"killed by signal {-code}")
    if code != case.code:
        problems.append(f"exit status {code}, expected {case.code}")
    if "Traceback" in err:
        problems.append("traceback on stderr")
    if len(lines) != 1:
        problems.append(f"{len(lines)} stderr lines, expected 1: {err[-400:]!r}")
    msg = lines[-1] if lines else ""
    for n in case.needles:
        if n.lower() not in msg.lower():
            problems.append(f"message does not name {n!r}: {msg!r}")
    if not HINT.search(msg.split(":", 2)[-1]):
        problems.append(f"message gives no fix: {msg!r}")
    new_empty = {p for p in set(after) - set(before) if after[p][0] == -1 and not any(
        q.startswith(p + os.sep) for q in after)}  # an empty folder is no output
    changed = sorted((set(before.items()) ^ set(after.items())) - {(p, after[p]) for p in new_empty})
    if changed:
        problems.append(f"output changed: {sorted({p for p, _ in changed})[:4]}")
    left = [p for p in after if TEMP_LEFTOVER.search(Path(p).name)]
    if left:
        problems.append(f"temp leftovers: {left[:3]}")
    return problems


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return build_inputs(tmp_path_factory.mktemp("bad_inputs"))


def _prepare(case: Case, t: Path) -> None:
    t.mkdir(parents=True, exist_ok=True)
    if case.setup is not None:
        case.setup(t)


def _message(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _run_case(case: Case, inputs: Path, tmp_path: Path, runner) -> None:
    t = tmp_path / "case"
    _prepare(case, t)
    before = snapshot(inputs, t)
    code, err = runner(case, inputs, t)
    problems = check(case, code, err, before, snapshot(inputs, t))
    assert not problems, problems


@pytest.mark.parametrize("case", [c for c in CASES if not c.slow], ids=lambda c: c.id)
def test_bad_input(case, inputs, tmp_path):
    _run_case(case, inputs, tmp_path, run_in_process)


@pytest.mark.parametrize("case", [c for c in CASES if c.id in (
    "capture-out-unwritable", "render-height-scale-nan", "train-batch-negative", "dataset-resume-incomplete",
    "capture-steps-not-int")], ids=lambda c: c.id)
def test_bad_input_subprocess(case, inputs, tmp_path):
    """A few cases as real ``python -m tilegen_mi`` processes: exit status, one line, no traceback."""
    _run_case(case, inputs, tmp_path, run_subprocess)


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in CASES if c.call is None], ids=lambda c: c.id)
def test_bad_input_every_command_subprocess(case, inputs, tmp_path):
    _run_case(case, inputs, tmp_path, run_subprocess)


def test_suite_size():
    assert len(CASES) >= 60
    assert {c.command for c in CASES} >= {"capture", "render", "generate", "dataset", "train", "export", "doctor",
                                          "crosscheck", "demo"}


# ------------------------------------------------------------------------------------------------
# the behaviours the bad inputs exposed, checked directly
# ------------------------------------------------------------------------------------------------
def test_unexpected_exception_keeps_its_traceback(monkeypatch):
    """Only a TilegenError is a user error; anything else propagates out of main (a bug, with traceback)."""
    import tilegen_mi.doctor as doctor
    from tilegen_mi.cli import main

    def boom(**kw):
        raise ValueError("a bug")

    monkeypatch.setattr(doctor, "collect", boom)
    with pytest.raises(ValueError, match="a bug"):
        main(["doctor", "--no-kernel"])


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    import tilegen_mi.doctor as doctor
    from tilegen_mi.cli import main

    def interrupt(**kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(doctor, "collect", interrupt)
    assert main(["doctor", "--no-kernel"]) == 130
    assert capsys.readouterr().err.strip() == "tilegen doctor: interrupted"


def test_leather_white_background_is_normalised_with_a_notice():
    from tilegen_mi.data.patterns import LEATHER_BACKGROUND, prepare_pattern

    yy, xx = torch.meshgrid(torch.arange(64), torch.arange(64), indexing="ij")
    pat = torch.ones(1, 1, 64, 64)
    pat[..., (yy + 2 * xx) % 23 < 2] = 0.3  # dark creases on pure white
    notes = []
    out = prepare_pattern("leather", pat, "creases.png", notes.append)
    assert len(notes) == 1 and "creases.png" in notes[0] and "white background" in notes[0]
    assert abs(float(out.median()) - LEATHER_BACKGROUND) < 1e-6 and float(out.min()) < 0.3


def test_tiny_photo_is_upscaled_with_a_notice(inputs):
    from tilegen_mi.capture.inputs import load_inputs

    notes = []
    photo, _, _ = load_inputs(inputs / "tiny.png", "stone", size=32, notice=notes.append)
    assert photo.shape[-1] == 32 and len(notes) == 1 and "1x1" in notes[0] and "upscaled" in notes[0]


def test_load_material_accepts_good_values(inputs):
    from tilegen_mi.maps import load_material

    m = load_material(inputs / "mat")
    assert m.height_scale == 2.0 and m.size == (16, 16)


def _paeth_png(path: Path, img: np.ndarray, filters) -> None:
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        from bench_png import write_png16
    finally:
        sys.path.pop(0)
    write_png16(path, img, filters)


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_png16_every_filter_type_decodes_exactly(tmp_path, channels):
    from tilegen_mi.maps import load_image

    rng = np.random.default_rng(channels)
    img = rng.integers(0, 65536, (23, 17, channels)).astype(np.uint16)
    f = tmp_path / "f.png"
    _paeth_png(f, img, rng.integers(0, 5, 23))
    from tilegen_mi.maps.images import decode_image

    arr, info = decode_image(f)
    assert info["bits"] == 16 and np.array_equal(np.rint(arr * 65535).astype(np.uint16), img)
    assert load_image(f, "rgba" if channels in (2, 4) else "rgb", crop="none").shape[-2:] == (23, 17)


def test_png16_unknown_filter_is_an_input_error(tmp_path):
    from tilegen_mi.errors import InputError
    from tilegen_mi.maps.images import decode_image

    img = np.zeros((4, 4, 3), np.uint16)
    f = tmp_path / "bad_filter.png"
    _paeth_png(f, img, [0, 7, 0, 0])
    with pytest.raises(InputError, match=r"bad_filter\.png.*row 1.*filter type 7"):
        decode_image(f)


@pytest.mark.slow
def test_png16_12mpx_paeth_decodes_in_seconds(tmp_path):
    """A 4000x3000 16-bit RGB Paeth PNG (the pure-Python loop took about 40 s) decodes in a few seconds."""
    import time

    from tilegen_mi.maps.images import decode_image

    h, w = 3000, 4000
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 16) % 65536, (yy * 21) % 65536, (xx * yy) % 65536], -1).astype(np.uint16)
    f = tmp_path / "big.png"
    _paeth_png(f, img, np.full(h, 4))
    t0 = time.perf_counter()
    arr, _ = decode_image(f)
    dt = time.perf_counter() - t0
    assert np.array_equal(np.rint(arr * 65535).astype(np.uint16), img)
    assert dt < 15, dt


def _png16_with_tail(path: Path, side: int, tail_bytes: int) -> None:
    """A 16-bit RGB PNG whose IDAT stream inflates to the image plus ``tail_bytes`` zeros (a decompression bomb
    when the tail is large): compressed in pieces, so the test never holds the inflated data."""
    from tilegen_mi.maps.png import PNG_MAGIC

    rows = b"".join(b"\x00" + np.full((side, 3), 30000, ">u2").tobytes() for _ in range(side))
    z = zlib.compressobj(9)
    parts = [z.compress(rows)]
    block = bytes(1 << 20)
    for _ in range(tail_bytes >> 20):
        parts.append(z.compress(block))
    parts.append(z.flush())

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", side, side, 16, 2, 0, 0, 0)
    path.write_bytes(PNG_MAGIC + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b""))


def test_decompression_bomb_is_refused_within_normal_memory(tmp_path):
    """A 64x64 16-bit PNG whose data inflates to 1.5 GB is refused, with a peak memory no more than twice that of
    reading a normal 512x512 16-bit photo (both measured with tracemalloc)."""
    import tracemalloc

    from tilegen_mi.errors import InputError
    from tilegen_mi.maps import load_photo

    normal = tmp_path / "normal.png"
    _png16_with_tail(normal, 512, 0)
    bomb = tmp_path / "bomb.png"
    _png16_with_tail(bomb, 64, 1536 << 20)
    assert bomb.stat().st_size < 4 << 20
    tracemalloc.start()
    load_photo(normal)
    peak_normal = tracemalloc.get_traced_memory()[1]
    tracemalloc.reset_peak()
    with pytest.raises(InputError, match="decompression bomb"):
        load_photo(bomb)
    peak_bomb = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak_bomb <= 2 * peak_normal, (peak_bomb, peak_normal)


def test_scaled_exr_photo_is_normalised_with_a_notice(tmp_path):
    """A linear EXR scaled by 1e30 (or 1e-30) is accepted, normalised to a peak of 1, with a notice."""
    from tilegen_mi.maps import load_photo
    from tilegen_mi.maps.exr import write_exr

    ramp = np.linspace(0.01, 1.0, 64, dtype=np.float32)[None].repeat(64, 0)
    write_exr(tmp_path / "a.exr", {c: ramp for c in "RGB"})
    ref = load_photo(tmp_path / "a.exr")
    for k in (1e30, 1e-30):
        write_exr(tmp_path / "s.exr", {c: ramp * np.float32(k) for c in "RGB"})
        with pytest.warns(UserWarning, match="scaled so the brightest pixel is 1"):
            img = load_photo(tmp_path / "s.exr")
        assert torch.allclose(img, ref, atol=1e-5)
