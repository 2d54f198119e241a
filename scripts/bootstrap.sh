#!/usr/bin/env bash
# Create/refresh the project virtual environment (.venv) idempotently. Sourced by demo.sh and test.sh.
# Installs the CPU torch wheel first (an unpinned torch would pull a multi-GB CUDA build), then the package.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${TILEGEN_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  echo "[tilegen] creating virtual environment in $VENV" >&2
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.tilegen-installed"
WANT="$(cat "$ROOT/pyproject.toml" | sha1sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[tilegen] installing dependencies (first run only)" >&2
  LOG="$VENV/install.log"
  if ! { "$VENV/bin/python" -m pip install -q --disable-pip-version-check "torch==2.13.0" &&
         "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e "$ROOT[dev]"; } >"$LOG" 2>&1; then
    grep -v '^WARNING: Location' "$LOG" | tail -30 >&2
    echo "[tilegen] installation failed; full log: $LOG" >&2
    exit 1
  fi
  echo "$WANT" > "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
# Writable Dr.Jit kernel cache inside the checkout unless the user chose one.
export DRJIT_CACHE_DIR="${DRJIT_CACHE_DIR:-$ROOT/.drjit_cache}"
mkdir -p "$DRJIT_CACHE_DIR"
