"""``tilegen validate CAPTURE_DIR PHOTO (--scene XML | --params parameters.json --index K)``: does a captured
material, rendered under a light it was not captured with, look like a photo taken under that light?

The capture folder's material (``CAPTURE_DIR/material``, or a material folder) is rendered in the photo's
geometry (:mod:`.views`; rectified, :mod:`tilegen_mi.render.rectified`, Mitsuba by
default) with the capture's light scale, and compared with the photo (display values):

- ``style_distance``: Gram style distance (the capture loss's feature extractor, ``default``);
- ``mean_colour_error``: mean over RGB of |mean(render) - mean(photo)|;
- ``highlight_offset``: distance (plane units; the plane side is 4) between the highlight centres: the
  centroid of the brightest 2 % of the 32x32 downsampled luminance;
- ``peak_error``: relative difference of the highlight peaks (max of the 16x16 downsampled luminance);
- ``pixel_error``: mean |render - photo|, meaningful where the material is pixel-aligned with the photo
  (per-pixel captures of the same photo set); for GAN captures ``pixel_aligned`` is False and the value is
  given for reference only (a GAN capture matches the photo's statistics, not its pixels);
- ``exposure_fit``: the gain that best matches the mean linear brightness, and ``mean_colour_error_fit``
  after applying it (separates an exposure difference from a material error).

Writes ``validate.json`` and ``validate.png`` (photo | render | 4 x |difference|) into ``--out``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Optional

import torch

from ..errors import InputError, InputFileNotFound
from ..maps.color import luminance, tonemap
from ..maps.resample import resize
from ..output import OutputFolder

__all__ = ["validate", "compare_images", "highlight_centre", "pattern_contrast", "align_pattern", "contrast_kept",
           "add_arguments", "run"]


def highlight_centre(img: torch.Tensor, plane_size: float = 4.0, top: float = 0.02) -> tuple[float, float, float]:
    """(x, y, peak) of a display image's highlight: centroid (plane units) of the brightest ``top`` fraction
    of its 32x32 luminance, and the maximum of the 16x16 luminance."""
    small = resize(luminance(img.float()), 32, "bilinear")[0, 0]
    thr = torch.quantile(small.flatten(), 1.0 - top)
    w = (small >= thr).float() * small
    ys, xs = torch.meshgrid(torch.arange(32.0), torch.arange(32.0), indexing="ij")
    cx = float((w * xs).sum() / w.sum().clamp_min(1e-12))
    cy = float((w * ys).sum() / w.sum().clamp_min(1e-12))
    peak = float(resize(luminance(img.float()), 16, "bilinear").max())
    return ((cx + 0.5) / 32 - 0.5) * plane_size, -((cy + 0.5) / 32 - 0.5) * plane_size, peak


def pattern_contrast(img: torch.Tensor, pattern: torch.Tensor) -> dict:
    """Brick/grout (or leather face/crease) contrast of a display image against its pattern.

    The pattern (1, 1, M, M; > 0.5 = brick face) is resized to the image, then aligned by the circular shift
    with the strongest absolute correlation between the image's luminance and the pattern (a photo's pattern
    can be off by a few pixels, a generator can move features by a sub-stride phase); the contrast is mean
    luminance inside / mean luminance outside.

    Returns:
        ``{"contrast": inside / outside, "inside", "outside", "shift": [dy, dx], "correlation"}``.
    """
    lum = luminance(img.detach().float())[0, 0]
    q, shift, c = align_pattern(img, pattern)
    inside, outside = float(lum[q].mean()), float(lum[~q].mean())
    return {"contrast": inside / max(outside, 1e-6), "inside": inside, "outside": outside, "shift": shift,
            "correlation": c}


def align_pattern(img: torch.Tensor, pattern: torch.Tensor) -> tuple[torch.Tensor, list, float]:
    """The pattern's region mask in an image's frame: ``(mask, [dy, dx], correlation)``.

    ``pattern`` (1, 1, M, M; > 0.5 = brick face) is resized to the image (1, 3, N, N) and rolled by the
    circular shift with the strongest absolute correlation between the image's luminance and the pattern;
    ``mask`` is the (N, N) bool map of the faces, ``[dy, dx]`` the shift (wrapped to [-N/2, N/2]) and
    ``correlation`` the normalised correlation at it.
    """
    lum = luminance(img.detach().float())[0, 0]
    n = lum.shape[-1]
    p = (resize(pattern.detach().float(), n, "bilinear")[0, 0] > 0.5).float()
    a, b = lum - lum.mean(), p - p.mean()
    corr = torch.fft.ifft2(torch.fft.fft2(a) * torch.fft.fft2(b).conj()).real / (a.norm() * b.norm()).clamp_min(1e-12)
    k = int(corr.abs().flatten().argmax())
    dy, dx = k // n, k % n
    q = torch.roll(p, (dy, dx), (0, 1)) > 0.5
    return q, [int(dy if dy <= n // 2 else dy - n), int(dx if dx <= n // 2 else dx - n)], float(corr.flatten()[k])


def contrast_kept(photo_contrast: float, render_contrast: float, factor: float = 1.5) -> bool:
    """Whether a re-render keeps a photo's pattern contrast: the same side of 1 and within ``factor``."""
    same_side = (photo_contrast - 1.0) * (render_contrast - 1.0) > 0
    r = render_contrast / max(photo_contrast, 1e-6)
    return bool(same_side and 1 / factor <= r <= factor)


def compare_images(render_disp: torch.Tensor, photo: torch.Tensor, extractor=None,
                   pixel_aligned: bool = False) -> dict:
    """The validation metrics of one display render against one display photo (both (1, 3, N, N))."""
    from ..features import get_extractor, style_distance

    ex = get_extractor() if extractor is None else extractor
    r = render_disp.detach().float().clamp(0, 1)
    p = resize(photo.detach().float(), r.shape[-1], "bilinear").clamp(0, 1)
    with torch.no_grad():
        sd = float(style_distance(r, p, ex)[0])
    rx, ry, rpk = highlight_centre(r)
    px, py, ppk = highlight_centre(p)
    lin_r, lin_p = r.clamp_min(0) ** 2.2, p ** 2.2
    gain = float(lin_p.mean() / lin_r.mean().clamp_min(1e-8))
    fit = (lin_r * gain).clamp(0, 1) ** (1 / 2.2)
    return {"style_distance": sd,
            "mean_colour_error": float((r.mean((2, 3)) - p.mean((2, 3))).abs().mean()),
            "highlight_render": [rx, ry], "highlight_photo": [px, py],
            "highlight_offset": float(((rx - px) ** 2 + (ry - py) ** 2) ** 0.5),
            "peak_error": float(abs(rpk - ppk) / max(ppk, 1e-6)),
            "pixel_error": float((r - p).abs().mean()), "pixel_aligned": bool(pixel_aligned),
            "exposure_fit": gain, "mean_colour_error_fit": float((fit.mean((2, 3)) - p.mean((2, 3))).abs().mean())}


def _capture_material(capture_dir: Path):
    from ..maps import load_material

    cand = capture_dir / "material"
    folder = cand if cand.is_dir() else capture_dir
    try:
        mat = load_material(folder)
    except FileNotFoundError as e:
        raise InputFileNotFound(f"{capture_dir}: no captured material (expected {cand}/ from tilegen capture)") from e
    rec = {}
    if (capture_dir / "run.json").is_file():
        try:
            rec = json.loads((capture_dir / "run.json").read_text())
        except ValueError:
            rec = {}
    return mat, rec


def validate(capture_dir, photo, view, out_dir: Optional[str] = None, renderer: str = "mitsuba",
             light_scale: Optional[float] = None, extractor=None) -> dict:
    """Render the capture in ``view`` and compare it with ``photo`` (a path or a (1, 3, H, W) display tensor).

    Returns:
        The metrics of :func:`compare_images` plus the view and what was rendered; with ``out_dir`` also
        writes ``validate.json`` and ``validate.png`` there.
    """
    from ..maps import load_photo
    from ..render.rectified import rectified_renderer

    out_folder = OutputFolder(out_dir, "validation").check() if out_dir is not None else None

    capture_dir = Path(capture_dir)
    mat, rec = _capture_material(capture_dir)
    meta = mat.meta or {}
    n = int(meta.get("capture_size") or (rec.get("options") or {}).get("size") or mat.size[-1])
    n = min(n, mat.size[-1])
    if isinstance(photo, (str, os.PathLike)):
        if not Path(photo).is_file():
            raise InputFileNotFound(f"{photo}: no such photo")
        photo_name = str(photo)
        photo = load_photo(photo, size=n)
    else:
        photo_name = "<tensor>"
    if light_scale is not None and not (isinstance(light_scale, (int, float)) and math.isfinite(light_scale)
                                        and light_scale > 0):
        raise InputError(f"--light-scale must be a positive finite number (1 = the capture's flash power), got "
                         f"{light_scale!r}")
    ls = light_scale if light_scale is not None else float(meta.get("light_scale") or
                                                           (meta.get("capture") or {}).get("light_scale") or 1.0)
    window = mat.map_tensors(lambda t: t[..., :n, :n]) if mat.size != (n, n) else mat
    r = rectified_renderer([view], renderer)
    with torch.no_grad():
        img = r(window, light_scale=ls)
    disp = tonemap(img)
    method = meta.get("method") or (rec.get("options") or {}).get("method")
    out = compare_images(disp, photo, extractor, pixel_aligned=(method == "pixel"))
    out.update({"capture": str(capture_dir), "photo": photo_name, "view": view.to_dict(), "light_scale": ls,
                "method": method, "renderer": renderer, "size": n})
    if method != "pixel":
        out["alignment_note"] = "GAN capture: not pixel-aligned with the photo; pixel_error is for reference only"
    if out_folder is not None:
        from ..sheets import labelled_row

        p = resize(photo.float(), n, "bilinear").clamp(0, 1)
        with out_folder.write() as d:
            labelled_row([p, disp.clamp(0, 1), ((disp - p).abs() * 4).clamp(0, 1)],
                         ["photo", "render", "4x |diff|"], d / "validate.png",
                         title=f"{view.name}: style {out['style_distance']:.3g}, colour err "
                               f"{out['mean_colour_error']:.3g}")
            (d / "validate.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


# -- CLI ----------------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    p.add_argument("capture", help="capture folder (from tilegen capture) or material folder")
    p.add_argument("photo", help="rectified photo to validate against")
    p.add_argument("--scene", default=None, help="Mitsuba scene XML with the photo's camera and point light")
    p.add_argument("--params", default=None, help="MaterialGAN-layout parameters.json holding the photo's geometry")
    p.add_argument("--index", type=int, default=None, help="the photo's index in --params")
    p.add_argument("--renderer", choices=("mitsuba", "builtin"), default="mitsuba", help="renderer (default mitsuba)")
    p.add_argument("--light-scale", type=float, default=None, help="light multiplier (default: the capture's)")
    p.add_argument("--out", default=None, help="folder for validate.json / validate.png (default CAPTURE/validation)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args) -> int:
    from .views import flash_view, view_from_scene, views_from_params

    if args.scene and args.params:
        raise InputError("give either --scene or --params/--index, not both")
    if args.params is not None:
        if args.index is None:
            raise InputError(f"--params {args.params}: also give --index K (which image of the file the photo is)")
        views = views_from_params(args.params)
        if not 0 <= args.index < len(views):
            raise InputError(f"--index {args.index}: {args.params} has {len(views)} images (0..{len(views) - 1})")
        view = views[args.index]
    elif args.scene is not None:
        view = view_from_scene(args.scene)
    else:
        view = flash_view()
    out = args.out or os.path.join(args.capture, "validation")
    OutputFolder(out, "validation").check()  # before any work
    rep = validate(args.capture, args.photo, view, out_dir=out, renderer=args.renderer, light_scale=args.light_scale)
    if args.json:
        print(json.dumps(rep, indent=1))
    else:
        print(f"{args.photo}: style distance {rep['style_distance']:.4g}, mean-colour error "
              f"{rep['mean_colour_error']:.4g} (after exposure fit x{rep['exposure_fit']:.3g}: "
              f"{rep['mean_colour_error_fit']:.4g}), highlight offset {rep['highlight_offset']:.3g}, peak error "
              f"{rep['peak_error']:.3g}, pixel error {rep['pixel_error']:.4g}"
              f"{'' if rep['pixel_aligned'] else ' (not pixel-aligned)'} -> {out}")
    return 0
