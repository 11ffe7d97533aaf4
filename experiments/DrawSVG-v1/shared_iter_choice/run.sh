#!/bin/bash
# PROTOCOL.md. Usage: run.sh train SEED... | choose | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared_iter/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/shared_iter_choice
O=runs/opd_drawsvg_shared_iter; mkdir -p "$O"
case "$1" in
train) SEEDS="${*:2}" train_seeds $D $O shared_iter ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_long --margin 0.05 \
          --runs runs/opd_drawsvg_shared $O --candidates shared_long shared_iter --out-dir $D ;;
heldout)
  heldout_tables DrawSVG-v1 $O $D shared_iter
  heldout_disagreement DrawSVG-v1 $O $D shared_iter ;;
esac
