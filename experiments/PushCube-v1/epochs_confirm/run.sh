#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | heldout. Outputs under runs/opd_push_e6r8_confirm/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/epochs_confirm
O=runs/opd_push_e6r8_confirm; mkdir -p "$O"
case "$1" in
train) CORE=0 SEEDS=3 train_seeds $D $O long_iter_e6r8 &
       CORE=1 SEEDS=4 train_seeds $D $O long_iter_e6r8 &
       CORE=0,1 SEEDS=5 train_seeds $D $O long_iter_e6r8 &
       wait ;;
heldout) .venv/bin/python $P/heldout.py --task PushCube-v1 --recipe long_iter_e6r8 \
           --train-seeds 3 4 5 --runs $O --seeds 80 --out $O/heldout --workers 2 \
           --cache runs/outcome_cache
         .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
           --challenger long_iter_e6r8 --seeds 3 4 5 --out-dir $D
         .venv/bin/python $D/six_seeds.py runs/opd_push_e6r8/heldout/paired.json $O/heldout/paired.json ;;
esac
