"""Photo-like capture targets made by the package itself (no real photo needed).

A procedural material of :mod:`tilegen_mi.data` is generated ``extent`` times larger than the target and a
window of it is cropped at a seeded offset, so the target is **not** tileable (its opposite edges come from
different places of the larger material). The window is rendered like a phone flash photo:

* the flash sits slightly beside the lens (``light_offset``), so the highlight is off-centre and the falloff
  is not exactly the capture model's;
* exposure gain and white-balance jitter;
* vignetting ``1 - v r^2`` (r = distance from the centre, 1 at the corners);
* sensor noise on the linear signal (shot noise ``~ sqrt(x)`` + read noise);
* clamp + gamma 2.2 (the display convention) and 8-bit quantisation;
* optionally (the benchmark): a render by another model (``render``, e.g. Mitsuba's ``principled`` BSDF with
  other specular, sheen and clearcoat), an extra off-axis flash falloff (``falloff_offset``: the ratio of
  the cos/d^2 irradiance of a flash moved there to the co-located one's, as when the flash is not aimed at
  the centre) and JPEG compression (``jpeg_quality``).

Everything is deterministic in (class, seed, res).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import torch

from ..errors import InputError
from ..maps.color import luminance
from ..maps.material import Material


@dataclass
class PhotoTarget:
    """A synthetic flash photo with its ground truth.

    Attributes:
        photo: (1, 3, res, res) display-encoded, 8-bit quantised values in [0, 1].
        material: the ground-truth (1, ...) material window shown in the photo (res x res, not periodic).
        pattern: (1, 1, res, res) pattern window for conditional classes (exactly aligned), else None.
        clean: (1, 3, res, res) linear render of ``material`` under the photo's light (no noise/vignetting).
        meta: parameters used.
    """

    photo: torch.Tensor
    material: Material
    pattern: Optional[torch.Tensor]
    clean: torch.Tensor
    meta: dict = field(default_factory=dict)


def photo_like_target(cls: str, seed: int, res: int = 256, extent: float = 1.5,
                      light_offset: tuple[float, float] | None = None, vignetting: float = 0.18,
                      shot_noise: float = 0.004, read_noise: float = 0.004, gain_jitter: float = 0.08,
                      wb_jitter: float = 0.04, pattern_res: Optional[int] = None, render=None,
                      falloff_offset: tuple[float, float] | None = None,
                      jpeg_quality: Optional[int] = None) -> PhotoTarget:
    """Make a phone-flash-like photo of a procedural material.

    Args:
        cls: material class.
        seed: procedural material seed (also seeds crop offset, jitter and noise).
        res: photo side in pixels.
        extent: the procedural material is ``round(extent * res)`` pixels (one period); the photo shows a
            ``res`` window of it (extent > 1 makes the photo non-tileable).
        light_offset: (x, y) of the flash beside the lens in plane units (the plane is 4 wide, 4 away);
            default: a seeded offset of about 0.15.
        vignetting: darkening at the corners (0 = none).
        shot_noise: shot-noise scale (std = shot_noise * sqrt(linear value)).
        read_noise: read-noise std (linear).
        gain_jitter: relative exposure jitter (uniform +-).
        wb_jitter: relative per-channel white-balance jitter (uniform +-).
        pattern_res: return the pattern at this side instead of ``res`` (a larger pattern gives a larger
            capture; it is cropped from a correspondingly larger window of the procedural material).
        render: ``render(material) -> (1, 3, res, res)`` linear radiance of the window under the photo's
            light (default: the built-in flash model with the light at ``light_offset``).
        falloff_offset: (x, y) in plane units: multiply by the irradiance ratio of a flash at (x, y, 4) to
            the co-located one on the plane (a brighter side and a darker side); None = none.
        jpeg_quality: JPEG-compress the 8-bit photo at this quality (None = none).

    Returns:
        A :class:`PhotoTarget`.
    """
    from ..data import sample_material
    from ..maps.color import tonemap
    from ..render import render_flash

    if res < 16:
        raise InputError(f"res must be >= 16, got {res}")
    if extent < 1:
        raise InputError(f"extent must be >= 1, got {extent}")
    g = torch.Generator().manual_seed(int(seed) * 7919 + 17)

    def u(a, b, shape=()):
        return a + (b - a) * torch.rand(shape, generator=g)

    big = max(res, int(round(extent * res)))
    if pattern_res is not None:
        big = max(big, int(pattern_res) + 8)
    mat, pat = sample_material(cls, int(seed), res=big)
    oy, ox = (int(v) for v in torch.randint(0, big, (2,), generator=g))
    rolled = mat.roll(-oy, -ox)
    win = rolled.map_tensors(lambda t: t[..., :res, :res]).replace(meta={**mat.meta, "window": [oy, ox, res]})
    pat_win = None
    if pat is not None:
        pr = res if pattern_res is None else int(pattern_res)
        pat_win = torch.roll(pat, (-oy, -ox), dims=(2, 3))[..., :pr, :pr].clone()
    if light_offset is None:
        ang = float(u(0, 2 * math.pi))
        light_offset = (0.15 * math.cos(ang), 0.15 * math.sin(ang))
    lp = (float(light_offset[0]), float(light_offset[1]), 4.0)
    gain = float(u(1 - gain_jitter, 1 + gain_jitter))
    wb = u(1 - wb_jitter, 1 + wb_jitter, (3,)).view(1, 3, 1, 1)
    with torch.no_grad():
        clean = render_flash(win, light_pos=lp) if render is None else render(win).detach().float()
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, res), torch.linspace(-1, 1, res), indexing="ij")
        r2 = (xx ** 2 + yy ** 2) / 2.0
        lin = clean * gain * wb * (1 - vignetting * r2)
        if falloff_offset is not None:
            lin = lin * _falloff_ratio(res, falloff_offset)
        sigma = torch.sqrt((shot_noise ** 2) * lin.clamp_min(0) + read_noise ** 2)
        lin = lin + sigma * torch.randn(lin.shape, generator=g)
        photo = torch.round(tonemap(lin) * 255.0) / 255.0
        if jpeg_quality is not None:
            photo = _jpeg(photo, int(jpeg_quality))
    meta = {"class": cls, "seed": int(seed), "res": int(res), "period": big, "offset": [oy, ox],
            "light_pos": list(lp), "gain": gain, "white_balance": wb.flatten().tolist(), "vignetting": vignetting,
            "shot_noise": shot_noise, "read_noise": read_noise, "renderer": "builtin" if render is None else "given",
            "falloff_offset": None if falloff_offset is None else list(falloff_offset), "jpeg_quality": jpeg_quality}
    return PhotoTarget(photo=photo.clamp(0, 1), material=win, pattern=pat_win, clean=clean, meta=meta)


def _falloff_ratio(res: int, offset: tuple[float, float]) -> torch.Tensor:
    """(1, 1, res, res): cos/d^2 irradiance of a flash at (x, y, 4) over that of the co-located flash."""
    from ..render import plane_points

    p = plane_points(res, res)

    def irr(lx, ly):
        d = torch.tensor([lx, ly, 4.0]).view(1, 3, 1, 1) - p
        d2 = (d * d).sum(1, keepdim=True)
        return d[:, 2:3] / d2.sqrt() / d2

    return irr(float(offset[0]), float(offset[1])) / irr(0.0, 0.0)


def _jpeg(img: torch.Tensor, quality: int) -> torch.Tensor:
    """Round-trip a (1, 3, H, W) display image in [0, 1] through 8-bit JPEG at ``quality``."""
    import io

    import numpy as np
    from PIL import Image

    a = (img[0].permute(1, 2, 0).clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="JPEG", quality=quality)
    b = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(b).permute(2, 0, 1)[None].contiguous()


def flash_falloff(res: int, light_pos=(0.0, 0.0, 4.0)) -> torch.Tensor:
    """(1, 1, res, res) radiance of a flat white Lambertian plane under the flash (cos / d^2 falloff), the
    reference signal of the highlight-leakage measure."""
    from ..render import render_flash

    white = Material.constant((res, res), albedo=(1.0, 1.0, 1.0), roughness=1.0, height=0.5)
    with torch.no_grad():
        return render_flash(white, light_pos=light_pos).mean(1, keepdim=True)


def highlight_leakage(albedo: torch.Tensor, falloff: torch.Tensor | None = None) -> float:
    """Pearson correlation, across pixels, of the albedo's luminance with the flash falloff.

    Near 0 when nothing of the flash is baked into the albedo; positive when the albedo brightens toward
    the highlight.

    Args:
        albedo: (1, 3, H, W) linear albedo.
        falloff: (1, 1, H, W) falloff image (default :func:`flash_falloff`).
    """
    lum, f, _ = _centred(albedo, falloff)
    den = (lum.norm() * f.norm()).clamp_min(1e-12)
    return float((lum * f).sum() / den)


def _centred(albedo: torch.Tensor, falloff: torch.Tensor | None):
    """Albedo luminance and falloff (rescaled to [0, 1]) as flat vectors with their means removed; the mean
    luminance third."""
    h, w = albedo.shape[-2:]
    if falloff is None:
        falloff = flash_falloff(h)
    if falloff.shape[-2:] != (h, w):
        falloff = torch.nn.functional.interpolate(falloff, size=(h, w), mode="bilinear", align_corners=False)
    lum = luminance(albedo.detach()).flatten().double()
    f = falloff.detach().flatten().double()
    f = (f - f.min()) / (f.max() - f.min()).clamp_min(1e-12)
    return lum - lum.mean(), f - f.mean(), lum.mean()


def leakage_amplitude(albedo: torch.Tensor, falloff: torch.Tensor | None = None) -> float:
    """How much brighter the albedo is under the flash, relative to its mean: the least-squares slope of the
    albedo's luminance on the flash falloff rescaled to [0, 1] (0 where the falloff is least, 1 at the
    highlight's centre), divided by the mean luminance.

    0.05 means the albedo brightens by 5 % of its mean from the darkest part of the falloff to the highlight's
    centre; negative values mean it darkens toward the flash. Unlike :func:`highlight_leakage`, a correlation,
    which does not depend on the albedo's contrast (an almost uniform albedo with an invisible gradient can
    correlate strongly), this is the size of the baked light in the albedo's own units. Invariant to the
    albedo's scale.

    Args:
        albedo: (1, 3, H, W) linear albedo.
        falloff: (1, 1, H, W) falloff image (default :func:`flash_falloff`).
    """
    lum, f, mean = _centred(albedo, falloff)
    slope = (lum * f).sum() / (f * f).sum().clamp_min(1e-12)
    return float(slope / mean.clamp_min(1e-12))


SHIFT_STEP = 32  # pixels between the circular shifts of the placement measures


def _shift_leakages(albedo: torch.Tensor, falloff: torch.Tensor | None, step: int) -> list[float]:
    """Signed :func:`highlight_leakage` of a periodic (1, 3, H, W) albedo at its circular shifts every ``step``
    pixels in both directions; the unshifted placement first."""
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    h, w = albedo.shape[-2:]
    if falloff is None:
        falloff = flash_falloff(h)
    return [highlight_leakage(torch.roll(albedo, (dy, dx), (2, 3)), falloff)
            for dy in range(0, h, step) for dx in range(0, w, step)]


def _mean_abs(vals: list[float]) -> float:
    return sum(abs(v) for v in vals) / len(vals)


def _z(vals: list[float]) -> float:
    """Standard score of ``vals[0]`` among all of ``vals``; 0 where they do not vary."""
    v = torch.tensor(vals, dtype=torch.float64)
    sd = float(v.std(unbiased=False))
    return float((v[0] - v.mean()) / sd) if sd > 1e-12 else 0.0


def placement_leakage(albedo: torch.Tensor, falloff: torch.Tensor | None = None, step: int = SHIFT_STEP) -> float:
    """Mean |:func:`highlight_leakage`| of a periodic albedo over its circular shifts (every ``step`` pixels in
    both directions): the leakage with the material's placement under the flash averaged out.

    A capture translates the material at random on every step, so where its layout sits under the flash at
    the final, unshifted pass is not chosen by the photo; a material with strong large-scale variation then
    correlates with the falloff at one placement by chance, with either sign. This measure does not depend
    on that placement: it is the level of correlation that the albedo's own large-scale variation gives.
    :func:`highlight_leakage` at the final placement above this level points to light baked into the albedo.

    Args:
        albedo: (1, 3, H, W) linear albedo of a periodic material.
        falloff: (1, 1, H, W) falloff image (default :func:`flash_falloff`).
        step: shift spacing in pixels (>= 1).
    """
    return _mean_abs(_shift_leakages(albedo, falloff, step))


def placement_leakage_z(albedo: torch.Tensor, falloff: torch.Tensor | None = None, step: int = SHIFT_STEP) -> float:
    """Standard score of the leakage at the final placement among the leakages of the albedo's circular shifts
    (every ``step`` pixels): (leakage − their mean) / their standard deviation, signed; 0 for a uniform albedo.

    The shifts keep the albedo's own structure and move it under the flash, so they are the leakages its
    structure gives by chance. A score near 0 means the final placement is an ordinary one; light baked into
    the albedo moves it toward the score of a pure bake, a uniform albedo lit by the flash, which is about
    +2.1 among its shifts (−2.1 when it darkens toward the flash). Unlike :func:`highlight_leakage`, whose
    chance level grows with the albedo's large-scale contrast, the score is in units of that chance level, so
    albedos of more and less structure compare; its mean over many photos is the systematic part. Invariant
    to the albedo's scale.

    Args:
        albedo: (1, 3, H, W) linear albedo of a periodic material.
        falloff: (1, 1, H, W) falloff image (default :func:`flash_falloff`).
        step: shift spacing in pixels (>= 1).
    """
    return _z(_shift_leakages(albedo, falloff, step))


def leakage_measures(albedo: torch.Tensor, size: int, periodic: bool = True) -> dict:
    """The leakage numbers of a capture from its (1, 3, H, W) linear albedo and the photo's side ``size``:
    ``leakage`` (:func:`highlight_leakage`) and ``leakage_amplitude`` (:func:`leakage_amplitude`) over the
    photo's window, rounded to 4 decimals, and, for a ``periodic`` material of exactly the photo's extent (its
    placements are its circular shifts), ``leakage_placement`` (:func:`placement_leakage`) and ``leakage_z``
    (:func:`placement_leakage_z`, 2 decimals) from one pass over the shifts."""
    seen = albedo[..., :size, :size]
    out = {"leakage": round(highlight_leakage(seen), 4), "leakage_amplitude": round(leakage_amplitude(seen), 4)}
    if periodic and tuple(albedo.shape[-2:]) == (size, size):
        vals = _shift_leakages(albedo, None, SHIFT_STEP)
        out["leakage_placement"] = round(_mean_abs(vals), 4)
        out["leakage_z"] = round(_z(vals), 2)
    return out


__all__ = ["PhotoTarget", "photo_like_target", "flash_falloff", "highlight_leakage", "leakage_amplitude",
           "placement_leakage", "placement_leakage_z", "leakage_measures"]
