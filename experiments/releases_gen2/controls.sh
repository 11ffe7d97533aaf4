#!/usr/bin/env bash
# Issue 41's control rows on a second-generation pair (OPD_PROTOCOL.md, amendments 2 and 7).
# Rows other than fixed_package_ao and off_policy_fixed ran over the iterative default of their time (`--recipe
# default` before OPD_PROTOCOL.md amendment 9): rerun those from commit df391b6 to reproduce their records.
#   TASK=DrawSVG-v1 : the pair runs/gen2/<TASK> (default PushCube-v1; REL=DIR another folder, CACHE=DIR its cache)
#   SEEDS="0 1": training seeds (default 0 1 2)
#   ROWS="action_only fixed_package off_policy_demos" (default) : OPD runs with controls/<row>.json (also joint,
#                 fixed_package_ao, off_policy_fixed)
#   ROWS=ppo      : PPO post-training of the released student at default OPD's env steps
#   ROWS=dtf      : distill-then-finetune (3 OPD rounds, then PPO from its adapters)
#   ROWS=eval     : one evaluation of the EVAL_ROWS students on the 160 held-out units (into EVAL_OUT;
#                 WORKERS=2 CORE=0,1 shards the units over two processes; EXTRA="NAME=FILE ..." adds policies)
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
T=${TASK:-PushCube-v1} G=runs/gen2 CORE=${CORE:-1}
R=${REL:-$G/$T} C=$G/ctrl_$T CACHE=${CACHE:-$G/cache_$T}
W="taskset -c $CORE .venv/bin/wamopd"
mkdir -p "$C"
# whether an OPD run folder holds its final selection (selection.json's `complete`; older runs: the last iteration)
finished() {
  [ -f "$1/selected/selection.json" ] && .venv/bin/python - "$1" <<'PY'
import json, sys
from pathlib import Path
from torchrl_wamopd.trainers import OPDConfig
run = Path(sys.argv[1])
sel = json.loads((run / "selected" / "selection.json").read_text())
last = max(e["iteration"] for e in sel["history"])
done = sel.get("complete", last >= OPDConfig.from_dict(json.loads((run / "config.json").read_text())).iterations)
sys.exit(0 if done else 1)
PY
}
for row in ${ROWS:-action_only fixed_package off_policy_demos}; do
  for s in ${SEEDS:-0 1 2}; do
    case $row in
      ppo) [ -f "$C/ppo/seed$s/lora_adapters.safetensors" ] || $W ppo-student --release "$R" --task $T \
             --reward dense --frames 20800 --seed "$s" --no-progress --out "$C/ppo/seed$s" > "$C/ppo$s.log" 2>&1 ;;
      dtf) [ -f "$C/dtf_opd/seed$s/selected/adapters.safetensors" ] || $W opd --task $T --release "$R" \
             --recipe default --rounds 3 --seed "$s" --out "$C/dtf_opd/seed$s" > "$C/dtf_opd$s.log" 2>&1
           [ -f "$C/dtf/seed$s/lora_adapters.safetensors" ] || $W ppo-student --release "$R" --task $T \
             --init-adapters "$C/dtf_opd/seed$s/selected/adapters.safetensors" --lora-alpha 16 --reward dense --frames 9600 \
             --seed "$s" --no-progress --out "$C/dtf/seed$s" > "$C/dtf$s.log" 2>&1 ;;
      eval) ;;
      *) run=$C/$row/seed$s  # a run stopped part-way is resumed, not taken for finished
         finished "$run" || $W opd --task $T --release "$R" \
           --recipe default --config "experiments/releases_gen2/controls/$row.json" --seed "$s" \
           --out "$run" $([ -f "$run/checkpoints/latest.json" ] && echo --resume) >> "$C/$row$s.log" 2>&1 ;;
    esac
  done
done
if [ "${ROWS:-}" = eval ]; then
  # EVAL_ROWS: the rows this evaluation holds (default OPD's seeds are in eval_$T already;
  # controls_table.py merges evaluations unit by unit, checking the first observations)
  ads=()
  for row in ${EVAL_ROWS:-action_only fixed_package off_policy_demos}; do
    for s in 0 1 2; do
      case $row in
        ppo|dtf) f=$C/$row/seed$s/lora_adapters.safetensors ;;
        *) f=$C/$row/seed$s/selected/adapters.safetensors ;;
      esac
      ads+=("${row}_s$s=$f")
    done
  done
  ads+=(${EXTRA:-})
  $W eval --task $T --release "$R" --seeds 80 --banks 0 1 --cache "$CACHE" \
    --adapters "${ads[@]}" ${WORKERS:+--workers $WORKERS} --out "$G/${EVAL_OUT:-eval_ctrl_$T}" > "$C/${EVAL_OUT:-eval}.log" 2>&1
fi
