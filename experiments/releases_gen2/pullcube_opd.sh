#!/usr/bin/env bash
# `--recipe default` here is the iterative default of its time: rerun from commit df391b6 (the last with it;
# OPD_PROTOCOL.md amendment 9 moved the default) to reproduce these records.
# OPD_PROTOCOL.md amendment 6: PullCube-v1's default OPD, training seeds 0-2, then the held-out and the
# randomised evaluations of all three students (each skipped when its output exists).
#   CORE=1 experiments/releases_gen2/pullcube_opd.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2 T=PullCube-v1 R=runs/gen2/PullCube-v1-60k C=${CORE:-1}
W="taskset -c $C .venv/bin/wamopd"
ads=()
for s in 0 1 2; do  # done when the run exited cleanly (selected/ is rewritten every round); --resume continues
  O=$G/opd_$T/seed$s
  [ -f "$O/opd.done" ] || { $W opd --task $T --release $R --recipe default --seed "$s" --resume --out "$O" \
    > "$G/$T.opd$s.log" 2>&1 && touch "$O/opd.done"; }
  ads+=("opd_s$s=$O/selected/adapters.safetensors")
done
[ -f "$G/eval_$T/paired.json" ] || $W eval --task $T --release $R --seeds 80 --banks 0 1 \
  --cache "$G/cache_PullCube-v1-60k" --adapters "${ads[@]}" --out "$G/eval_$T" > "$G/$T.eval.log" 2>&1
$PY experiments/releases_gen2/opd_table.py "$G/eval_$T" > "$G/$T.table.log" 2>&1
[ -f "$G/rand_opd_$T/paired.json" ] || $W eval --task $T --release $R --seeds 80 --banks 0 1 \
  --randomize default,seed=0 --cache "$G/cache_rand_$T" --adapters "${ads[@]}" \
  --out "$G/rand_opd_$T" > "$G/rand_opd_$T.log" 2>&1
$PY experiments/releases_gen2/opd_table.py "$G/rand_opd_$T" > "$G/rand_opd_$T.table.log" 2>&1
echo "done $(date)"
