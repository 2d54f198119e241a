#!/usr/bin/env bash
# Time-boxed training continuation on a CUDA machine (or the CPU, for a dry run).
#
# Resumes the class now in training (tilegen_mi/weights/resume/plan.json "current"; CLASSES="tile stone"
# overrides) from its committed compact state (STATES/CLASS.safetensors, default tilegen_mi/weights/resume; a
# run folder RUNS/CLASS left by an earlier call is continued instead), trains it on the one device for MINUTES
# minutes, and writes the new compact state (and its .json sidecar) to OUT_DIR, from where it is copied back
# over the committed one. One class at a time: all compute goes to the class that has not passed its gate.
# Needs only torch, numpy and safetensors (no Mitsuba, no OpenEXR): training renders its sheets with the
# built-in torch renderer.
#
#   MINUTES=8 OUT_DIR=$OUT bash scripts/gpu_train.sh            # on the GPU machine
#   DEVICE=cpu MINUTES=0.3 OUT_DIR=/tmp/g bash scripts/gpu_train.sh   # dry run here
#   cp OUT_DIR/*.safetensors OUT_DIR/*.json tilegen_mi/weights/resume/   # afterwards, on this side
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
MINUTES="${MINUTES:-8}"
PLAN="$ROOT/tilegen_mi/weights/resume/plan.json"
CURRENT="$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['current'])" "$PLAN" 2>/dev/null || echo tile)"
CLASSES="${CLASSES:-$CURRENT}"
DEVICE="${DEVICE:-cuda}"
OUT_DIR="${OUT_DIR:-$ROOT/gpu_states}"
RUNS="${RUNS:-$ROOT/runs/gpu}"
STATES="${STATES:-$ROOT/tilegen_mi/weights/resume}"
PY="${PYTHON:-python3}"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
mkdir -p "$OUT_DIR" "$RUNS"
"$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())"
if [ "$DEVICE" != "cpu" ] && ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "gpu_train: no CUDA device visible; run with DEVICE=cpu for a dry run" >&2
  exit 2
fi
pids=()
for c in $CLASSES; do
  state="$STATES/$c.safetensors"
  if [ ! -f "$state" ] && [ ! -f "$RUNS/$c/checkpoint.safetensors" ]; then
    echo "gpu_train: $c: no committed state $state; skipped" >&2
    continue
  fi
  # --snap-min below the run length: a machine taken back mid-run still leaves a checkpoint
  "$PY" -m tilegen_mi train "$c" --out "$RUNS/$c" --resume --from-state "$state" --device "$DEVICE" \
      --minutes "$MINUTES" --snap-min "$("$PY" -c "print(max(0.1, $MINUTES / 3))")" --threads 2 \
      >"$RUNS/$c.log" 2>&1 &
  pids+=("$!")
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
for c in $CLASSES; do
  if [ -f "$RUNS/$c/checkpoint.safetensors" ]; then
    "$PY" -m tilegen_mi train "$c" --out "$RUNS/$c" --export-state "$OUT_DIR/$c.safetensors"
    tail -n 1 "$RUNS/$c/stats.jsonl" || true
  fi
done
exit "$status"
