"""Output folders: one owner for every folder a command writes, and the one free-space setting.

Each command names its output kind (:data:`KINDS`: the marker file that identifies a previous output of that
kind and every name the command owns). :class:`OutputFolder` then

* checks the folder once, before any long work (:meth:`OutputFolder.check`): no file or broken link in the
  way (also as a parent), not a non-empty folder of something else (no marker), not a protected folder (the
  input an export reads), a place where a file can really be created, and at least :func:`min_free_mb` MB
  free — ``TILEGEN_MIN_FREE_MB``, the one free-space setting of every command;
* writes a *result folder* as one atomic swap (:meth:`OutputFolder.write`): the new folder is built in a
  temporary sibling and exchanged with the previous one. Entries of the previous folder that the command does
  not own (the user's own files) are kept; owned entries that this run did not write are gone, so a per-pixel
  capture that replaces a GAN capture leaves no stale latent behind;
* or writes a *run folder* file by file (:meth:`OutputFolder.file` atomically, :meth:`OutputFolder.append`
  for logs): training runs and datasets, which are extended while they exist.

Every error is a :class:`~tilegen_mi.errors.TilegenError` (one line naming the option, the path and the fix).
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional

from .atomic import atomic_path, clean_stale
from .errors import InputError, OutputError

__all__ = ["OutputKind", "OutputFolder", "KINDS", "MATERIAL_FILES", "min_free_mb", "check_output_file",
           "DEFAULT_MIN_FREE_MB"]

#: free space (MB) an output needs before long work starts, unless ``TILEGEN_MIN_FREE_MB`` says otherwise
DEFAULT_MIN_FREE_MB = 64.0

#: every name :func:`tilegen_mi.maps.io.save_material` writes into a material folder
MATERIAL_FILES = frozenset({"albedo.png", "height.png", "roughness.png", "metallic.png", "normal.png", "orm.png",
                            "maps.exr", "material.json"})
#: the editable latent of a GAN capture (and of an edit)
LATENT_FILES = frozenset({"latent.safetensors", "latent.json"})
#: the previews written beside a generated or edited material
PREVIEW_FILES = frozenset({"flash.png", "pattern.png", "tiled_2x2.png", "viewer.html"})


@dataclass(frozen=True)
class OutputKind:
    """What a command writes: ``marker`` (a file that only a previous output of this kind holds; None: any
    folder may be written into), ``owns`` (names, or a predicate on a name) and whether the folder is a
    result (one swap) or a run folder (written file by file)."""

    label: str
    marker: tuple = ()
    owns: frozenset | Callable[[str], bool] = frozenset()
    run_folder: bool = False

    def owned(self, name: str) -> bool:
        return self.owns(name) if callable(self.owns) else name in self.owns


def _generated(name: str) -> bool:
    return name in {"generate.json", "export"} or re.fullmatch(r"[a-z]+_seed\d{4,}", name) is not None


def _rectified(name: str) -> bool:
    return name in {"parameters.json", "rectify.json", "detections.png"} or re.fullmatch(r"\d+\.png", name) is not None


#: every output kind of the package (one place for the names each command owns)
KINDS: dict[str, OutputKind] = {
    "capture": OutputKind("capture output", ("run.json",), frozenset(
        {"material", "target.png", "pattern.png", "render.png", "tiled_2x2.png", "loss.png", "run.json",
         "report.html", "viewer.html", "views.png", "validation", "export", "ground_truth", "truth_render.png"})
        | LATENT_FILES),
    "edit": OutputKind("edit output", ("edit.json",),
                       MATERIAL_FILES | PREVIEW_FILES | LATENT_FILES | {"edit.json", "export"}),
    "generate": OutputKind("generate output", ("generate.json",), _generated),
    "material": OutputKind("material folder", ("material.json",), MATERIAL_FILES),
    "validation": OutputKind("validation output", ("validate.json",), frozenset({"validate.json", "validate.png"})),
    # tilegen rectify: the capture layout (00.png, ..., parameters.json) with its record
    "rectify": OutputKind("rectified photo folder", ("rectify.json",), _rectified),
    "export": OutputKind("export folder"),  # exports into any folder; replaces only the files it writes
    "dataset": OutputKind("dataset", ("manifest.json",), run_folder=True),
    # a batch folder: one capture folder per photo (each written in its own swap), summary.json, index.html
    "batch": OutputKind("batch output", ("summary.json",), frozenset({"summary.json", "index.html", "contact.png"}),
                        run_folder=True),
    "run": OutputKind("training run", ("options.json", "checkpoint.safetensors"), run_folder=True),
}


def min_free_mb() -> float:
    """The free space (MB) every output needs before long work starts: ``TILEGEN_MIN_FREE_MB`` when set (a
    number >= 0), else :data:`DEFAULT_MIN_FREE_MB`.

    Raises:
        InputError: ``TILEGEN_MIN_FREE_MB`` is not a finite number >= 0 (``nan`` would switch the check off).
    """
    raw = os.environ.get("TILEGEN_MIN_FREE_MB")
    if raw is None or not raw.strip():
        return DEFAULT_MIN_FREE_MB
    try:
        v = float(raw)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v >= 0):
        raise InputError(f"TILEGEN_MIN_FREE_MB={raw!r} is not a number of megabytes >= 0; use e.g. "
                         f"TILEGEN_MIN_FREE_MB={DEFAULT_MIN_FREE_MB:g} or unset it")
    return v


def _nearest_existing(p: Path) -> Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable(base: Path, label: str, what: str) -> None:
    """A file can be created in ``base`` and it has :func:`min_free_mb` free."""
    need = min_free_mb()
    if not base.is_dir():
        raise OutputError(f"{label}: {base} is a file, not a folder; choose another {what}")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".tilegen-probe.{os.getpid()}-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{label}: cannot write in {base} ({e.strerror or e}); choose a writable folder for "
                          f"{what}") from None
    try:
        free = shutil.disk_usage(base).free / 2 ** 20
    except OSError:
        return
    if free < need:
        raise OutputError(f"{label}: only {free:.0f} MB free on {base} (at least {need:g} MB needed, "
                          f"TILEGEN_MIN_FREE_MB); free space or choose another {what}")


def check_output_file(path: str | os.PathLike, what: str = "--out") -> Path:
    """An output *file* (``render --out img.png``): not a folder, its folder writable with enough free space."""
    p = Path(path)
    label = f"{what} {p}"
    if p.is_dir():
        raise OutputError(f"{label}: is a folder, expected a file name; choose a file name for {what}")
    _check_writable(_nearest_existing(p.parent if str(p.parent) else Path(".")), label, what)
    return p


@dataclass
class OutputFolder:
    """The output folder of one command run (see the module docstring).

    Args:
        path: the folder (created when written; its parents too).
        kind: a key of :data:`KINDS`.
        option: the command-line option that named it (for messages).
        extra_owned: further names this run owns (e.g. the demo's ``ground_truth``).
        protect: folders the output must not be (an export must never replace the material it reads).
    """

    path: Path
    kind: str
    option: str = "--out"
    extra_owned: frozenset = frozenset()
    protect: tuple = ()
    checked: bool = field(default=False, init=False)

    def __post_init__(self):
        self.path = Path(os.path.abspath(os.path.expanduser(str(self.path))))
        if self.kind not in KINDS:
            raise ValueError(f"unknown output kind {self.kind!r}")
        self.extra_owned = frozenset(self.extra_owned)

    @property
    def spec(self) -> OutputKind:
        return KINDS[self.kind]

    def owns(self, name: str) -> bool:
        """Whether ``name`` (an entry of the folder) is written by this command."""
        return name in self.extra_owned or self.spec.owned(name)

    # -- checks -------------------------------------------------------------------------------------------
    def check(self) -> "OutputFolder":
        """Check the folder before any long work (see the module docstring); returns ``self``.

        Raises:
            OutputError: naming the option, the path and the fix.
            InputError: a bad ``TILEGEN_MIN_FREE_MB``.
        """
        p, what = self.path, self.option
        label = f"{what} {p}"
        if p.is_symlink():
            if not p.exists():
                raise OutputError(f"{label}: a broken link is in the way; remove it or choose another {what}")
            if p.is_dir():  # a link to a folder: write where it points, so the link keeps working
                import warnings

                real = Path(os.path.realpath(p))
                warnings.warn(f"{label} is a link; writing into the folder it points to, {real}", stacklevel=2)
                self.path = p = real
                label = f"{what} {p}"
        if p.exists() and not p.is_dir():
            raise OutputError(f"{label}: a file is in the way (the output is a folder); remove it or choose "
                              f"another {what}")
        for prot in self.protect:
            if p.exists() and p.resolve() == Path(prot).resolve():
                raise OutputError(f"{label}: is the input folder itself; choose another {what} so it stays "
                                  f"untouched")
        markers = self.spec.marker
        if markers and p.is_dir():
            visible = [e for e in p.iterdir() if not e.name.startswith(".")]
            if visible and not any((p / m).exists() for m in markers):
                raise OutputError(f"{label}: a non-empty folder that is not a previous {self.spec.label} (no "
                                  f"{markers[0]}); choose a new or empty folder for {what}")
        # a result folder is built beside itself and swapped in, so its parent must be writable too
        base = _nearest_existing(p if self.spec.run_folder and p.is_dir() else p.parent)
        _check_writable(base, label, what)
        self.checked = True
        return self

    # -- result folders: one swap -------------------------------------------------------------------------
    @contextlib.contextmanager
    def write(self) -> Iterator[Path]:
        """Yield a new, empty folder; when the block ends without an error it replaces :attr:`path` in one
        atomic swap (the user's own files of the previous folder are kept), else nothing changes."""
        if not self.checked:
            self.check()
        with atomic_path(self.path, owned=self.owns) as tmp:
            tmp.mkdir()
            yield tmp

    # -- run folders: file by file ------------------------------------------------------------------------
    def ensure(self) -> Path:
        """Create the (run) folder if needed and return it (the command checks it first with :meth:`check`;
        a library caller that prepared the folder itself may write into it directly)."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{self.option} {self.path}: cannot create the folder ({e.strerror or e}); choose "
                              f"another {self.option}") from None
        return self.path

    @contextlib.contextmanager
    def file(self, name: str) -> Iterator[Path]:
        """Yield a temporary path for file ``name`` of the folder; it replaces the file atomically."""
        with atomic_path(self.ensure() / name) as tmp:
            yield tmp

    def append(self, name: str, text: str) -> None:
        """Append ``text`` to the log file ``name`` (created if missing)."""
        try:
            with open(self.ensure() / name, "a") as f:
                f.write(text)
        except OSError as e:
            raise OutputError(f"{self.path / name}: cannot append ({e.strerror or e}); free space or choose "
                              f"another {self.option}") from None

    def clean(self) -> list[Path]:
        """Remove temporary siblings an interrupted earlier write of this folder left behind."""
        return clean_stale(self.path, max_age=0.0)


def owned_names(kind: str, extra: Optional[Iterable[str]] = None) -> Callable[[str], bool]:
    """The ownership predicate of an output kind (plus ``extra`` names)."""
    spec, more = KINDS[kind], frozenset(extra or ())
    return lambda name: name in more or spec.owned(name)
