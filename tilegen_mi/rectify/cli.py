"""``tilegen rectify PHOTOS... --marker-size CM --out FOLDER``: phone flash photos of the marker sheet ->
the multi-photo capture layout (``00.png, ...``, ``parameters.json``) that ``tilegen capture`` and
``tilegen validate`` read; ``tilegen rectify --sheet FILE`` writes the printable marker sheet.

Examples::

    tilegen rectify --sheet marker_sheet.pdf
    tilegen rectify IMG_0001.jpg IMG_0002.jpg IMG_0003.jpg --marker-size 1.6 --out cap_photos
    tilegen capture cap_photos --class stone --out cap

Needs OpenCV (``pip install 'tilegen_mi[rectify]'``). See docs/multiview.md for the capture guide.
"""
from __future__ import annotations

import argparse
import math

from ..errors import InputError

#: the largest printed marker side accepted (cm)
MAX_MARKER_CM = 50.0
SIZES = (16, 4096)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .camera import DEFAULT_FOV
    from .photos import DEFAULT_POWER

    p.add_argument("photos", nargs="*", help="phone photos (JPEG/PNG, sRGB) of the sample under the marker sheet's "
                                             "cut-out, taken with the flash on, or folders of them")
    p.add_argument("--marker-size", type=float, default=None, metavar="CM",
                   help="the printed side of one marker's black square in cm (1.6 when printed at 100 %%)")
    p.add_argument("--out", default=None, help="output folder: 00.png, ..., parameters.json, rectify.json, "
                                               "detections.png (written atomically)")
    p.add_argument("--size", type=int, default=512, help="side of the rectified images in pixels (default 512)")
    p.add_argument("--fov", type=float, default=None, metavar="DEG",
                   help=f"the photos' diagonal field of view in degrees (default: from EXIF, else {DEFAULT_FOV:g}, a "
                        f"phone's 26 mm-equivalent main camera; 2*atan(21.63/f35) for a 35 mm-equivalent focal "
                        f"length f35)")
    p.add_argument("--light-power", type=float, default=DEFAULT_POWER,
                   help=f"the flash's radiant intensity written to parameters.json, W/sr with lengths in cm (default "
                        f"{DEFAULT_POWER:g}; the capture fits the overall level)")
    p.add_argument("--sheet", default=None, metavar="FILE",
                   help="write the printable marker sheet (A4, .pdf or .png at 300 dpi) to FILE")
    p.add_argument("--json", action="store_true", help="print the record of every photo (as in rectify.json) as JSON")


def check_arguments(args) -> None:
    """Every option value, before any photo is read.

    Raises:
        InputError: naming the option, the value and the fix.
    """
    from ..capture.views import MAX_POWER

    m = args.marker_size
    if m is None:
        raise InputError("--marker-size CM is missing: pass the measured side of one printed marker's black square "
                         "in cm (1.6 when the sheet is printed at 100 %)")
    if not (math.isfinite(m) and 0 < m <= MAX_MARKER_CM):
        raise InputError(f"--marker-size {m:g}: must be the printed marker side in cm, a number in (0, "
                         f"{MAX_MARKER_CM:g}] (1.6 when the sheet is printed at 100 %)")
    if not SIZES[0] <= args.size <= SIZES[1]:
        raise InputError(f"--size {args.size}: must be between {SIZES[0]} and {SIZES[1]} pixels (e.g. 512)")
    if args.fov is not None and not (math.isfinite(args.fov) and 1 <= args.fov <= 170):
        raise InputError(f"--fov {args.fov:g}: must be the diagonal field of view in degrees, between 1 and 170 "
                         f"(a phone's main camera: about 80)")
    p = args.light_power
    if not (math.isfinite(p) and 0 < p <= MAX_POWER):
        raise InputError(f"--light-power {p:g}: must be positive and at most {MAX_POWER:g} (a phone flash: "
                         f"{1500:g} W/sr in cm units)")
    if args.out is None:
        raise InputError("--out FOLDER is missing: give the folder for the rectified photos and parameters.json")


def expand_photos(args_photos) -> list:
    """The photo arguments with every folder replaced by the images inside it (sorted by name)."""
    from pathlib import Path

    from ..maps import list_images

    out = []
    for a in args_photos:
        if Path(a).is_dir():
            found = list_images(a)
            if not found:
                raise InputError(f"{a}: a folder with no images (PNG, JPEG, ...); pass the photos or a folder of them")
            out += found
        else:
            out.append(Path(a))
    return out


def run(args) -> int:
    from ..output import OutputFolder, check_output_file
    from .photos import rectify_photos, write_layout
    from .sheet import copy_sheet, cv2_module

    if args.sheet is not None:
        path = copy_sheet(check_output_file(args.sheet, "--sheet"))
        print(f"marker sheet -> {path} (print at 100 %, then measure a marker for --marker-size)")
        if not args.photos:
            return 0
    if not args.photos:
        raise InputError("give the photos of the marker sheet (tilegen rectify PHOTO... --marker-size CM --out "
                         "FOLDER), or --sheet FILE to write the sheet")
    check_arguments(args)
    out = OutputFolder(args.out, "rectify").check()  # before any photo is read
    cv2_module()
    photos = rectify_photos(expand_photos(args.photos), args.marker_size, args.size, args.fov)
    path = write_layout(out, photos, args.marker_size, args.light_power)
    if args.json:
        import json

        print(json.dumps([r.summary() for r in photos], indent=1))
        return 0
    for k, r in enumerate(photos):
        c = r.pose.camera_cm
        print(f"{k:02d}.png <- {r.source}: {len(r.detection.ids)} markers, camera at ({c[0]:.2f}, {c[1]:.2f}, "
              f"{c[2]:.2f}) cm, reprojection {r.pose.rms_px:.2f} px, focal {r.camera.focal_px:.0f} px "
              f"({r.camera.source})")
    print(f"rectified {len(photos)} photo(s) -> {path}; next: tilegen capture {path} --class CLASS --out CAPTURE")
    return 0
