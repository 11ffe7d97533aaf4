#!/bin/bash
# PROTOCOL.md. Usage: run.sh screening | heldout (then analyse.py). Outputs under runs/student_temperature/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PushCube-v1/student_temperature
O=runs/student_temperature; mkdir -p "$O"
PY="env OMP_NUM_THREADS=1 .venv/bin/python"
case "$1" in
screening) $PY $D/scales.py --split screening --scales 1 0.8 0.6 --runs runs/temperature \
             --out $O/screening
           $PY $D/decide.py $O/screening/paired.json --out $D/choice.json ;;
heldout) S=$($PY -c "import json; c = json.load(open('$D/choice.json')); \
             assert c['run_part_b'], 'Part A says: do not run Part B'; print(c['s_star'])")
         $PY $D/scales.py --split heldout --scales "$S" --runs runs/temperature \
           --out $O/heldout --cache runs/outcome_cache
         $PY $D/analyse.py $O/heldout/paired.json docs/results/pushcube_temperature/heldout/paired.json ;;
esac
