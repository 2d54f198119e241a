#!/usr/bin/env bash
# The main job on embedded defaults (sets up .venv on first use). Arguments go to `tilegen demo`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
exec tilegen demo "$@"
