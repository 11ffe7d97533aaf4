#!/usr/bin/env bash
# RollBall-v1 as declared in RELEASE_RULE.md ("A fourth task without a motion planner"), on one core,
# resumable (each stage is skipped when its output exists):
#   1. the state PPO expert to 2 000 000 env steps, 2. its first 170 successes as a ManiSkill trajectory
#   file (the release takes the first 150 that reproduce), 3. the release from that file, 4. if the
#   teacher passed §1: the study (§3) and the generation's budget over every task whose teacher passed,
#   then the held-out checks (§4).
#   CORE=1 experiments/releases_gen2/rollball.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
G=runs/gen2 T=RollBall-v1 C=${CORE:-1}
W="taskset -c $C .venv/bin/wamopd"
E=runs/ppo_RollBall-v1 D=$G/RollBall-v1_demos
mkdir -p "$D"
R=""; [ -f "$E/checkpoint.pt" ] && R="--resume"
[ -f "$E/summary.json" ] || [ -f "$D/ppo_expert.h5" ] || $W ppo --task $T --frames 2000000 --max-episode-steps 80 \
  --gamma 0.95 --workers 1 --eval-every 25 --eval-episodes 8 --seed 0 --no-progress $R --out "$E" \
  >> runs/ppo_RollBall-v1.log 2>&1
[ -f "$D/ppo_expert.h5" ] || $W ppo-demos --expert "$E" --num-episodes 170 --first-seed 0 --max-attempts 2000 \
  --max-steps 80 --out "$D/ppo_expert.h5" > "$D/ppo_demos.log" 2>&1 \
  || { echo "fewer than 170 expert successes in 2000 attempts: the attempt ends here ($D/ppo_demos.log)"; exit 0; }
[ -f "$G/$T/card.json" ] || $W release --config "experiments/releases_gen2/$T.json" --out "$G/$T" > "$G/$T.log" 2>&1
passed=$($PY -c "import json; print(json.load(open('$G/$T/card.json'))['teacher_gate']['passed'])")
[ "$passed" = True ] || { echo "teacher gate failed on $T: not released (RELEASE_RULE.md)"; exit 0; }
[ -f "$G/$T/work/study.json" ] || taskset -c "$C" $PY experiments/releases_gen2/study.py "$G/$T" > "$G/$T.study.log" 2>&1
CORE=$C experiments/releases_gen2/finish_task.sh $T PushCube-v1 DrawSVG-v1 PullCube-v1-60k $T
echo "done $(date)"
