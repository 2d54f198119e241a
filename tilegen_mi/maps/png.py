"""PNG structure checks and our own 16-bit decoder and encoder.

Pillow opens 16-bit grey PNGs as ``"I;16"`` but silently reduces 16-bit RGB/RGBA to 8 bits, so those are
decoded here (:func:`decode_png16`; kept rather than adding OpenCV, a large dependency, for this one format).
It inflates at most the bytes the image header allows, so a decompression bomb (a small file whose data
inflates to gigabytes) is refused after inflating one image's worth. :func:`read_chunks` checks every chunk length and CRC first, so a
truncated or corrupt file is an error, never a silently partial image. :func:`encode_png` writes 8- and
16-bit grey, grey+alpha, RGB and RGBA.
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from .files import bad_file

__all__ = ["PNG_MAGIC", "CHANNELS", "read_chunks", "read_header", "unfilter", "decode_png16", "encode_png"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: channels per PNG colour type (grey, RGB, palette, grey+alpha, RGBA)
CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def read_chunks(path, data: bytes) -> list[tuple[bytes, bytes]]:
    """Split a PNG into (type, payload) chunks, checking lengths and CRCs; raises InputError."""
    chunks, pos = [], 8
    while True:
        if pos + 8 > len(data):
            raise bad_file(path, "PNG is truncated (it ends before the IEND chunk)")
        (n,), ctype = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        end = pos + 12 + n
        if end > len(data):
            raise bad_file(path, f"PNG is truncated (chunk {ctype!r} needs {n} bytes, the file ends first)")
        payload = data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:end])
        if zlib.crc32(ctype + payload) & 0xFFFFFFFF != crc:
            raise bad_file(path, f"PNG is corrupt (CRC mismatch in chunk {ctype!r})")
        chunks.append((ctype, payload))
        pos = end
        if ctype == b"IEND":
            return chunks


def read_header(path, chunks) -> dict:
    if not chunks or chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        raise bad_file(path, "PNG has no valid IHDR header")
    w, h, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    if w == 0 or h == 0:
        raise bad_file(path, f"PNG has an empty size {w}x{h}")
    return {"width": w, "height": h, "bit_depth": depth, "color_type": ctype, "interlace": interlace}



def unfilter(path, raw: bytes, h: int, stride: int, bpp: int) -> np.ndarray:
    """Undo PNG scanline filters: (h, stride) uint8 from (h * (stride + 1)) filtered bytes.

    None/Sub/Up rows are undone a row at a time with numpy. Average and Paeth are sequential along a row,
    so images with such rows are undone on a wavefront instead: pixel (y, x) needs only (y, x-1), (y-1, x)
    and (y-1, x-1), so every anti-diagonal x + y = t is one vectorised step (W + H - 1 steps in all).
    """
    if len(raw) < h * (stride + 1):
        raise bad_file(path, f"PNG image data is short ({len(raw)} of {h * (stride + 1)} bytes)")
    rows = np.frombuffer(raw, np.uint8, h * (stride + 1)).reshape(h, stride + 1)
    ft = rows[:, 0]
    bad = np.flatnonzero(ft > 4)
    if bad.size:
        raise bad_file(path, f"PNG row {int(bad[0])} has an unknown filter type {int(ft[bad[0]])}")
    if (ft >= 3).any():
        return _unfilter_wavefront(rows[:, 1:], ft, bpp)
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for y in range(h):
        f, line = int(ft[y]), rows[y, 1:]
        if f == 0:
            out[y] = line
        elif f == 1:  # Sub: running sum along each byte lane (uint8 wraps mod 256)
            out[y] = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
        else:  # Up
            out[y] = line + prev
        prev = out[y]
    return out


def _unfilter_wavefront(data: np.ndarray, ft: np.ndarray, bpp: int) -> np.ndarray:
    """All five filter types on anti-diagonals of a zero-padded (H + 1, W + 1) pixel grid (see unfilter)."""
    h, stride = data.shape
    w = stride // bpp
    grid = np.zeros(((h + 1) * (w + 1), bpp), np.int16)  # decoded pixels, row 0 and column 0 stay zero
    filt = np.zeros_like(grid, dtype=np.uint8)
    filt.reshape(h + 1, w + 1, bpp)[1:, 1:] = data.reshape(h, w, bpp)
    kind = np.zeros((h + 1) * (w + 1), np.uint8)
    kind.reshape(h + 1, w + 1)[1:, 1:] = ft[:, None]
    for t in range(w + h - 1):
        y0, y1 = max(0, t - w + 1), min(h - 1, t)
        start = t + 1 + (w + 1) + y0 * w  # padded flat index of pixel (y0, t - y0); step w walks the diagonal
        sl = slice(start, start + (y1 - y0) * w + 1, w)
        sa = slice(sl.start - 1, sl.stop - 1, w)
        sb = slice(sl.start - (w + 1), sl.stop - (w + 1), w)
        sc = slice(sl.start - (w + 2), sl.stop - (w + 2), w)
        a, b, c = grid[sa], grid[sb], grid[sc]
        k = kind[sl][:, None]
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        pred = np.where(k == 4, paeth, np.where(k == 3, (a + b) >> 1, np.where(k == 2, b, np.where(k == 1, a, 0))))
        grid[sl] = (filt[sl] + pred) & 0xFF
    return grid.reshape(h + 1, w + 1, bpp)[1:, 1:].astype(np.uint8).reshape(h, stride)


def decode_png16(path, chunks, hdr) -> np.ndarray:
    """(H, W, C) uint16 from a non-interlaced 16-bit PNG."""
    if hdr["interlace"]:
        raise bad_file(path, "interlaced 16-bit colour PNGs are not supported", "re-save it without interlacing")
    c = CHANNELS[hdr["color_type"]]
    w, h = hdr["width"], hdr["height"]
    need = h * (1 + w * c * 2)  # filter byte + samples per row: all the image can hold
    try:  # inflate at most one byte more than the image needs: a decompression bomb never inflates
        z = zlib.decompressobj()
        raw = z.decompress(b"".join(p for t, p in chunks if t == b"IDAT"), need + 1)
    except zlib.error as e:
        raise bad_file(path, f"PNG image data is corrupt ({e})") from None
    if len(raw) > need:
        raise bad_file(path, f"its compressed data inflates to more than the {w}x{h} image holds ({need} bytes): "
                             f"a decompression bomb or a damaged file", "re-save it with an image editor")
    flat = unfilter(path, raw, h, w * c * 2, c * 2)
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

