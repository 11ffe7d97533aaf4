#!/usr/bin/env bash
# `--recipe default` here is the iterative default of its time: rerun from commit df391b6 (the last with it;
# OPD_PROTOCOL.md amendment 9 moved the default) to reproduce these records.
# The multi-task pair as run (RELEASE_RULE.md "A multi-task pair", RETENTION_PROTOCOL.md); resumable:
#   1. the release (demos: each task's second-generation folder), 2. held-out checks of teacher and
#   released student on both tasks (one eval) and their plan diagnostics, into the card, 3. default OPD on PushCube-v1, seeds 0-2,
#   4. the retention evaluation (every task, every seed). CORE picks the core (default 0); NAME the
#   attempt's config (default PushCube-v1+PullCube-v1, the first; PushCube-v1+PullCube-v1-120k the second).
#   CORES (default CORE) lists the cores the stages after the release may use, e.g. CORES=0,1: the
#   evaluations run one worker per core and the OPD seeds run side by side, one per core.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
NAME=${NAME:-PushCube-v1+PullCube-v1}
G=runs/gen2 P=runs/gen2/multi/$NAME M=runs/gen2/multi/${NAME}_runs CORE=${CORE:-0}
CORES=${CORES:-$CORE}
IFS=, read -r -a CORE_LIST <<< "$CORES"
W="taskset -c $CORE .venv/bin/wamopd" WE="taskset -c $CORES .venv/bin/wamopd" NW=${#CORE_LIST[@]}
D=runs/gen2/multi/demos_root
mkdir -p "$D" "$M"
ln -sfn "$PWD/$G/PushCube-v1/work/demos" "$D/PushCube-v1"
ln -sfn "$PWD/$G/PullCube-v1-60k/work/demos" "$D/PullCube-v1"
FIRST=runs/gen2/multi/PushCube-v1+PullCube-v1
if [ "$P" != "$FIRST" ] && [ ! -d "$P/codec" ] && [ -f "$FIRST/codec/codec.safetensors" ]; then
  mkdir -p "$P"  # a later attempt reuses the first one's codec (same codec-stage fields), copied whole
  rm -rf "$P/codec.tmp" && cp -r "$FIRST/codec" "$P/codec.tmp" && cp "$FIRST/release_config.json" "$P/release_config.json"
  mv "$P/codec.tmp" "$P/codec"
fi
[ -f "$P/card.json" ] || $W release --config "experiments/releases_gen2/multitask/$NAME.json" \
  --demos "$D" --out "$P" > "$M/release.log" 2>&1
passed=$(.venv/bin/python -c "import json; print(json.load(open('$P/card.json'))['teacher_gate']['passed'])")
[ "$passed" = True ] || { echo "teacher gate failed: no retention study (RETENTION_PROTOCOL.md)"; exit 0; }
[ -f "$M/heldout/paired.json" ] || $WE eval --release "$P" --seeds 80 --banks 0 1 --cache "$M/cache" \
  --workers "$NW" --out "$M/heldout" > "$M/heldout.log" 2>&1
[ -f "$M/plan.json" ] || taskset -c "$CORE" .venv/bin/python benchmarks/plan_diagnostics.py --release "$P" \
  --seeds 20 --models teacher student --json "$M/plan.json" > "$M/plan.log" 2>&1
.venv/bin/python experiments/releases_gen2/card_heldout.py "$P" "$M/heldout" "$M/plan.json"
ads=() i=0
for s in 0 1 2; do  # one seed per core at a time; a seed is done when its run exited cleanly (opd.done),
  # since selected/ is rewritten after every round; --resume continues a killed run
  c=${CORE_LIST[$((i % NW))]} i=$((i + 1)) O=$M/opd/seed$s
  [ -f "$O/opd.done" ] || { taskset -c "$c" .venv/bin/wamopd opd --task PushCube-v1 --release "$P" \
    --recipe default --seed "$s" --resume --out "$O" > "$M/opd$s.log" 2>&1 && touch "$O/opd.done"; } &
  [ $((i % NW)) -eq 0 ] && wait
  ads+=("opd_s$s=$O/selected/adapters.safetensors")
done
wait
for s in 0 1 2; do [ -f "$M/opd/seed$s/opd.done" ] || { echo "OPD seed $s did not finish: see $M/opd$s.log"; exit 1; }; done
[ -f "$M/retention/paired.json" ] || $WE eval --release "$P" --seeds 80 --banks 0 1 --cache "$M/cache" \
  --workers "$NW" --adapters "${ads[@]}" --out "$M/retention" > "$M/retention.log" 2>&1
.venv/bin/python experiments/releases_gen2/multitask/retention_table.py "$M/retention"
echo "done $(date)"
