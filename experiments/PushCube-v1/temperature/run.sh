#!/bin/bash
# PROTOCOL.md. Usage: run.sh diagnostic | configs | train | heldout. Outputs under runs/temperature/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/temperature
O=runs/temperature; mkdir -p "$O"
case "$1" in
diagnostic) env OMP_NUM_THREADS=1 .venv/bin/python $D/diagnostic.py --out $O/diagnostic --workers 2
            .venv/bin/python $D/decide.py $O/diagnostic/paired.json --out $D/choice.json ;;
# Part B's configs: long_iter, and long_iter with the chosen label_noise_scale
configs) S=$(.venv/bin/python -c "import json; c = json.load(open('$D/choice.json')); \
                 assert c['run_part_b'], 'Part A says: do not run Part B'; print(c['s_star'])")
         for s in 0 1 2; do
           .venv/bin/wamopd opd --task PushCube-v1 --recipe long_iter --seed $s --out x \
             --print-config > $D/long_iter_s$s.json
           .venv/bin/wamopd opd --task PushCube-v1 --recipe long_iter --seed $s --out x \
             --label-noise-scale "$S" --print-config > $D/long_iter_cool_s$s.json
         done ;;
train) CORE=0 train_seeds $D $O long_iter_cool &
       CORE=1 train_seeds $D $O long_iter &
       wait ;;
heldout) heldout_tables PushCube-v1 $O $D long_iter_cool long_iter
         .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
           --challenger long_iter_cool --out-dir $D ;;
# amendment 1 (descriptive): the teacher at scales 1 and 0 on the held-out units
teacher_heldout) env OMP_NUM_THREADS=1 .venv/bin/python $D/diagnostic.py --split heldout \
                   --teacher-only --out $O/teacher_heldout --workers 2 ;;
esac
