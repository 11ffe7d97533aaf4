#!/bin/bash
# PROTOCOL.md's confirmation on a second task: train RECIPE (the rule's winner) with
# seeds 0, 1, 2 on TASK, then the 160-unit held-out evaluation with teacher and released.
# Usage: second_task.sh RECIPE TASK
set -euo pipefail
cd "$(dirname "$0")/../../.."
D=experiments/PullCube-v1/opd_default
R=$1; T=$2
CORE=${CORE:-0}
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
O=runs/opd_default/$T; mkdir -p "$O" "experiments/$T/opd_default"
for s in 0 1 2; do
  cfg=experiments/$T/opd_default/${R}_s$s.json
  .venv/bin/python -c "import json,sys; c=json.load(open('$D/${R}_s$s.json')); c['task']='$T'; json.dump(c, open('$cfg','w'), indent=1)"
  out=$O/${R}_s$s
  [ -f "$out/.done" ] || { run wamopd opd --config "$cfg" --out "$out" --overwrite > "$out.log" 2>&1; touch "$out/.done"; }
done
OMP_NUM_THREADS=1 .venv/bin/python $D/heldout.py --task "$T" --recipe "$R" --runs "$O" \
  --out "$O/heldout" --workers 2 > "$O/heldout.log" 2>&1
.venv/bin/python $D/analyse.py "$O/heldout/paired.json" --recipe "$R" \
  --out "experiments/$T/opd_default/heldout.json" | tee "experiments/$T/opd_default/heldout.md"
