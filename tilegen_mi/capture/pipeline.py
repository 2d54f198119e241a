"""The capture job: one pipeline for one photo, for several photos and for the demo.

:func:`run_capture` runs a :class:`CaptureJob` through the same steps every time:

1. **preflight** (:func:`preflight`), before any work: the output folder
   (:class:`~tilegen_mi.output.OutputFolder`, kind ``capture``), the export formats and their packages, the
   photos' geometries and every scene (capture scene, per-photo scenes, the tiled preview scene), the memory
   the optimisation needs, and the model (:func:`tilegen_mi.nets.load_model`, the one resolver);
2. **inputs**: photos and pattern read and checked (:func:`~tilegen_mi.capture.inputs.load_inputs`);
3. **optimise**: :func:`~tilegen_mi.capture.loop.capture` (several photos through the
   :class:`~tilegen_mi.capture.multi.PhotoViews` hook);
4. **write**, **export** and **validation** of a left-out photo, all inside one atomic swap of the capture
   folder, so an interrupted or failing step leaves the previous folder as it was.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import torch

from ..errors import InputError, InputFileNotFound, SceneError, notice
from ..output import OutputFolder
from .options import CaptureOptions, CaptureResult

__all__ = ["CaptureJob", "Prepared", "preflight", "run_capture", "capture_memory_bytes", "check_capture_memory",
           "CAPTURE_BASE_BYTES", "CAPTURE_BYTES_PER_PIXEL", "VIEW_BYTES_PER_PIXEL"]

#: Capture memory model (measured on the project's CPU runs): a fixed part for torch, Dr.Jit and the models,
#: bytes per material pixel for the generator activations kept for backward, the renderer's wavefront state
#: and the loss pyramids, and bytes per capture pixel for every further photo's render and loss.
CAPTURE_BASE_BYTES = 400 * 2 ** 20
CAPTURE_BYTES_PER_PIXEL = 2048
VIEW_BYTES_PER_PIXEL = 1024


def capture_memory_bytes(size: int, scale: int = 1, views: int = 1) -> int:
    """Estimated peak memory of a capture at ``size`` pixels, a material ``scale`` times larger, ``views`` photos."""
    return int(CAPTURE_BASE_BYTES + CAPTURE_BYTES_PER_PIXEL * (int(size) * int(scale)) ** 2
               + VIEW_BYTES_PER_PIXEL * max(0, int(views) - 1) * int(size) ** 2)


def check_capture_memory(size: int, scale: int = 1, views: int = 1, available: int | None = None) -> None:
    """Refuse a capture whose estimated peak memory exceeds the memory available, naming the largest size
    that fits (:class:`~tilegen_mi.errors.InputError`)."""
    from ..system.memory import available_memory_bytes

    avail = int(available if available is not None else available_memory_bytes())
    need = capture_memory_bytes(size, scale, views)
    if need <= avail:
        return
    per = CAPTURE_BYTES_PER_PIXEL * max(1, scale) ** 2 + VIEW_BYTES_PER_PIXEL * max(0, views - 1)
    fit = int(((avail - CAPTURE_BASE_BYTES) / per) ** 0.5) // 64 * 64 if avail > CAPTURE_BASE_BYTES else 0
    raise InputError(f"--size {size}{f' x {scale}' if scale > 1 else ''}{f' with {views} photos' if views > 1 else ''} "
                     f"needs about {need / 2 ** 30:.1f} GiB, {avail / 2 ** 30:.1f} GiB are available: use --size "
                     f"{max(fit, 64)} or less (the optimisation runs at the photo's size), then `tilegen edit CAPTURE "
                     f"--size N` or a larger --pattern for a larger material")


@dataclass
class CaptureJob:
    """Everything one capture needs (the command line, the demo and library callers fill it in).

    Attributes:
        cls: material class.
        out: the capture folder.
        photos: photo files, a MaterialGAN-layout folder, or (1, 3, H, W) display tensors (in-memory photos).
        options: :class:`~tilegen_mi.capture.options.CaptureOptions`.
        pattern: pattern file or (1, 1, M, M) tensor (conditional classes).
        generator: ``--generator`` (file, run folder or folder of per-class models); None: the shipped model;
            or an already-loaded generator (a :func:`tilegen_mi.nets.load_model` result, so a batch worker
            loads each generator once for all its captures).
        scenes: Mitsuba scene per photo (several photos) or one scene replacing the flash scene (one photo).
        params: MaterialGAN-layout ``parameters.json`` with the photos' geometry.
        leave_out: index of a photo to leave out of the fit and validate on (written to ``OUT/validation``).
        exposure: ``free`` or ``fixed`` per-photo exposure gains (several photos).
        export: ``--export`` formats (a spec string or a list), None for none.
        tiled: render ``tiled_2x2.png``.
        inputs: provenance of in-memory inputs for ``run.json``.
        report: called with the result before it is written; returns keyword arguments for
            :func:`~tilegen_mi.capture.report.write_capture` (``extra``, ``extra_materials``, ``extra_images``).
        extra_owned: further names of the capture folder the job writes (its ``report`` outputs).
        notice: where notices go (stderr).
    """

    cls: str
    out: str | os.PathLike
    photos: Sequence
    options: CaptureOptions = field(default_factory=CaptureOptions)
    pattern: Any = None
    generator: Any = None
    scenes: Sequence[str] = ()
    params: Optional[str] = None
    leave_out: Optional[int] = None
    exposure: str = "free"
    export: Any = None
    tiled: bool = True
    inputs: Optional[dict] = None
    report: Optional[Callable[[CaptureResult], dict]] = None
    extra_owned: frozenset = frozenset()
    notice: Callable[[str], Any] = notice

    @property
    def multi(self) -> bool:
        """Whether this is a multi-photo capture (photos are fitted in their own geometries)."""
        first = self.photos[0] if self.photos else None
        return (len(self.photos) > 1 or self.params is not None or len(self.scenes) > 1
                or self.leave_out is not None
                or (isinstance(first, (str, os.PathLike)) and os.path.isdir(first)))


@dataclass
class Prepared:
    """What :func:`preflight` established: the checked output folder, the export formats, the photos with
    their views (several photos) and the left-out one, and the model."""

    out: OutputFolder
    export: list
    photos: list
    views: Optional[list] = None
    held: Optional[tuple] = None
    generator: Any = None


def preflight(job: CaptureJob) -> Prepared:
    """Every check a capture makes before it optimises (see the module docstring); returns what it found.

    Raises:
        TilegenError: one line naming the input and the fix.
    """
    from ..export import check_export_formats
    from ..render.scenes import check_scene, resolve_scene

    options = job.options.validate()
    if not job.photos:
        raise InputError("no photo given; pass a flash photo (PNG/JPEG/EXR)")
    out = OutputFolder(job.out, "capture", extra_owned=frozenset(job.extra_owned)).check()
    export = check_export_formats(job.export)
    photos, views, held = list(job.photos), None, None
    if job.multi:
        from .multi import photos_and_views

        photos, views = photos_and_views([str(p) for p in photos], list(job.scenes) or None, job.params)
        if job.leave_out is not None:
            k = int(job.leave_out)
            if not 0 <= k < len(photos) or len(photos) < 2:
                raise InputError(f"--leave-out {k}: needs at least 2 photos and 0 <= K < {len(photos)}")
            held = (photos[k], views[k])
            photos, views = photos[:k] + photos[k + 1:], views[:k] + views[k + 1:]
        if options.scene is not None:
            raise InputError("--scene with several photos gives each photo's geometry: pass it once per photo")
    else:
        scene = job.scenes[0] if job.scenes else options.scene
        if scene is not None:
            try:  # a missing file, a folder or a device: one line naming the option
                resolve_scene(scene)
            except (InputFileNotFound, SceneError) as e:
                raise type(e)(f"--scene: {e}") from None
            job.options = options = dataclasses.replace(options, scene=str(scene)).validate()
        if options.renderer == "mitsuba":
            check_scene(options.scene or "flash")
    for p in photos + ([held[0]] if held else []):
        if isinstance(p, (str, os.PathLike)) and not Path(p).is_file():
            raise InputFileNotFound(f"{p}: no such photo; check the path")
    if job.tiled:
        check_scene("preview")
    G = None
    if options.method == "gan":
        from ..nets import load_model

        loaded = job.generator is not None and not isinstance(job.generator, (str, os.PathLike))
        G = job.generator if loaded else load_model(job.cls, job.generator)[0]
        if not G.cfg.conditional:
            job.options = options = _fit_size(G, options, job.notice)
    check_capture_memory(options.size, options.scale or 1, views=len(photos))
    return Prepared(out, export, photos, views, held, G)


def _fit_size(G, options: CaptureOptions, notice) -> CaptureOptions:
    """Round ``options.size`` to a side that an unconditional generator draws, with a notice, as ``tilegen
    generate`` and ``edit`` do. With ``--scale`` (material side size x scale) the capture's own check names
    the fix instead."""
    if options.scale not in (None, 1) or (m := G.fit_size(options.size, notice)) == options.size:
        return options
    return dataclasses.replace(options, size=m).validate()


def _load_photo_tensor(p, size: int) -> torch.Tensor:
    from ..maps import load_photo

    return p if isinstance(p, torch.Tensor) else load_photo(p, size=size)


def run_capture(job: CaptureJob, prepared: Optional[Prepared] = None) -> tuple[CaptureResult, Path]:
    """Run the job (see the module docstring); returns (result, capture folder). ``prepared``: the result of
    an earlier :func:`preflight` of this job (else it runs first).

    Raises:
        TilegenError: bad input (before any work), a diverged optimisation, an output that cannot be written.
    """
    from .inputs import check_inputs, load_inputs
    from .loop import capture

    prep = prepared or preflight(job)
    options, notice = job.options, job.notice
    first = prep.photos[0]
    if isinstance(first, torch.Tensor):  # in-memory photo (demo, library callers)
        pattern = job.pattern if isinstance(job.pattern, torch.Tensor) or job.pattern is None else None
        if pattern is None and job.pattern is not None:
            from ..maps import load_pattern

            pattern = load_pattern(job.pattern)
        photo, info = first, dict(job.inputs or {"photo": "<tensor>"})
        _, _, m, _ = check_inputs(photo, job.cls, pattern, options.method, options.size, options.scale)
    else:
        photo, pattern, info = load_inputs(first, job.cls, job.pattern, size=options.size, method=options.method,
                                           scale=options.scale, notice=notice)
        m = options.size * int(info.get("material_scale") or options.scale or 1)
    check_capture_memory(options.size, max(1, m // options.size), views=len(prep.photos))
    if prep.views is not None:
        from .multi import capture_multi

        photos = torch.cat([photo] + [_load_photo_tensor(p, options.size) for p in prep.photos[1:]], 0)
        info["photos"] = [str(p) for p in prep.photos]
        res = capture_multi(photos, prep.views, job.cls, pattern=pattern, generator=prep.generator, options=options,
                            renderer=options.renderer, exposure=job.exposure)
    else:
        res = capture(photo, job.cls, pattern=pattern, generator=prep.generator, options=options)
    for e in res.events:
        notice(f"notice: {e}")
    write_kw = dict(job.report(res) if job.report is not None else {})
    with prep.out.write() as tmp:
        record = _write(res, tmp, info, job.tiled, write_kw, prep.views is not None)
        if prep.export:
            from ..export import export_material

            record["export"] = {fmt: os.path.relpath(path, tmp) for fmt, path in
                                export_material(tmp / "material", prep.export, tmp / "export").items()}
        if prep.held is not None:
            from .validate import validate

            rep = validate(tmp, prep.held[0], prep.held[1], out_dir=tmp / "validation", renderer=options.renderer)
            record["validation"] = {k: rep[k] for k in ("photo", "style_distance", "mean_colour_error",
                                                        "highlight_offset", "peak_error")}
        from .report import finish_capture

        finish_capture(tmp, record)
    for fmt, rel in record.get("export", {}).items():
        notice(f"export {fmt}: {prep.out.path / rel}")
    if prep.held is not None:
        v = record["validation"]
        notice(f"left-out photo {v['photo']}: style distance {v['style_distance']:.4g}, mean-colour error "
               f"{v['mean_colour_error']:.4g}, highlight offset {v['highlight_offset']:.3g} -> "
               f"{prep.out.path / 'validation'}")
    return res, prep.out.path


def _write(res: CaptureResult, tmp: Path, info: dict, tiled: bool, write_kw: dict, multi: bool) -> dict:
    from .report import write_capture

    if not multi:
        return write_capture(res, tmp, inputs=info, tiled=tiled, **write_kw)
    from .multi import views_sheet

    first = dataclasses.replace(res, render=res.render[:1], target=res.target[:1])
    extra = dict(write_kw.pop("extra", None) or {})
    extra.update(views=res.material.meta.get("views"), exposure_gains=res.material.meta.get("exposure_gains"),
                 per_photo_style=res.final.get("per_photo_style"))
    images = dict(write_kw.pop("extra_images", None) or {})
    images["views.png"] = views_sheet(res.target, res.render)
    return write_capture(first, tmp, inputs=info, tiled=tiled, extra=extra, extra_images=images, **write_kw)
