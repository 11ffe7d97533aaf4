#!/bin/bash
# PROTOCOL.md. Usage: run.sh configs | train | heldout. Outputs under runs/exact_cool/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/exact_cool
O=runs/exact_cool; mkdir -p "$O"
R=long_iter_cool_exact
case "$1" in
configs) for s in 0 1 2; do
           .venv/bin/wamopd opd --task PushCube-v1 --recipe long_iter_cool --seed $s --out x \
             --label-mode exact_condition --print-config > $D/${R}_s$s.json
         done ;;
train) CORE=0 SEEDS="0 2" train_seeds $D $O $R &
       CORE=1 SEEDS=1 train_seeds $D $O $R &
       wait ;;
heldout) .venv/bin/python $P/heldout.py --task PushCube-v1 --recipe $R long_iter_cool long_iter \
           --runs $O runs/temperature --seeds 80 --out $O/heldout --workers 2 \
           --cache runs/outcome_cache
         for r in $R long_iter_cool long_iter; do
           .venv/bin/python $P/analyse.py $O/heldout/paired.json --recipe $r \
             --out $D/table_$r.json | tee $D/table_$r.md
         done
         .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
           --challenger $R --out-dir $D
         .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
           --challenger $R --incumbent long_iter_cool --out-dir $D \
           --round16 docs/results/pushcube_temperature/heldout/paired.json ;;
esac
