#!/usr/bin/env bash
# GPU-only benchmark (not part of CI): TAPNext-B online FPS/latency at 256/512/1024 queries on a
# 1000-frame clip, and the bf16 train step with and without torch.compile.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "bench/gpu.sh: no CUDA GPU here; nothing to measure" >&2
  exit 2
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
python bench/gpu_bench.py --compile --json "${1:-bench/gpu_results.json}"
