#!/bin/bash
# PROTOCOL.md. Usage: run.sh configs | train | heldout. Outputs under runs/temperature_confirm/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/temperature_confirm
O=runs/temperature_confirm; mkdir -p "$O"
case "$1" in
configs) for s in 3 4 5; do
           .venv/bin/wamopd opd --task PushCube-v1 --recipe long_iter_cool --seed $s --out x \
             --print-config > $D/long_iter_cool_s$s.json
         done ;;
train) CORE=0 SEEDS=3 train_seeds $D $O long_iter_cool &
       CORE=1 SEEDS=4 train_seeds $D $O long_iter_cool &
       CORE=0,1 SEEDS=5 train_seeds $D $O long_iter_cool &
       wait ;;
heldout) .venv/bin/python $P/heldout.py --task PushCube-v1 --recipe long_iter_cool \
           --train-seeds 3 4 5 --runs $O --seeds 80 --out $O/heldout --workers 2 \
           --cache runs/outcome_cache
         .venv/bin/python $P/analyse.py $O/heldout/paired.json --recipe long_iter_cool \
           --out $D/table_long_iter_cool.json | tee $D/table_long_iter_cool.md
         .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
           --challenger long_iter_cool --seeds 3 4 5 --out-dir $D
         .venv/bin/python experiments/PushCube-v1/epochs_confirm/six_seeds.py \
           runs/temperature/heldout/paired.json $O/heldout/paired.json \
           --recipe long_iter_cool --out $D ;;
esac
