"""PNG structure checks and our own 16-bit decoder and encoder.

Pillow opens 16-bit grey PNGs as ``"I;16"`` but silently reduces 16-bit RGB/RGBA to 8 bits, so those are
decoded here (:func:`decode_png16`). :func:`read_chunks` checks every chunk length and CRC first, so a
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
    """Undo PNG scanline filters: (h, stride) uint8 from (h * (stride + 1)) filtered bytes."""
    if len(raw) < h * (stride + 1):
        raise bad_file(path, f"PNG image data is short ({len(raw)} of {h * (stride + 1)} bytes)")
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
            raise bad_file(path, f"PNG row {y} has an unknown filter type {ft}")
        out[y] = cur
        prev = out[y]
    return out


def decode_png16(path, chunks, hdr) -> np.ndarray:
    """(H, W, C) uint16 from a non-interlaced 16-bit PNG."""
    if hdr["interlace"]:
        raise bad_file(path, "interlaced 16-bit colour PNGs are not supported", "re-save it without interlacing")
    try:
        raw = zlib.decompress(b"".join(p for t, p in chunks if t == b"IDAT"))
    except zlib.error as e:
        raise bad_file(path, f"PNG image data is corrupt ({e})") from None
    c = CHANNELS[hdr["color_type"]]
    w, h = hdr["width"], hdr["height"]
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

