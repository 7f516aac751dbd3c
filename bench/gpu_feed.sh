#!/usr/bin/env bash
# GPU-only (not part of CI), under 2 minutes: the device share of augment.device=cuda (warp + nvjpeg
# JPEG of the student views on the GPU, per real clip at T=24 and T=48), and the CPU-side rows of
# the feed bench for comparison on the same machine. bench/RESULTS.md, "Feeding a GPU".
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  echo "bench/gpu_feed.sh: no CUDA GPU here; nothing to measure" >&2
  exit 2
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
OMP_NUM_THREADS=1 python bench/feed_bench.py --gpu-render --short
OMP_NUM_THREADS=1 python -m pytest -m gpu tests/test_augment_device.py -q
OMP_NUM_THREADS=1 timeout 60 python bench/feed_bench.py --short --skip-flops --workers 0 --frames 24 || true
