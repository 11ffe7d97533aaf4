#!/bin/bash
# PROTOCOL.md. Usage: run.sh train RECIPE [SEED...] | choose | disagreement | heldout RECIPE
#   amendment 1: run.sh retrain [SEED...] | check | screen80 | decide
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
retrain) SEEDS="${*:2}" train_seeds experiments/DrawSVG-v1/shared_iter_choice $O shared_iter ;;
check) .venv/bin/python $D/../shared_iter6_choice/host_check.py --runs $O --run-name shared_iter \
         --recorded $D/../shared_iter_choice/selection \
         --recorded-runs runs/opd_drawsvg_shared_iter_recorded | tee $D/host_check.md ;;
screen80) $(python_for "${WORKERS:-2}") $P/heldout.py --task DrawSVG-v1 --split screening \
            --first-seed 10 --seeds 40 --no-teacher --recipe shared_iter shared_iter_k16 \
            --runs $O --out $O/screen80 --workers "${WORKERS:-2}" ;;
decide) .venv/bin/python $D/noninferiority.py --paired $O/screen80/paired.json \
          --incumbent shared_iter --challenger shared_iter_k16 --margin 0.05 \
          --choice $D/choice.json --out-dir $D ;;
esac
