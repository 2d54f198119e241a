"""The viewer against `tilegen render`, one generated material per class, and the docs' screenshots.

For each class a material from the shipped model (seed 0, 256 px, python API of `tilegen generate`) is rendered
by `tilegen render` (Mitsuba, flash scene, 64 spp) and by the viewer in headless Chromium (flash view; also the
moved light of scenes/lights/moved.xml), in the project model and in three.js's own model. Prints a JSON table
(mean colour difference per channel, highlight peak offset in fractions of the side, seam scores) and writes
``docs/viewer_CLASS.png``: the viewer tiled 4x4 under a grazing sun (15 degrees, from the left), orthographic.

    PYTHONPATH=. .venv/bin/python scripts/viewer_check.py [--out docs] [--size 256] [--shot 384]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import FLASH_VIEW, MOVED_VIEW, Browser, canvas, compare_flash, mitsuba_render  # noqa: E402

SEAM_TOOL = ROOT.parent / "shared" / "tools" / "seam.py"
GRAZING = dict(FLASH_VIEW, camera="orthographic", light="sun", elevation=15, azimuth=180, tile=4, exposure=2.5)


def seam(img: np.ndarray, path: Path) -> float | None:
    from PIL import Image

    if not SEAM_TOOL.is_file():
        return None
    Image.fromarray(np.round(img * 255).astype(np.uint8)).save(path)
    out = subprocess.run([sys.executable, str(SEAM_TOOL), str(path)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)[str(path)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs"), help="folder of the screenshots (default docs/)")
    ap.add_argument("--size", type=int, default=256, help="material and comparison image side (default 256)")
    ap.add_argument("--shot", type=int, default=384, help="screenshot side in pixels (default 384)")
    ap.add_argument("--classes", default="tile,leather,stone,metal")
    args = ap.parse_args()

    from PIL import Image

    from tilegen_mi.generate import generate
    from tilegen_mi.maps import save_material
    from tilegen_mi.nets import load_generator
    from tilegen_mi.view import write_viewer

    work = Path(tempfile.mkdtemp(prefix="viewer_check."))
    browser = Browser()
    table = {}
    for cls in args.classes.split(","):
        G, _ = load_generator(cls)
        _, x, _ = next(generate(G, [0], size=args.size, procedural_class=cls))
        folder = save_material(G.to_material(x, seed=0), work / cls)
        pg = browser.open(write_viewer(folder), f"size={args.size}&dpr=1")
        row = {}
        for light, view in (("flash", FLASH_VIEW), ("moved", MOVED_VIEW)):
            ref = mitsuba_render(folder, work / f"{cls}_{light}.exr", args.size, "point" if light == "flash" else light)
            for model in ("project", "stock"):
                r = compare_flash(pg, ref, view, model)
                row[f"{light}/{model}"] = {"mean_rel_rgb": [round(float(v), 4) for v in r["mean_rel"]],
                                           "peak_offset": round(r["peak_offset"], 4),
                                           "pixel_rel": round(r["pixel_rel"], 4)}
        even = canvas(pg, **dict(FLASH_VIEW, camera="orthographic", light="sun", elevation=90, tile=4, size=512))
        row["seam_4x4"] = seam(even, work / f"{cls}_even.png")
        row["seam_3x3_crop"] = seam(even[128:, 128:], work / f"{cls}_crop.png")
        shot = canvas(pg, **dict(GRAZING, size=args.shot))
        Image.fromarray(np.round(shot * 255).astype(np.uint8)).save(Path(args.out) / f"viewer_{cls}.png", optimize=True)
        row["console_errors"] = list(pg.errors)
        table[cls] = row
        pg.close()
        print(cls, json.dumps(row), file=sys.stderr)
    browser.close()
    print(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
