"""Training options: :class:`TrainingOptions`, their checks, ``options.json`` and the resume rules.

A run's resolved options are written to ``RUN_DIR/options.json`` (the dataclass fields in field order;
``recipe_changes`` only once there are some) and read back on ``--resume``. On resume only the schedule
(:data:`RESUME_OVERRIDABLE`) and the recipe (:data:`RESUME_RECIPE`: loss weights, L_repeat's interval, learning
rate, bank refresh, EMA half-life, D's minibatch-stddev group) may change; a change is recorded in
``recipe_changes`` with the iteration it takes effect at.

A ``--snap-min`` longer than a quarter of a ``--minutes`` run is not refused: checkpoints are then written every
quarter of the run (:func:`tilegen_mi.training.loop.snap_seconds`), so a killed run loses at most that much;
:meth:`validate` says so when ``--snap-min`` exceeds the whole run.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ..classes import get_class
from ..errors import InputError, InputFileNotFound
from ..nets.ops import MinibatchStd
from ..system.cpu import PRECISIONS, check_precision  # arithmetic of a training step (re-exported)
from .state import portable_options


__all__ = ["PRECISIONS", "TrainingOptions", "RESUME_OVERRIDABLE", "RESUME_RECIPE", "OPTION_NAMES", "COMMAND_LINE", "default",
           "resolve_options", "load_options"]


@dataclass
class TrainingOptions:
    """Every option of a training run, with its default (the run folder's ``options.json``)."""

    res: int = 128                    # training resolution (a power of two >= 16)
    batch: int = 8                   # batch per process
    kimg: float = 200.0              # stop after this many thousand real images
    minutes: Optional[float] = None  # also stop (with a checkpoint) after this wall time
    lr: float = 0.002                # Adam learning rate of G (D: lr * r1_every / (r1_every + 1))
    r1_gamma: Optional[float] = None  # R1 weight; None: 0.0002 * res^2 / batch
    r1_every: int = 16               # lazy R1 interval (iterations)
    shift_weight: float = 1.0        # L_shift weight per iteration
    shift_every: int = 4             # L_shift interval (iterations)
    ema_kimg: float = 2.5            # half-life of G_ema, thousands of images
    ema_rampup: float = 0.05         # EMA ramp-up (fraction of the images seen)
    cache_size: int = 2048           # training items held in memory
    bank_refresh: float = 0.0        # procedural data: items of the bank replaced by fresh ones per kimg (0 = a
    #                                  fixed bank; see tilegen_mi.training.bank)
    seed: int = 0
    snap_min: float = 5.0            # minutes between checkpoints and sample sheets
    log_every: int = 20              # iterations between stats lines
    channel_base: int = 1024         # channels at size r: min(channel_max, channel_base / r)
    channel_max: int = 128
    z_dim: int = 128
    w_dim: int = 128
    map_layers: int = 4
    start_res: Optional[int] = None  # start grid size; None: res/4 (conditional) or res/16, at least 4
    enc_bottom: int = 4
    spatial_latent: int = 8          # unconditional models: channels of the spatial latent field
    threads: int = 1                 # torch CPU threads
    sample_count: int = 6            # rows of a sample sheet
    device: str = "auto"             # auto (CUDA when available, else CPU), cpu, cuda:0, ...
    mismatch_weight: float = 0.0     # conditional models: matching-aware D term (0 = off)
    mbstd_group: int = 4             # D's minibatch-stddev group size (samples whose spread D sees together;
    #                                  the batch is split into groups of this size)
    repeat_weight: float = 0.0       # unconditional models: weight of L_repeat, how much samples drawn at twice
    #                                  the training size repeat their layout at the training size (0 = off)
    repeat_every: int = 8            # L_repeat interval (iterations)
    phase_align: bool = True         # conditional models: phase-aligned generator (L_shift identically 0)
    noise_per_channel: bool = False  # one noise strength per feature channel instead of one per layer; may
    #                                  be switched on when resuming (each layer's strength is copied to its channels)
    feature_scale: Optional[float] = None  # procedural data: features this many times larger in pixels;
    #                                  None: the class value at this res (capture-scale features, see classes.py)
    feature_scale_jitter: float = 1.3  # procedural data: per-item scale feature_scale * jitter**u, u in [-1, 1]
    precision: str = "auto"          # auto: bf16 only where native and measured faster (tilegen_mi.system.cpu);
    #                                  bf16: autocast convolutions to bfloat16 (fp32 master weights, fp32 R1
    #                                  passes and demodulation); fp32: everything in float32
    # set when the run is created (from the class registry and the data source)
    material_class: Optional[str] = None
    data: Optional[str] = None
    procedural: bool = False
    conditional: Optional[bool] = None
    out_channels: Optional[int] = None
    # the compact state a resumed run folder was seeded from (``--resume`` on a folder without a checkpoint)
    from_state: Optional[str] = None
    # set by the trainer: the generator's normal intensity (from the data)
    height_scale: Optional[float] = None
    # loss-weight changes made on resume: [{"options": {...}, "iteration": N}, ...]
    recipe_changes: list = field(default_factory=list)
    # keys of an options.json that this version does not know (kept, written back unchanged)
    extra: dict = field(default_factory=dict, repr=False)

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def for_class(cls, material_class: str, **options) -> "TrainingOptions":
        """New-run options for ``material_class``: ``options`` over the defaults, then the per-class facts
        (conditional, channels) and the derived defaults (start_res, r1_gamma) filled in."""
        o = cls(material_class=material_class, **options)
        o.validate()
        mc = get_class(material_class)
        o.conditional, o.out_channels = mc.conditional, mc.channels
        if o.start_res is None:
            o.start_res = max(4, o.res // (4 if o.conditional else 16))
        if o.r1_gamma is None:
            o.r1_gamma = 0.0002 * o.res ** 2 / o.batch
        if o.feature_scale is None:
            o.feature_scale = mc.feature_scale_at(o.res) if o.procedural else 1.0
        return o

    def copy(self) -> "TrainingOptions":
        """An independent copy (``recipe_changes`` included)."""
        return dataclasses.replace(self, recipe_changes=[dict(c) for c in self.recipe_changes],
                                   extra=dict(self.extra))

    # -- checks ---------------------------------------------------------------------------------
    def validate(self) -> list[str]:
        """Raise :class:`~tilegen_mi.errors.InputError` (one line naming the option and the fix) for an
        option no run can use; return notices about options that work but not as one might expect."""
        def positive(name, value, kind="number"):
            if value is None or not value > 0:
                raise InputError(f"--{name.replace('_', '-')} must be a positive {kind}, got {value!r}")

        for name in ("batch", "res", "cache_size", "log_every", "mbstd_group", "repeat_every"):
            positive(name, getattr(self, name), "integer")
        for name in ("kimg", "lr", "snap_min", "ema_kimg"):
            positive(name, getattr(self, name))
        if self.minutes is not None:
            positive("minutes", self.minutes)
        if self.res < 16 or self.res & (self.res - 1):
            raise InputError(f"--res must be a power of two >= 16 (16, 32, 64, 128, ...), got {self.res}")
        if self.feature_scale is not None and not 0.1 <= self.feature_scale <= 16:
            raise InputError(f"--feature-scale must be in [0.1, 16], got {self.feature_scale!r}")
        if self.bank_refresh is None or not self.bank_refresh >= 0:
            raise InputError(f"--bank-refresh must be >= 0 items per kimg (0 = a fixed bank), got "
                             f"{self.bank_refresh!r}")
        if self.bank_refresh > 0 and self.data:
            raise InputError(f"--bank-refresh {self.bank_refresh:g} needs --procedural data: the items of --data "
                             f"{self.data} are fixed; drop --bank-refresh")
        if self.repeat_weight is None or not self.repeat_weight >= 0:
            raise InputError(f"--repeat-weight must be >= 0 (0 = off), got {self.repeat_weight!r}")
        if self.repeat_weight > 0 and self.material_class is not None and get_class(self.material_class).conditional:
            raise InputError(f"--repeat-weight applies to unconditional classes (stone, metal): a "
                             f"{self.material_class} model's layout follows its pattern; drop --repeat-weight")
        if not self.feature_scale_jitter >= 1:
            raise InputError(f"--feature-scale-jitter must be >= 1 (1 = no jitter), got {self.feature_scale_jitter!r}")
        check_precision(self.precision)
        if self.threads is None or self.threads < 1:
            raise InputError(f"--threads must be at least 1, got {self.threads!r}")
        if self.material_class is not None:
            get_class(self.material_class)
        notices = []
        if self.batch % self.mbstd_group:
            g = MinibatchStd.group_size(self.mbstd_group, self.batch)
            notices.append(f"--mbstd-group {self.mbstd_group} does not divide --batch {self.batch}: the "
                           f"discriminator uses groups of {g}")
        if self.minutes is not None and self.snap_min > self.minutes:
            notices.append(f"--snap-min {self.snap_min:g} is longer than the --minutes {self.minutes:g} run: "
                           f"checkpoints every {self.minutes / 4:g} min (a quarter of the run) instead")
        return notices

    # -- options.json ---------------------------------------------------------------------------
    def to_json(self, portable: bool = False) -> dict:
        """The ``options.json`` dict: every option in field order (``recipe_changes`` only when non-empty),
        then the unknown keys it was read with. ``portable``: as
        :func:`~tilegen_mi.training.state.portable_options` makes it, for the metadata of files that are
        committed or shared (checkpoints, generator files, compact states)."""
        d = {name: getattr(self, name) for name in OPTION_NAMES}
        if not d["recipe_changes"]:
            del d["recipe_changes"]
        d.update(self.extra)
        return portable_options(d) if portable else d

    @classmethod
    def from_json(cls, d: dict, source: str = "options.json") -> "TrainingOptions":
        """Options from an ``options.json`` dict. Keys that an older run folder lacks keep their default;
        keys this version does not know are kept in :attr:`extra` and written back."""
        if not isinstance(d, dict) or not isinstance(d.get("material_class"), str):
            raise InputError(f"{source}: not a training options file (no material_class); start the run again "
                             f"without --resume or restore the file")
        known = {k: v for k, v in d.items() if k in OPTION_NAMES}
        return cls(**known, extra={k: v for k, v in d.items() if k not in OPTION_NAMES})


OPTION_NAMES = tuple(f.name for f in dataclasses.fields(TrainingOptions) if f.name != "extra")
# the options given on the command line (the rest are set when the run is created)
COMMAND_LINE = OPTION_NAMES[:OPTION_NAMES.index("material_class")]
# options that may be changed when resuming (schedule only; everything else comes from options.json)
RESUME_OVERRIDABLE = ("kimg", "minutes", "snap_min", "log_every", "threads", "device", "precision")
#: options that describe the machine or the invocation rather than the run: a resume that does not give them
#: uses the default (``precision="auto"`` chooses again for the machine at hand, so a state trained in bf16 on
#: an AMX CPU does not continue in emulated bf16 on an AVX2 one; ``minutes`` limits one invocation, so a
#: state saved by a time-boxed run does not stop the next one after the same time)
RESUME_MACHINE = ("precision", "minutes")
# loss weights (L_repeat's with its interval), the learning rate, the bank refresh rate, the EMA half-life and D's
# minibatch-stddev group size (it has no weights) may also be changed on resume, and per-channel noise switched
# on; the run then follows the new recipe from that iteration on (recorded in options.json under recipe_changes)
RESUME_RECIPE = ("shift_weight", "r1_gamma", "lr", "mismatch_weight", "noise_per_channel", "bank_refresh", "ema_kimg",
                 "mbstd_group", "repeat_weight", "repeat_every")


def default(name: str):
    """The default of option ``name``."""
    return TrainingOptions.__dataclass_fields__[name].default


def load_options(run_dir) -> TrainingOptions:
    """The options of the run in ``run_dir`` (its ``options.json``)."""
    opt_file = Path(run_dir) / "options.json"
    if not opt_file.is_file():
        raise InputFileNotFound(f"{opt_file}: no options.json to resume from; start without --resume")
    try:
        d = json.loads(opt_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{opt_file}: not readable JSON ({e}); restore the file or start without --resume") from e
    return TrainingOptions.from_json(d, str(opt_file))


def _options_from_state(args, out: Path) -> TrainingOptions:
    """``--resume`` on a run folder without options.json: seed it from a compact state (``--from-state FILE``,
    else the class's committed state ``tilegen_mi/weights/resume/CLASS.safetensors``)."""
    import sys

    from .state import committed_state_path, load_state_file

    path = Path(getattr(args, "from_state", None) or committed_state_path(args.material_class))
    if not path.is_file():
        raise InputFileNotFound(f"{out / 'options.json'}: no run to resume and no compact state {path}; start "
                                f"without --resume, or pass --from-state FILE")
    _, meta = load_state_file(path)
    opts = TrainingOptions.from_json(meta["options"], str(path))
    if opts.material_class != args.material_class:
        raise InputError(f"{path} is a {opts.material_class!r} state, not {args.material_class!r}")
    for k in RESUME_OVERRIDABLE:
        if getattr(args, k, None) is not None:
            setattr(opts, k, getattr(args, k))
        elif k in RESUME_MACHINE:
            setattr(opts, k, default(k))
    opts.from_state = str(path)
    print(f"tilegen train: note: {out} has no run yet; seeding it from {path} ({meta['kimg']:.1f} kimg)",
          file=sys.stderr)
    return opts


def resolve_options(args) -> TrainingOptions:
    """Merge command line, defaults and (with ``--resume``) the run folder's options.json, then check them.

    ``args`` has ``material_class``, ``out``, ``resume``, ``data``, ``procedural`` and one attribute per
    command-line option (None: not given).
    """
    import sys

    out = Path(args.out)
    given = {k: getattr(args, k, None) for k in COMMAND_LINE}
    given = {k: v for k, v in given.items() if v is not None}
    fresh = not any((out / n).exists() for n in ("options.json", "checkpoint.safetensors", "checkpoint_prev.safetensors"))
    if args.resume:
        if fresh:  # a new machine: no run here yet, continue from a compact state
            opts = _options_from_state(args, out)
        else:
            opts = load_options(out)
            if opts.material_class != args.material_class:
                raise InputError(f"{out} was trained for {opts.material_class!r}, not {args.material_class!r}: "
                                 f"resume it as `tilegen train {opts.material_class}` or choose another --out")
            for k in RESUME_OVERRIDABLE:
                if k in given:
                    setattr(opts, k, given[k])
                elif k in RESUME_MACHINE:
                    setattr(opts, k, default(k))
        # a changed loss weight or learning rate applies from the resumed iteration on, from a run or a state
        changes = {k: given[k] for k in RESUME_RECIPE if k in given and given[k] != getattr(opts, k)}
        if changes.get("noise_per_channel") is False:
            raise InputError(f"{out} has one noise strength per channel; it cannot go back to one per layer: "
                             f"resume without --noise-per-layer")
        if changes:
            for k, v in changes.items():
                setattr(opts, k, v)
            opts.recipe_changes.append({"options": changes})
    else:
        if not args.data and not args.procedural:
            raise InputError("choose a data source: --procedural or --data DIR")
        if (out / "checkpoint.safetensors").exists():
            raise InputError(f"{out} already holds a checkpoint: pass --resume to continue it or choose a new --out")
        opts = TrainingOptions.for_class(args.material_class, data=str(args.data) if args.data else None,
                                         procedural=bool(args.procedural), **given)
    for note in opts.validate():
        print(f"tilegen train: note: {note}", file=sys.stderr)
    return opts
