#!/usr/bin/env python
"""Export material folders to every format and check each file with its real consumer; prints JSON.

Per material folder: the Khronos glTF validator (node + npm ``gltf-validator``: errors / warnings / infos /
hints), MaterialX ``Document.validate()`` with the standard data libraries, OpenUSD's validators
(:func:`tilegen_mi.export.usd.compliance_errors`), and the standalone ``mitsuba`` command on the exported
scene against ``tilegen render`` of the same folder (mean relative difference of the linear images).

Usage::

    python scripts/export_check.py out/capture_stone/material out/gen_tile/seed0 --json
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from tilegen_mi.export import export_material
from tilegen_mi.export.usd import compliance_errors
from tilegen_mi.maps.exr import read_exr

TESTS = Path(__file__).resolve().parents[1] / "tests"


def gltf_report(path: Path) -> dict:
    node = shutil.which("node")
    modules = next((d for d in (os.environ.get("TILEGEN_NODE_MODULES"), TESTS / ".node" / "node_modules")
                    if d and (Path(d) / "gltf-validator").is_dir()), None)
    if node is None or modules is None:
        return {"skipped": "node or the npm package gltf-validator is missing (npm install --prefix tests/.node "
                           "gltf-validator)"}
    r = subprocess.run([node, str(TESTS / "gltf_validate.js"), str(modules), str(path)], capture_output=True,
                       text=True, timeout=120)
    if r.returncode:
        return {"failed": r.stderr.strip()[-300:]}
    rep = json.loads(r.stdout)
    i = rep["issues"]
    return {"validator": rep["validatorVersion"], "errors": i["numErrors"], "warnings": i["numWarnings"],
            "infos": i["numInfos"], "hints": i["numHints"]}


def mtlx_report(path: Path) -> dict:
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(path))
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc.setDataLibrary(lib)
    ok, msg = doc.validate()
    return {"materialx": mx.getVersionString(), "valid": bool(ok), "message": msg.strip()[:300]}


def _linear(path: Path) -> np.ndarray:
    ch, _ = read_exr(path)
    return np.stack([ch[k] for k in ("R", "G", "B")], -1).astype(np.float64)


def mitsuba_report(material: Path, scene: Path, work: Path, spp: int, res: int) -> dict:
    ref, exp = work / "tilegen_render.exr", work / "mitsuba_cli.exr"
    base = [sys.executable, "-m", "tilegen_mi"]
    subprocess.run(base + ["render", str(material), "--out", str(ref), "--spp", str(spp), "--res", str(res),
                           "--seed", "0"], check=True, capture_output=True, text=True)
    subprocess.run(base + ["mitsuba", "-m", "llvm_ad_rgb", str(scene), f"-Dres={res}", f"-Dspp={spp}", "-o", str(exp)],
                   check=True, capture_output=True, text=True, cwd=work)
    a, b = _linear(exp), _linear(ref)
    return {"mean_rel_diff": round(float(np.abs(a - b).mean() / max(np.abs(b).mean(), 1e-9)), 5), "spp": spp,
            "res": res}


def check(material: Path, spp: int, res: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        files = export_material(material, ["all"], tmp / "export")
        rec = {"material": str(material), "gltf": gltf_report(Path(files["gltf"])),
               "mtlx": mtlx_report(Path(files["mtlx"])),
               "usd": {"problems": len(compliance_errors(files["usd"]))}}
        try:
            rec["mitsuba"] = mitsuba_report(material, Path(files["mitsuba"]), tmp, spp, res)
        except subprocess.CalledProcessError as e:
            rec["mitsuba"] = {"failed": (e.stderr or "")[-300:]}
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("materials", nargs="+", help="material folders")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = [check(Path(m), args.spp, args.res) for m in args.materials]
    print(json.dumps(rows, indent=1) if args.json else "\n".join(map(str, rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
