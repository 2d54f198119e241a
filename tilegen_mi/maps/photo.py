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

import difflib
import os
import struct
import warnings
import zlib
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ..util import atomic_path
from .color import tonemap
from .resample import RESAMPLE, center_crop, parse_size, resize  # noqa: F401

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXR_MAGIC = b"\x76\x2f\x31\x01"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".bmp", ".webp")
MODES = ("rgb", "gray", "rgba")
CROPS = ("center", "none", "error")
#: Rec. 601 luma weights (what Pillow's ``convert('L')`` uses), applied in float to keep 16-bit precision.
LUMA = (0.299, 0.587, 0.114)


# ------------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------------
def _not_found(path: Path) -> FileNotFoundError:
    hint = ""
    parent = path.parent if str(path.parent) else Path(".")
    if parent.is_dir():
        near = difflib.get_close_matches(path.name, [p.name for p in parent.iterdir()], n=3, cutoff=0.6)
        if near:
            hint = f" Did you mean: {', '.join(near)}?"
    elif not parent.exists():
        hint = f" (the folder {parent} does not exist either)"
    return FileNotFoundError(f"{path}: no such file.{hint} Check the path (relative paths start at "
                             f"{os.getcwd()}).")


def _bad(path, problem: str, fix: str = "re-export or re-download the file") -> ValueError:
    return ValueError(f"{path}: {problem}; {fix}.")


# ------------------------------------------------------------------------------------------------
# PNG structure and our own 16-bit decoder / encoder
# ------------------------------------------------------------------------------------------------
def _png_chunks(path, data: bytes) -> list[tuple[bytes, bytes]]:
    """Split a PNG into (type, payload) chunks, checking lengths and CRCs; raises ValueError."""
    chunks, pos = [], 8
    while True:
        if pos + 8 > len(data):
            raise _bad(path, "PNG is truncated (it ends before the IEND chunk)")
        (n,), ctype = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        end = pos + 12 + n
        if end > len(data):
            raise _bad(path, f"PNG is truncated (chunk {ctype!r} needs {n} bytes, the file ends first)")
        payload = data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:end])
        if zlib.crc32(ctype + payload) & 0xFFFFFFFF != crc:
            raise _bad(path, f"PNG is corrupt (CRC mismatch in chunk {ctype!r})")
        chunks.append((ctype, payload))
        pos = end
        if ctype == b"IEND":
            return chunks


def _png_header(path, chunks) -> dict:
    if not chunks or chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        raise _bad(path, "PNG has no valid IHDR header")
    w, h, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    if w == 0 or h == 0:
        raise _bad(path, f"PNG has an empty size {w}x{h}")
    return {"width": w, "height": h, "bit_depth": depth, "color_type": ctype, "interlace": interlace}


_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def _unfilter(path, raw: bytes, h: int, stride: int, bpp: int) -> np.ndarray:
    """Undo PNG scanline filters: (h, stride) uint8 from (h * (stride + 1)) filtered bytes."""
    if len(raw) < h * (stride + 1):
        raise _bad(path, f"PNG image data is short ({len(raw)} of {h * (stride + 1)} bytes)")
    rows = np.frombuffer(raw, np.uint8, h * (stride + 1)).reshape(h, stride + 1)
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for y in range(h):
        ft, line = int(rows[y, 0]), rows[y, 1:]
        if ft == 0:
            cur = line.copy()
        elif ft == 1:  # Sub: running sum along each byte lane (uint8 wraps mod 256)
            cur = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
        elif ft == 2:  # Up
            cur = line + prev
        elif ft in (3, 4):  # Average / Paeth are sequential along the row
            cur = bytearray(line.tobytes())
            up = prev.tobytes()
            for i in range(stride):
                a = cur[i - bpp] if i >= bpp else 0
                b = up[i]
                if ft == 3:
                    cur[i] = (cur[i] + ((a + b) >> 1)) & 0xFF
                else:
                    c = up[i - bpp] if i >= bpp else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pr = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                    cur[i] = (cur[i] + pr) & 0xFF
            cur = np.frombuffer(bytes(cur), np.uint8)
        else:
            raise _bad(path, f"PNG row {y} has an unknown filter type {ft}")
        out[y] = cur
        prev = out[y]
    return out


def _decode_png16(path, chunks, hdr) -> np.ndarray:
    """(H, W, C) uint16 from a non-interlaced 16-bit PNG."""
    if hdr["interlace"]:
        raise _bad(path, "interlaced 16-bit colour PNGs are not supported", "re-save it without interlacing")
    try:
        raw = zlib.decompress(b"".join(p for t, p in chunks if t == b"IDAT"))
    except zlib.error as e:
        raise _bad(path, f"PNG image data is corrupt ({e})") from None
    c = _PNG_CHANNELS[hdr["color_type"]]
    w, h = hdr["width"], hdr["height"]
    flat = _unfilter(path, raw, h, w * c * 2, c * 2)
    return flat.view(">u2").reshape(h, w, c).astype(np.uint16)


def encode_png(arr: np.ndarray) -> bytes:
    """Encode (H, W) or (H, W, C) uint8/uint16 (C = 1..4) as PNG bytes (Sub filter, zlib level 6)."""
    if arr.ndim == 2:
        arr = arr[..., None]
    h, w, c = arr.shape
    if arr.dtype not in (np.uint8, np.uint16) or c not in (1, 2, 3, 4):
        raise ValueError(f"encode_png needs uint8/uint16 (H, W, 1..4), got {arr.dtype} {arr.shape}")
    depth = arr.dtype.itemsize * 8
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    bpp = c * arr.dtype.itemsize
    rows = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder(">"))).view(np.uint8).reshape(h, w * bpp)
    sub = rows.copy()
    sub[:, bpp:] = rows[:, bpp:] - rows[:, :-bpp]  # uint8 arithmetic wraps mod 256
    body = np.concatenate([np.ones((h, 1), np.uint8), sub], axis=1).tobytes()

    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    return (PNG_MAGIC + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(body, 6)) + chunk(b"IEND", b""))


# ------------------------------------------------------------------------------------------------
# EXR
# ------------------------------------------------------------------------------------------------
def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """All channels of a single-part EXR as separate (H, W) float32 arrays, plus the header.

    Raises:
        FileNotFoundError: missing file.
        ValueError: not a readable EXR, or any channel holds NaN/Inf.
    """
    import OpenEXR

    path = Path(path)
    _check_file(path)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            chans = {k: np.asarray(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as e:  # OpenEXR raises RuntimeError for unreadable/truncated files
        raise _bad(path, f"cannot read it as OpenEXR ({e})") from None
    bad = [k for k, v in chans.items() if not np.isfinite(v).all()]
    if bad:
        n = sum(int((~np.isfinite(chans[k])).sum()) for k in bad)
        raise _bad(path, f"{n} NaN/Inf values in channel(s) {', '.join(sorted(bad))}",
                   "replace them (e.g. with 0) in the file before using it")
    return chans, header


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], header: dict | None = None,
              half: bool = False) -> Path:
    """Write (H, W) float arrays as one EXR (ZIP compression, float32 or half), atomically.

    Channel names are used as given (``"R"``, ``"albedo.R"``, ``"height"``...). ``header`` adds string
    attributes. This uses the OpenEXR package (synchronous), never Mitsuba's asynchronous Bitmap writer.
    """
    import OpenEXR

    path = Path(path)
    dt = np.float16 if half else np.float32
    chans = {k: np.ascontiguousarray(v, dtype=dt) for k, v in channels.items()}
    shapes = {v.shape for v in chans.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"write_exr: channels must be equal (H, W) arrays, got { {k: v.shape for k, v in chans.items()} }")
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header or {})
    with atomic_path(path) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(str(tmp))
    return path


def _exr_pick(path, chans: dict[str, np.ndarray]) -> np.ndarray:
    """(H, W, C) from EXR channels: RGB(A) or Y (or the only channel)."""
    names = set(chans)
    if {"R", "G", "B"} <= names:
        arr = np.stack([chans["R"], chans["G"], chans["B"]] + ([chans["A"]] if "A" in names else []), -1)
    elif "Y" in names:
        arr = np.stack([chans["Y"]] + ([chans["A"]] if "A" in names else []), -1)
    elif len(names) == 1:
        arr = next(iter(chans.values()))[..., None]
    else:
        raise _bad(path, f"EXR has channels {sorted(names)} but no R,G,B or Y",
                   "use load_material() for a material's maps.exr, or save the image with R,G,B channels")
    return arr


# ------------------------------------------------------------------------------------------------
# decoding
# ------------------------------------------------------------------------------------------------
def _check_file(path: Path) -> None:
    if not path.exists():
        raise _not_found(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not an image file; pass the path of a file inside it.")
    if path.stat().st_size == 0:
        raise _bad(path, "the file is empty (0 bytes), probably an interrupted write or download")


def decode_image(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Decode any supported image file to (H, W, C) float32 plus info, without colour conversion.

    Returns:
        ``(array, info)``: C is 1 (grey), 2 (grey+alpha), 3 (RGB) or 4 (RGBA); PNG/JPEG values in [0, 1]
        (integer codes divided by 255 or 65535), EXR values as stored (linear, may exceed 1).
        ``info`` has ``format`` ('PNG', 'JPEG', 'EXR', ...), ``bits`` (8, 16, 32 or 'float') and ``mode``.

    Raises:
        FileNotFoundError: the file does not exist (the message lists similar names).
        ValueError: empty, truncated, corrupt or not an image; NaN/Inf in an EXR.
    """
    path = Path(path)
    _check_file(path)
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head[:4] == EXR_MAGIC:
        chans, _ = read_exr(path)
        return _exr_pick(path, chans), {"format": "EXR", "bits": "float", "mode": "+".join(sorted(chans))}
    if path.suffix.lower() == ".exr":
        raise _bad(path, "has an .exr name but is not an OpenEXR file")
    if head == PNG_MAGIC:
        data = path.read_bytes()
        chunks = _png_chunks(path, data)
        hdr = _png_header(path, chunks)
        if hdr["bit_depth"] == 16 and hdr["color_type"] in (2, 4, 6):  # Pillow would drop to 8 bits
            arr = _decode_png16(path, chunks, hdr)
            return arr.astype(np.float32) / 65535.0, {"format": "PNG", "bits": 16,
                                                      "mode": {2: "RGB", 4: "LA", 6: "RGBA"}[hdr["color_type"]]}
        return _decode_pillow(path, png_bits=hdr["bit_depth"])
    return _decode_pillow(path)


def _decode_pillow(path: Path, png_bits: int | None = None) -> tuple[np.ndarray, dict]:
    from PIL import Image, ImageOps, UnidentifiedImageError

    try:
        with Image.open(path) as im:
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
        raise _bad(path, "is not an image file that can be read (expected PNG, JPEG, EXR, TIFF, ...)",
                   "check that the path points at an image") from None
    except Image.DecompressionBombError as e:
        raise _bad(path, f"is too large to decode safely ({e})", "downscale it first") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise _bad(path, f"the image data is truncated or corrupt ({e})") from None
    if arr.dtype == bool:
        arr, bits = arr.astype(np.float32), 1
    elif arr.dtype == np.uint8:
        arr, bits = arr.astype(np.float32) / 255.0, 8
    elif arr.dtype.kind == "u" and arr.dtype.itemsize == 2:  # "I;16", "I;16B", ...
        arr, bits = arr.astype(np.float32) / 65535.0, 16
    elif arr.dtype.kind in "iu":  # mode "I" (32-bit int): how Pillow <= 9 opened 16-bit grey PNGs
        hi = int(arr.max()) if arr.size else 0
        if png_bits not in (None, 16) or arr.min() < 0 or hi > 65535:
            raise _bad(path, f"32-bit integer image with values up to {hi} has no known scale",
                       "save it as 8/16-bit PNG or as EXR")
        arr, bits = arr.astype(np.float32) / 65535.0, 16
    elif arr.dtype.kind == "f":
        arr, bits = arr.astype(np.float32), "float"
        if not np.isfinite(arr).all():
            raise _bad(path, "contains NaN/Inf values", "replace them in the file before using it")
    else:
        raise _bad(path, f"has an unsupported pixel type {arr.dtype} (mode {mode})", "save it as PNG or EXR")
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
            the aspect (an int ``size`` then distorts it), ``'error'`` raises ValueError.
        resample: filter for ``size``: ``'area'`` (default), ``'bicubic'``, ``'bilinear'``, ``'nearest'``.

    Returns:
        (1, C, H, W) float32 (C = 3, 1 or 4): PNG/JPEG values in [0, 1] exactly as encoded (display
        values for photos); EXR values as stored (linear).

    Raises:
        FileNotFoundError: no such file.
        ValueError: bad ``mode``/``crop``, an unreadable/truncated/empty/non-image file, NaN in an EXR,
            or a non-square image with ``crop='error'``; the message names the file and the fix.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if crop not in CROPS:
        raise ValueError(f"crop must be one of {CROPS}, got {crop!r}")
    path = Path(path)
    arr, _ = decode_image(path)
    arr = _to_mode(path, arr, mode)
    img = torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1))).unsqueeze(0).float()
    h, w = img.shape[-2:]
    if h != w:
        if crop == "error":
            raise ValueError(f"{path}: image is {w}x{h}, not square; crop it to a square or pass "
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
    if _is_exr(path):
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


def _is_exr(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == EXR_MAGIC
    except OSError:
        return False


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
        ValueError: bad shape, a batch of more than one image, NaN/Inf values, or bad ``bits``.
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
        raise ValueError(f"save_image({path}): bits must be 8 or 16, got {bits}")
    if bits == 16 and suffix != ".png":
        raise ValueError(f"save_image({path}): 16-bit output needs a .png file name")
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
                raise ValueError(f"save_image({path}): cannot write this format ({e}); use .png, .jpg or "
                                 f".exr") from None
    return path


def list_images(folder: str | os.PathLike, suffixes: Sequence[str] = IMAGE_SUFFIXES) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


__all__ = ["load_image", "load_photo", "load_pattern", "save_image", "decode_image", "read_exr", "write_exr",
           "encode_png", "quantize", "resize", "center_crop", "list_images"]
