#!/usr/bin/env bash
# `--recipe default` here is the iterative default of its time: rerun from commit df391b6 (the last with it;
# OPD_PROTOCOL.md amendment 9 moved the default) to reproduce these records.
# The second-generation releases as run (RELEASE_RULE.md, OPD_PROTOCOL.md): one core per task.
#   stage 1 (started first): wamopd release --config experiments/releases_gen2/$T.json --out runs/gen2/$T
#   stage 2: the study (candidate budgets, temperatures on S2, gaps on S3), per task
#   stage 3: the generation's budget, then the final release of every task whose teacher passed
#   stage 4: held-out checks (teacher and released at their card temperatures, 160 units)
#   stage 5: default OPD, training seeds 0, 1, 2, then one evaluation with every seed
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2
declare -A CORE=([PushCube-v1]=0 [PullCube-v1]=1)

study() {
  local t=$1
  while [ ! -f "$G/$t/card.json" ]; do sleep 20; done
  taskset -c "${CORE[$t]}" $PY experiments/releases_gen2/study.py "$G/$t" > "$G/$t.study.log" 2>&1
}
if [ "${SKIP_STUDY:-0}" != 1 ]; then
  study PushCube-v1 & study PullCube-v1 & wait
fi
$PY experiments/releases_gen2/choose_budget.py "$G/PushCube-v1" "$G/PullCube-v1"
B=$($PY -c "import json; print(json.load(open('experiments/releases_gen2/budget.json')).get('student_budget', ''))")
PASSED=$($PY -c "import json; print(' '.join(json.load(open('experiments/releases_gen2/budget.json'))['tasks']))")
[ -n "$B" ] || { echo "no teacher passed the gate: nothing to release"; exit 0; }

after_release() {
  local t=$1 c=${CORE[$1]}
  taskset -c "$c" .venv/bin/wamopd release --config "experiments/releases_gen2/$t.json" --student-steps "$B" \
    --out "$G/$t" > "$G/$t.final.log" 2>&1  # (as first run it passed --overwrite, which release lacks)
  taskset -c "$c" .venv/bin/wamopd eval --task "$t" --release "$G/$t" --seeds 80 --banks 0 1 \
    --cache "$G/cache_$t" --out "$G/heldout_$t" > "$G/$t.heldout.log" 2>&1
  taskset -c "$c" $PY benchmarks/plan_diagnostics.py --release "$G/$t" --seeds 20 --models teacher student \
    --json "$G/plan_$t.json" > "$G/$t.plan.log" 2>&1
  $PY experiments/releases_gen2/card_heldout.py "$G/$t" "$G/heldout_$t" "$G/plan_$t.json"
  local adapters=()
  for s in 0 1 2; do
    taskset -c "$c" .venv/bin/wamopd opd --task "$t" --release "$G/$t" --recipe default --seed "$s" \
      --out "$G/opd_$t/seed$s" > "$G/$t.opd$s.log" 2>&1
    adapters+=("opd_s$s=$G/opd_$t/seed$s/selected/adapters.safetensors")
  done
  taskset -c "$c" .venv/bin/wamopd eval --task "$t" --release "$G/$t" --seeds 80 --banks 0 1 \
    --cache "$G/cache_$t" --adapters "${adapters[@]}" --out "$G/eval_$t" > "$G/$t.eval.log" 2>&1
  $PY experiments/releases_gen2/opd_table.py "$G/eval_$t" > "$G/$t.table.log" 2>&1
}
for t in $PASSED; do after_release "$t" & done
wait
