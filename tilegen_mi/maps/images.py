"""Image files in and out: photos, patterns, single maps (PNG 8/16-bit, JPEG, EXR).

Reading (:func:`load_image`, :func:`load_photo`, :func:`load_pattern`):

* PNG of any bit depth and colour type (grey, grey+alpha, RGB, RGBA, palette). 16-bit files are decoded
  exactly (``/ 65535``): Pillow opens 16-bit grey as ``"I;16"`` (handled) but silently reduces 16-bit RGB/RGBA
  to 8 bits, so those are decoded here by a small PNG reader of our own. Every PNG's chunk structure and
  CRCs are checked first, so a truncated or corrupt file is an error, never a silently partial image.
* JPEG (EXIF orientation applied), and whatever else Pillow reads (TIFF, BMP, WebP, ...).
* OpenEXR through the ``OpenEXR`` package (float channels, linear); NaN/Inf is an error.

Values come back as they are stored: PNG/JPEG as display-encoded [0, 1] (photos are treated as gamma 2.2
when compared with renders), EXR as linear floats. Non-square images are centre-cropped with a warning
(``crop='center'``), kept (``'none'``) or refused (``'error'``); ``size`` resizes with an antialiased filter.

Writing (:func:`save_image`): PNG 8- or 16-bit, JPEG, EXR (float32), always atomically.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..errors import InputError, InputFileNotFound
from ..atomic import atomic_path
from .color import tonemap
from .exr import EXR_MAGIC, image_channels, is_exr, read_exr, write_exr
from .files import bad_file, check_file
from .png import PNG_MAGIC, decode_png16, encode_png, read_chunks, read_header
from .resample import center_crop, resize

__all__ = ["MAX_PIXELS", "check_pixels", "load_image", "load_photo", "load_pattern", "save_image", "decode_image", "quantize", "list_images",
           "IMAGE_SUFFIXES", "MODES", "CROPS", "LUMA"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".bmp", ".webp")
MODES = ("rgb", "gray", "rgba")
CROPS = ("center", "none", "error")
#: Largest image decoded (width x height); ``TILEGEN_MAX_PIXELS`` overrides it.
MAX_PIXELS = 64_000_000
#: Rec. 601 luma weights (what Pillow's ``convert('L')`` uses), applied in float to keep 16-bit precision.
LUMA = (0.299, 0.587, 0.114)


def check_pixels(path, width: int, height: int) -> None:
    """Refuse an image over :data:`MAX_PIXELS` (or ``TILEGEN_MAX_PIXELS``) before decoding it."""
    raw = os.environ.get("TILEGEN_MAX_PIXELS")
    try:
        limit = MAX_PIXELS if raw is None or not raw.strip() else int(float(raw))
    except (ValueError, OverflowError):
        limit = 0
    if limit < 1:
        raise InputError(f"TILEGEN_MAX_PIXELS={raw!r} is not a positive number of pixels; use e.g. "
                         f"TILEGEN_MAX_PIXELS={MAX_PIXELS} or unset it")
    if width * height > limit:
        raise bad_file(path, f"is {width}x{height} = {width * height / 1e6:.1f} Mpx, over the {limit / 1e6:.0f} Mpx "
                             f"limit", "downscale it first (captures use a few hundred pixels) or raise "
                                       "TILEGEN_MAX_PIXELS")


def decode_image(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Decode any supported image file to (H, W, C) float32 plus info, without colour conversion.

    Returns:
        ``(array, info)``: C is 1 (grey), 2 (grey+alpha), 3 (RGB) or 4 (RGBA); PNG/JPEG values in [0, 1]
        (integer codes divided by 255 or 65535), EXR values as stored (linear, may exceed 1).
        ``info`` has ``format`` ('PNG', 'JPEG', 'EXR', ...), ``bits`` (8, 16, 32 or 'float') and ``mode``.

    Raises:
        InputFileNotFound: the file does not exist (the message lists similar names).
        InputError: empty, truncated, corrupt or not an image; NaN/Inf in an EXR.
    """
    path = Path(path)
    check_file(path)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head[:4] == EXR_MAGIC:
        chans, _ = read_exr(path)
        return image_channels(path, chans), {"format": "EXR", "bits": "float", "mode": "+".join(sorted(chans))}
    if path.suffix.lower() == ".exr":
        raise bad_file(path, "has an .exr name but is not an OpenEXR file")
    if head == PNG_MAGIC:
        data = path.read_bytes()
        chunks = read_chunks(path, data)
        hdr = read_header(path, chunks)
        check_pixels(path, hdr["width"], hdr["height"])
        if hdr["bit_depth"] == 16 and hdr["color_type"] in (2, 4, 6):  # Pillow would drop to 8 bits
            arr = decode_png16(path, chunks, hdr)
            return arr.astype(np.float32) / 65535.0, {"format": "PNG", "bits": 16,
                                                      "mode": {2: "RGB", 4: "LA", 6: "RGBA"}[hdr["color_type"]]}
        return _decode_pillow(path, png_bits=hdr["bit_depth"])
    return _decode_pillow(path)


def _decode_pillow(path: Path, png_bits: int | None = None) -> tuple[np.ndarray, dict]:
    from PIL import Image, ImageOps, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            check_pixels(path, *im.size)
            im.load()
            fmt = im.format or path.suffix.lstrip(".").upper()
            if fmt in ("JPEG", "MPO", "TIFF", "WEBP"):
                im = ImageOps.exif_transpose(im)
            mode = im.mode
            if mode == "P" or mode == "PA":
                im = im.convert("RGBA" if ("transparency" in im.info or mode == "PA") else "RGB")
            elif mode in ("CMYK", "YCbCr", "LAB", "HSV", "RGBX", "RGBa"):
                im = im.convert("RGB")
            elif mode == "La":
                im = im.convert("LA")
            arr = np.asarray(im)
    except UnidentifiedImageError:
        raise bad_file(path, "is not an image file that can be read (expected PNG, JPEG, EXR, TIFF, ...)",
                   "check that the path points at an image") from None
    except Image.DecompressionBombError as e:
        raise bad_file(path, f"is too large to decode safely ({e})", "downscale it first") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise bad_file(path, f"the image data is truncated or corrupt ({e})") from None
    if arr.dtype == bool:
        arr, bits = arr.astype(np.float32), 1
    elif arr.dtype == np.uint8:
        arr, bits = arr.astype(np.float32) / 255.0, 8
    elif arr.dtype.kind == "u" and arr.dtype.itemsize == 2:  # "I;16", "I;16B", ...
        arr, bits = arr.astype(np.float32) / 65535.0, 16
    elif arr.dtype.kind in "iu":  # mode "I" (32-bit int): how Pillow <= 9 opened 16-bit grey PNGs
        hi = int(arr.max()) if arr.size else 0
        if png_bits not in (None, 16) or arr.min() < 0 or hi > 65535:
            raise bad_file(path, f"32-bit integer image with values up to {hi} has no known scale",
                       "save it as 8/16-bit PNG or as EXR")
        arr, bits = arr.astype(np.float32) / 65535.0, 16
    elif arr.dtype.kind == "f":
        arr, bits = arr.astype(np.float32), "float"
        if not np.isfinite(arr).all():
            raise bad_file(path, "contains NaN/Inf values", "replace them in the file before using it")
    else:
        raise bad_file(path, f"has an unsupported pixel type {arr.dtype} (mode {mode})", "save it as PNG or EXR")
    if arr.ndim == 2:
        arr = arr[..., None]
    return arr, {"format": fmt, "bits": bits, "mode": mode}


def _to_mode(path, arr: np.ndarray, mode: str) -> np.ndarray:
    c = arr.shape[-1]
    color, alpha = (arr[..., :3], arr[..., 3:4]) if c >= 3 else (arr[..., :1], arr[..., 1:2] if c == 2 else None)
    if alpha is not None and alpha.size == 0:
        alpha = None
    if mode == "rgb":
        return np.repeat(color, 3, -1) if color.shape[-1] == 1 else color
    if mode == "gray":
        if color.shape[-1] == 1:
            return color
        return (color * np.asarray(LUMA, np.float32)).sum(-1, keepdims=True)
    # rgba
    rgb = np.repeat(color, 3, -1) if color.shape[-1] == 1 else color
    return np.concatenate([rgb, alpha if alpha is not None else np.ones_like(rgb[..., :1])], -1)


def load_image(path: str | os.PathLike, mode: str = "rgb", size=None, crop: str = "center",
               resample: str = "area") -> torch.Tensor:
    """Read an image file as a float tensor.

    Args:
        path: PNG (1-16 bit, grey/RGB/RGBA/palette), JPEG, EXR, or another format Pillow reads.
        mode: ``'rgb'`` (grey expanded, alpha dropped), ``'gray'`` (colour -> Rec. 601 luma in float),
            or ``'rgba'`` (opaque alpha added when missing).
        size: optional int (square side) or (H, W) to resize to, after cropping (see :func:`resize`).
        crop: non-square images: ``'center'`` crops the centred square with a warning, ``'none'`` keeps
            the aspect (an int ``size`` then distorts it), ``'error'`` raises InputError.
        resample: filter for ``size``: ``'area'`` (default), ``'bicubic'``, ``'bilinear'``, ``'nearest'``.

    Returns:
        (1, C, H, W) float32 (C = 3, 1 or 4): PNG/JPEG values in [0, 1] exactly as encoded (display
        values for photos); EXR values as stored (linear).

    Raises:
        InputFileNotFound: no such file.
        InputError: bad ``mode``/``crop``, an unreadable/truncated/empty/non-image file, NaN in an EXR,
            or a non-square image with ``crop='error'``; the message names the file and the fix.
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}")
    if crop not in CROPS:
        raise InputError(f"crop must be one of {CROPS}, got {crop!r}")
    path = Path(path)
    arr, _ = decode_image(path)
    arr = _to_mode(path, arr, mode)
    img = torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1))).unsqueeze(0).float()
    h, w = img.shape[-2:]
    if h != w:
        if crop == "error":
            raise InputError(f"{path}: image is {w}x{h}, not square; crop it to a square or pass "
                             f"crop='center'.")
        if crop == "center":
            s = min(h, w)
            warnings.warn(f"{path}: {w}x{h} image is not square; using the centred {s}x{s} crop "
                          f"(pass crop='none' to keep the whole image).", stacklevel=2)
            img = center_crop(img)
    return resize(img, size, resample)


def load_photo(path: str | os.PathLike, size=None, crop: str = "center", resample: str = "area") -> torch.Tensor:
    """A flash photo as a display-encoded (1, 3, H, W) target in [0, 1].

    PNG/JPEG values are used as stored (display encoding, compared with ``tonemap(render)``, gamma 2.2);
    an EXR photo holds linear radiance and is tone-mapped with :func:`~tilegen_mi.maps.color.tonemap`.
    Arguments as in :func:`load_image`.
    """
    path = Path(path)
    img = load_image(path, "rgb", size=size, crop=crop, resample=resample)
    if is_exr(path):
        peak = float(img.max())
        if not peak > 0:
            raise bad_file(path, f"holds no light (every value <= 0, max {peak:g}): an all-black or all-negative "
                                 f"EXR", "check the exposure or pass the photo as it was shot")
        if peak > 1e4 or peak < 1e-4:  # a scaled radiance file: the capture fits a light scale, so normalise
            warnings.warn(f"{path}: linear values peak at {peak:g}; scaled so the brightest pixel is 1 (the capture "
                          f"fits the light intensity itself)", stacklevel=2)
            img = img / peak
        img = tonemap(img)
    return img.clamp(0.0, 1.0)


def load_pattern(path: str | os.PathLike, size=None, crop: str = "center", resample: str = "area") -> torch.Tensor:
    """A condition pattern as (1, 1, H, W) grey in [0, 1] (tile: 1 = brick, 0 = mortar).

    8/16-bit grey and RGB files are accepted (RGB is reduced to luma); EXR values are clamped to [0, 1].
    Arguments as in :func:`load_image`.
    """
    path = Path(path)
    img = load_image(path, "gray", size=size, crop=crop, resample=resample)
    return img.clamp(0.0, 1.0)



# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------
def _as_hwc(img) -> np.ndarray:
    """torch (1, C, H, W) / (C, H, W) / (H, W), or numpy (H, W, C) / (H, W) -> float32 (H, W, C)."""
    if isinstance(img, torch.Tensor):
        t = img.detach().to("cpu", torch.float32)
        if t.ndim == 4:
            if t.shape[0] != 1:
                raise ValueError(f"save_image writes one image, got a batch of {t.shape[0]}; index it "
                                 f"(img[i:i+1]) or save each image in a loop")
            t = t[0]
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3 or t.shape[0] not in (1, 2, 3, 4):
            raise ValueError(f"expected an image of shape (1, C, H, W), (C, H, W) or (H, W) with C in 1..4, "
                             f"got {tuple(img.shape)}")
        return t.permute(1, 2, 0).numpy()
    arr = np.asarray(img, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[-1] not in (1, 2, 3, 4):
        raise ValueError(f"expected a numpy image of shape (H, W, C) or (H, W) with C in 1..4, got {arr.shape}")
    return arr


def quantize(x: np.ndarray, bits: int) -> np.ndarray:
    """[0, 1] floats -> uint8 (bits=8) or uint16 (bits=16) codes, rounded to nearest, clamped."""
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits}")
    top = 255 if bits == 8 else 65535
    q = np.rint(np.clip(x, 0.0, 1.0) * top)
    return q.astype(np.uint8 if bits == 8 else np.uint16)


def save_image(path: str | os.PathLike, img, linear: bool = False, bits: int = 8, quality: int = 95) -> Path:
    """Write an image atomically; the format follows the suffix.

    Args:
        path: ``.png`` (8- or 16-bit), ``.jpg``/``.jpeg`` (8-bit), ``.exr`` (float32), or other Pillow formats.
        img: torch (1, C, H, W), (C, H, W) or (H, W), or numpy (H, W, C) / (H, W); C = 1 (grey), 3 or 4.
        linear: ``img`` holds linear radiance; PNG/JPEG output is then tone-mapped for display with
            :func:`~tilegen_mi.maps.color.tonemap` (clamp + gamma 2.2). With ``False`` (default) the values
            are display values in [0, 1] and written as they are (clamped). EXR always stores the values
            unchanged.
        bits: 8 or 16 for PNG.
        quality: JPEG quality.

    Returns:
        The written path.

    Raises:
        ValueError: bad shape, a batch of more than one image or NaN/Inf values.
        InputError: bad ``bits``, or a suffix that cannot hold the image.
    """
    path = Path(path)
    arr = _as_hwc(img)
    if not np.isfinite(arr).all():
        raise ValueError(f"save_image({path}): the image contains NaN/Inf values")
    suffix = path.suffix.lower()
    if suffix == ".exr":
        names = {1: ["Y"], 2: ["Y", "A"], 3: ["R", "G", "B"], 4: ["R", "G", "B", "A"]}[arr.shape[-1]]
        return write_exr(path, {n: arr[..., i] for i, n in enumerate(names)})
    if linear:
        arr = tonemap(arr)
    if bits not in (8, 16):
        raise InputError(f"save_image({path}): bits must be 8 or 16, got {bits}")
    if bits == 16 and suffix != ".png":
        raise InputError(f"save_image({path}): 16-bit output needs a .png file name")
    with atomic_path(path) as tmp:
        if suffix == ".png":
            tmp.write_bytes(encode_png(quantize(arr, bits)))
        else:
            from PIL import Image

            q = quantize(arr, 8)
            if q.shape[-1] == 1:
                q = q[..., 0]
            if suffix in (".jpg", ".jpeg") and q.ndim == 3 and q.shape[-1] in (2, 4):
                q = q[..., :3] if q.shape[-1] == 4 else q[..., 0]
            kw = {"quality": int(quality)} if suffix in (".jpg", ".jpeg") else {}
            try:
                Image.fromarray(q).save(tmp, **kw)
            except (KeyError, ValueError) as e:
                raise InputError(f"save_image({path}): cannot write this format ({e}); use .png, .jpg or "
                                 f".exr") from None
    return path


def list_images(folder: str | os.PathLike, suffixes: Sequence[str] = IMAGE_SUFFIXES) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileNotFound(f"{folder}: no such folder; check the path")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)

