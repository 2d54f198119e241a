#!/usr/bin/env bash
# Rebuild tilegen_mi/view/assets/viewer.js: the viewer code (tilegen_mi/view/src/viewer.js) bundled with the
# three.js modules it imports into one minified script (an IIFE, no ES module loading at run time), and copy
# three's licence beside it. Versions are pinned in tilegen_mi/view/src/package.json and package-lock.json
# (three 0.187.0, esbuild 0.28.2). Needs node and npm; `pip install` does not: the built bundle is committed.
#
#   bash scripts/build_viewer.sh          # then commit tilegen_mi/view/assets/
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SRC="$ROOT/tilegen_mi/view/src"
OUT="$ROOT/tilegen_mi/view/assets"
command -v npm >/dev/null || { echo "build_viewer: npm not found; install node and npm (apt-get install npm)" >&2; exit 1; }
cd "$SRC"
npm ci --no-audit --no-fund --silent
VERSION="$(node -p "JSON.parse(require('fs').readFileSync('node_modules/three/package.json')).version")"
[ "$VERSION" = "0.187.0" ] || { echo "build_viewer: three $VERSION installed, expected 0.187.0" >&2; exit 1; }
mkdir -p "$OUT"
node_modules/.bin/esbuild viewer.js --bundle --minify --format=iife --target=es2020 --legal-comments=none \
  --banner:js="/* tilegen_mi viewer; includes three.js $VERSION (MIT, see three.LICENSE) */" \
  --outfile="$OUT/viewer.js" --log-level=warning
cp node_modules/three/LICENSE "$OUT/three.LICENSE"
echo "three $VERSION" > "$OUT/VERSIONS"
echo "esbuild $(node_modules/.bin/esbuild --version)" >> "$OUT/VERSIONS"
if grep -qi "</script" "$OUT/viewer.js"; then
  echo "build_viewer: the bundle contains '</script', which would end the inlined script" >&2; exit 1
fi
echo "build_viewer: wrote $OUT/viewer.js ($(wc -c < "$OUT/viewer.js") bytes), three $VERSION" >&2
