#!/bin/bash
# PROTOCOL.md. Usage: run.sh train RECIPE [SEED...] | choose | disagreement | heldout RECIPE
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_noise_draws/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/noise_draws_choice
O=runs/opd_drawsvg_noise_draws; mkdir -p "$O"
case "$1" in
train) SEEDS="${*:3}" train_seeds $D $O "$2" ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_iter --margin 0.05 \
          --runs runs/opd_drawsvg_shared_iter_recorded $O \
          --candidates shared_iter shared_iter_k4 shared_iter_k16 --out-dir $D ;;
disagreement) NOISES=shared heldout_disagreement DrawSVG-v1 $O $D shared_iter_k4 shared_iter_k16 ;;
heldout) heldout_tables DrawSVG-v1 $O $D "$2" ;;
esac
