#!/usr/bin/env bash
# The model zoo's prepared GPU run (issue 12; benchmarks/gpu_run.py): DGCAN at 640x360 and two
# ablations trained for what fits, images/s, peak memory, AP. Fits 12 minutes of device time: the
# machine's start (a few minutes) plus one command of --budget-s 480 s (default) and the unpacking.
#
# CPU side, once (writes runs/gpu_data.tar.zst, < 64 MiB, carried to the device):
#   PYTHONPATH=. .venv/bin/python benchmarks/gpu_run.py prepare
# Device side (carry runs/gpu_data.tar.zst; OUT is the folder that comes back):
#   bash benchmarks/gpu_run.sh [--budget-s 480] [--weights resnet50.pth]
# CPU rehearsal of the same code path (ResNet-18, 160x90, two iterations per recipe):
#   PYTHONPATH=. .venv/bin/python benchmarks/gpu_run.py prepare --dry --out runs/gpu_dry.tar.zst
#   DRY=1 DATA=runs/gpu_dry.tar.zst OUT=runs/gpu_dry bash benchmarks/gpu_run.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ] && .venv/bin/python -c "import torch" 2>/dev/null; then PY=.venv/bin/python; else PY=python3; fi
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
OUT=${OUT:-runs/gpu_run}
DATA=${DATA:-runs/gpu_data.tar.zst}
mkdir -p "$OUT"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
EXTRA=()
if [ -n "${DRY:-}" ]; then EXTRA+=(--dry); fi
"$PY" benchmarks/gpu_run.py run --data "$DATA" --out "$OUT" "${EXTRA[@]}" "$@" 2>&1 | tee "$OUT/gpu_run.log"
