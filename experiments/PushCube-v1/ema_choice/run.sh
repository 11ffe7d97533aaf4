#!/bin/bash
# PROTOCOL.md. Usage: run.sh train RECIPE | choose | heldout
# CORE picks the core (default 1); SEEDS the training seeds. Outputs under runs/opd_push_ema/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/ema_choice
O=runs/opd_push_ema; mkdir -p "$O"
case "$1" in
train) train_seeds $D $O "$2" ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent long_iter --margin 0.05 \
          --runs $O --candidates long_iter long_iter_ema --out-dir $D ;;
# both recipes' selected checkpoints beside the cached teacher / released, 160 units
heldout) heldout_tables PushCube-v1 $O $D long_iter_ema long_iter ;;
esac
