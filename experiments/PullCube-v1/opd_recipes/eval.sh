#!/bin/bash
# 160-unit held-out success evaluation of the addendum in PROTOCOL.md (2 workers).
set -euo pipefail
cd "$(dirname "$0")/../../.."
A=()
for s in 0 1 2; do
  last=$(ls -d runs/opd/scaled_s$s/checkpoints/iter_* | sort | tail -1)
  A+=("scaled_s$s=$last/adapters.safetensors")
done
OMP_NUM_THREADS=1 .venv/bin/wamopd eval --task PullCube-v1 --adapters "${A[@]}" \
  --seeds 80 --banks 0 1 --workers 2 --out runs/opd/eval160
