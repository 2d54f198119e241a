"""Time the 16-bit PNG decoder on a Paeth-filtered 16-bit RGB image (default 4000x3000 = 12 Mpx).

    python scripts/bench_png.py [--width 4000 --height 3000] [--old path/to/old_png.py]

``--old`` times another copy of ``tilegen_mi/maps/png.py`` (e.g. ``git show REV:tilegen_mi/maps/png.py``) on
the same file and checks both decode the same pixels.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import struct
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np


def filter_rows(img: np.ndarray, filters) -> bytes:
    """PNG-filter (H, W, C) uint16 big-endian bytes with the per-row filter types ``filters`` (0-4)."""
    h, w, c = img.shape
    bpp = 2 * c
    raw = np.ascontiguousarray(img.astype(">u2")).view(np.uint8).reshape(h, w * bpp).astype(np.int16)
    up = np.vstack([np.zeros((1, raw.shape[1]), np.int16), raw[:-1]])
    left = np.hstack([np.zeros((h, bpp), np.int16), raw[:, :-bpp]])
    upleft = np.hstack([np.zeros((h, bpp), np.int16), up[:, :-bpp]])
    p = left + up - upleft
    pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - upleft)
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
    preds = [np.zeros_like(raw), left, up, (left + up) >> 1, paeth]
    f = np.asarray(filters, np.uint8).reshape(h, 1)
    out = np.zeros_like(raw)
    for k in range(5):
        out = np.where(f == k, (raw - preds[k]) & 0xFF, out)
    return np.hstack([f, out.astype(np.uint8)]).tobytes()


def write_png16(path: Path, img: np.ndarray, filters) -> None:
    h, w, c = img.shape
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(filter_rows(img, filters), 1)) + chunk(b"IEND", b""))


def decode_with(module_path: str | None, path: Path) -> tuple[np.ndarray, float]:
    if module_path:
        spec = importlib.util.spec_from_file_location("tilegen_mi.maps._png_other", module_path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    else:
        from tilegen_mi.maps import png as mod
    data = path.read_bytes()
    t0 = time.perf_counter()
    chunks = mod.read_chunks(path, data)
    hdr = mod.read_header(path, chunks)
    arr = mod.decode_png16(path, chunks, hdr)
    return arr, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=4000)
    ap.add_argument("--height", type=int, default=3000)
    ap.add_argument("--old", help="another png.py to compare with")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:a.height, 0:a.width]
    base = (np.sin(xx / 37.0) * np.cos(yy / 23.0) * 20000 + 32768).astype(np.int64)
    img = np.stack([base, base[::-1], base[:, ::-1]], -1) + rng.integers(-300, 300, (a.height, a.width, 3))
    img = np.clip(img, 0, 65535).astype(np.uint16)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "paeth16.png"
        write_png16(f, img, np.full(a.height, 4))
        rep = {"pixels": a.width * a.height, "size": f"{a.width}x{a.height}", "file_mb": round(f.stat().st_size / 2**20, 1)}
        arr, t = decode_with(None, f)
        assert np.array_equal(arr, img), "decoded pixels differ"
        rep["seconds"] = round(t, 2)
        if a.old:
            arr_old, t_old = decode_with(a.old, f)
            assert np.array_equal(arr_old, img), "old decoder pixels differ"
            rep["seconds_old"] = round(t_old, 2)
    print(json.dumps(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
