#!/bin/bash
# PROTOCOL.md. Usage: run.sh train RECIPE | spot | choose | heldout WINNER [OTHER]
# CORE picks the core (default 1). Outputs under runs/opd_push_choice/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/recipe_choice
O=runs/opd_push_choice; mkdir -p "$O"
case "$1" in
train) train_seeds $D $O "$2" ;;
# teacher and released on 5 held-out scenes x 2 banks, no cache: compared with round 13
spot) run python $P/heldout.py --task PushCube-v1 --recipe --train-seeds --runs $O \
        --out $O/spot --seeds 5 --first-seed 40 --workers 1 ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent long_iter --margin 0.05 \
          --runs $O --candidates long_iter shared_long --out-dir $D ;;
heldout)
  # spot check failed (2/20 outcomes equal round 13's): teacher and released are
  # evaluated here, with the students, and stored in the cache
  heldout_tables PushCube-v1 $O $D "${@:2}"
  heldout_disagreement PushCube-v1 $O $D "$2" ;;
esac
