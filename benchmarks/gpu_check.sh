#!/usr/bin/env bash
# The model zoo's prepared GPU check (docs/zoo.md): a training step and inference of each reference
# recipe at 1280x720 on one CUDA device, float16 autocast as `graspnet-planar zoo train` uses there;
# prints images/s and peak memory per recipe (benchmarks/gpu_check.py). Uses .venv when the repository
# has one, else the machine's python3 (which must hold torch with CUDA, torchvision, numpy, click,
# tqdm); the repository is put on PYTHONPATH, nothing is installed. About 2-4 minutes on an H100.
#
#   bash benchmarks/gpu_check.sh [gpu_check.py options, e.g. --recipes dgcan_r50 --batch 2]
#   OUT=folder bash benchmarks/gpu_check.sh   # also writes folder/gpu_check.json and the log
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ] && .venv/bin/python -c "import torch" 2>/dev/null; then PY=.venv/bin/python; else PY=python3; fi
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
"$PY" - <<'PYEOF'
import sys, torch, torchvision
print(f"python {sys.version.split()[0]}, torch {torch.__version__}, torchvision {torchvision.__version__}, "
      f"CUDA available: {torch.cuda.is_available()}")
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print(f"device 0: {p.name}, {p.total_memory / 2**30:.1f} GiB, {p.multi_processor_count} SMs")
PYEOF
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
if [ -n "${OUT:-}" ]; then
  mkdir -p "$OUT"
  "$PY" benchmarks/gpu_check.py --json "$OUT/gpu_check.json" "$@" 2>&1 | tee "$OUT/gpu_check.log"
else
  "$PY" benchmarks/gpu_check.py "$@"
fi
