#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | choose | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PullCube-v1/opd_long
O=runs/opd_long
case "$1" in
train) train_seeds $D $O scaled_iter long_iter ;;
choose)
  .venv/bin/python $P/choose.py --runs "$O" --candidates scaled_iter long_iter --out-dir $D ;;
heldout) heldout_tables PullCube-v1 $O $D scaled_iter long_iter ;;
esac
