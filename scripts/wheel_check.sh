#!/usr/bin/env bash
# Build the wheel, install it (not editable) into a fresh virtual environment and use it from a folder
# outside the checkout: `tilegen doctor`, `tilegen generate` + `tilegen render` of the generated material,
# a short `tilegen capture` (Mitsuba in the loop), `tilegen edit` of it and `tilegen view` of the capture (a page
# that loads offline, in headless chromium when there is one). Exits non-zero with a "[wheel] FAILED: ..." line
# when any step fails. Called by .ci/run after the tests.
#
#   bash scripts/wheel_check.sh            # uses python3 (or $PYTHON) for the fresh environment
#   KEEP=1 bash scripts/wheel_check.sh     # keep the temporary folder for inspection
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/tilegen-wheel.XXXXXX")"
T0=$(date +%s)
STEP="start"
LOG="$WORK/step.log"
cleanup() {
  rc=$?
  if [ $rc -ne 0 ]; then
    echo "[wheel] FAILED: $STEP (exit $rc); last lines of its output:" >&2
    tail -25 "$LOG" >&2 || true
    echo "[wheel] FAILED: $STEP — the installed wheel does not work; files kept in $WORK" >&2
  elif [ -z "${KEEP:-}" ]; then
    rm -rf "$WORK"
  fi
  exit $rc
}
trap cleanup EXIT
step() {  # step NAME CMD...: run CMD with its output in $LOG, print one line with the time it took
  STEP="$1"; shift
  local t=$(date +%s)
  "$@" >"$LOG" 2>&1
  echo "[wheel] ok: $STEP ($(( $(date +%s) - t )) s)" >&2
}

step "build the wheel" "$PY" -m pip wheel --no-deps -q -w "$WORK/dist" "$ROOT"
WHEEL="$(ls "$WORK"/dist/tilegen_mi-*.whl)"
STEP="wheel contents"
"$PY" - "$WHEEL" <<'EOF'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["tilegen_mi/scenes/flash.xml", "tilegen_mi/scenes/preview.xml", "tilegen_mi/scenes/bsdfs/lambert_ggx.xml",
        "tilegen_mi/scenes/lights/point.xml", "tilegen_mi/scenes/textures/albedo.exr",
        "tilegen_mi/weights/tile.safetensors", "tilegen_mi/weights/stone.safetensors",
        "tilegen_mi/view/assets/viewer.js", "tilegen_mi/view/assets/three.LICENSE",
        "tilegen_mi/rectify/marker_sheet.pdf", "tilegen_mi/rectify/marker_sheet.png"]
missing = [n for n in need if n not in names]
if missing:
    sys.exit(f"the wheel lacks {missing}")
EOF
step "fresh virtual environment" "$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
# the CPU torch wheel first (an unpinned torch would pull a CUDA build), then the wheel and its dependencies
step "install torch==2.13.0 (CPU)" "$VPY" -m pip install -q "torch==2.13.0"
step "install the wheel" "$VPY" -m pip install -q "$WHEEL"
TILEGEN="$WORK/venv/bin/tilegen"
RUN="$WORK/run"
mkdir -p "$RUN"
cd "$RUN"  # outside the checkout: nothing may come from it
unset TILEGEN_ROOT TILEGEN_WEIGHTS PYTHONPATH || true
export DRJIT_CACHE_DIR="${DRJIT_CACHE_DIR:-$ROOT/.drjit_cache}"
STEP="package location"
"$VPY" -c "import tilegen_mi, sys; from tilegen_mi.paths import scenes_dir; p = tilegen_mi.__file__; \
s = str(scenes_dir()); sys.exit(0 if '/site-packages/' in p and '/site-packages/' in s else f'imported {p}, scenes {s}')"
step "tilegen doctor" "$TILEGEN" doctor
step "tilegen generate stone" "$TILEGEN" generate stone --seeds 0 --size 128 --no-tiled --out gen
step "tilegen render" "$TILEGEN" render gen/stone_seed0000 --res 64 --spp 4 --tile 2 --out render.png
grep -q "tilegen_mi/scenes/preview.xml" "$LOG" || { STEP="render names its scene"; false; }
STEP="photo for the capture"
"$VPY" -c "from tilegen_mi.capture.target import photo_like_target; from tilegen_mi.maps.images import save_image; \
save_image('photo.png', photo_like_target('stone', 1, res=128).photo)"
# --init random: the class default for stone (embed) adds a 300-step fit that this check does not need
step "tilegen capture (mitsuba, 5 steps)" "$TILEGEN" capture photo.png --class stone --steps 5 --size 128 --spp 1 \
  --init random --threads 2 --export mitsuba --out cap
for f in cap/material/material.json cap/latent.safetensors cap/tiled_2x2.png cap/export/material.xml; do
  [ -f "$f" ] || { STEP="capture output $f"; false; }
done
step "tilegen edit (2x size)" "$TILEGEN" edit cap --size 256 --no-tiled --out edit2x
# the viewer page: written by generate and by `tilegen view`, self-contained (no network at run time)
[ -s gen/stone_seed0000/viewer.html ] || { STEP="generate writes viewer.html"; false; }
step "tilegen view" "$TILEGEN" view cap --tile 3 --out view.html
STEP="viewer page is self-contained"
"$VPY" - view.html <<'EOF2'
import re, sys
text = open(sys.argv[1], encoding="utf-8").read()
bad = re.findall(r'<(?:script|link|img|iframe)[^>]*\s(?:src|href)="(?!data:)[^"]*"', text)
if bad or 'id="tilegen-data"' not in text or "three.js 0.187.0" not in text or 'id="tg-rerender"' not in text:
    sys.exit(f"viewer.html is not self-contained or lacks the bundle/capture view: {bad[:3]}")
EOF2
CHROMIUM="$(command -v chromium || command -v chromium-browser || true)"
if [ -n "$CHROMIUM" ]; then  # the page loads in a headless browser from file:// (WebGL through SwiftShader)
  STEP="viewer.html in headless chromium"
  timeout 120 "$CHROMIUM" --headless --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader \
    --virtual-time-budget=30000 --dump-dom "file://$RUN/view.html" 2>/dev/null | grep -q '<body data-ready="1">'
  echo "[wheel] ok: viewer.html loads in $(basename "$CHROMIUM")" >&2
fi
# the marker sheet is copied from the wheel: no OpenCV (the rectify extra) needed for it
step "tilegen rectify --sheet" "$TILEGEN" rectify --sheet sheet.pdf
[ -s sheet.pdf ] || { STEP="rectify --sheet output"; false; }
echo "[wheel] all steps passed in $(( $(date +%s) - T0 )) s" >&2
