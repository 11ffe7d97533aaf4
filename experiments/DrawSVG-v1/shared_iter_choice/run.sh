#!/bin/bash
# PROTOCOL.md. Usage: run.sh train SEED... | choose | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared_iter/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/shared_iter_choice
O=runs/opd_drawsvg_shared_iter; mkdir -p "$O"
case "$1" in
train)
  for s in "${@:2}"; do
    out=$O/shared_iter_s$s; [ -f "$out/.done" ] && continue; start=$(date +%s)
    run wamopd opd --config $D/shared_iter_s$s.json --out $out --overwrite > $out.log 2>&1
    echo "shared_iter_s$s $(( $(date +%s) - start )) s" >> $O/driver.log; touch $out/.done
  done ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_long --margin 0.05 \
          --runs runs/opd_drawsvg_shared $O --candidates shared_long shared_iter --out-dir $D ;;
heldout)
  heldout_tables DrawSVG-v1 $O $D shared_iter
  A=""; for s in 0 1 2; do A="$A shared_iter_s$s=$O/shared_iter_s$s/selected/adapters.safetensors"; done
  for noise in shared independent; do
    X=$([ $noise = independent ] && echo "--teacher-row --draws 4" || echo "--teacher-noise shared")
    run python benchmarks/opd_disagreement.py --task DrawSVG-v1 --seeds 10 $X --adapters $A \
      --json "$D/disagreement_$noise.json" | tee "$D/disagreement_$noise.md"
  done ;;
esac
