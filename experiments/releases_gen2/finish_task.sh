#!/usr/bin/env bash
# After a task's study (RELEASE_RULE.md §3-4), on one core: the generation's budget over the
# studied tasks whose teacher passed, then (if the task's release already used that budget)
# its held-out checks into the card. A budget other than the card's stops here: the tasks
# are released again first (run.sh's final stage).
#   CORE=0 experiments/releases_gen2/finish_task.sh DrawSVG-v1 PushCube-v1 DrawSVG-v1
#   (first argument: the task to finish; the rest: every studied task folder under runs/gen2)
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python W=".venv/bin/wamopd"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2 T=$1 C=${CORE:-0}
shift
while [ ! -f "$G/$T/work/study.json" ]; do sleep 30; done
$PY experiments/releases_gen2/choose_budget.py "${@/#/$G/}"
B=$($PY -c "import json; print(json.load(open('experiments/releases_gen2/budget.json')).get('student_budget', ''))")
USED=$($PY -c "import json; c=json.load(open('$G/$T/card.json')); print(c['release_config'].get('student', c['release_config']).get('student_steps', 200))")
[ "$B" = "$USED" ] || { echo "budget $B differs from the card's $USED: release again first"; exit 3; }
taskset -c "$C" $W eval --task "$T" --release "$G/$T" --seeds 80 --banks 0 1 \
  --cache "$G/cache_$T" --out "$G/heldout_$T" > "$G/$T.heldout.log" 2>&1
taskset -c "$C" $PY benchmarks/plan_diagnostics.py --release "$G/$T" --seeds 20 --models teacher student \
  --json "$G/plan_$T.json" > "$G/$T.plan.log" 2>&1
$PY experiments/releases_gen2/card_heldout.py "$G/$T" "$G/heldout_$T" "$G/plan_$T.json"
