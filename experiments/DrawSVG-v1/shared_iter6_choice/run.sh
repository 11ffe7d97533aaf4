#!/bin/bash
# PROTOCOL.md. Usage: run.sh train SEED... | choose | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared_iter6/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/shared_iter6_choice
O=runs/opd_drawsvg_shared_iter6; mkdir -p "$O"
case "$1" in
train) # each seed: a copy of the incumbent's finished 3-round run, resumed to 6 rounds
  for s in "${@:2}"; do
    out=$O/shared_iter6_s$s
    [ -f "$out/.done" ] && continue
    [ -d "$out" ] || cp -a runs/opd_drawsvg_shared_iter/shared_iter_s$s "$out"
    rm -f "$out/.done"
    start=$(date +%s)
    run wamopd opd --config $D/shared_iter6_s$s.json --out "$out" --resume > "$out.log" 2>&1
    echo "shared_iter6_s$s $(( $(date +%s) - start )) s" >> "$O/driver.log"
    touch "$out/.done"
  done ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_iter --margin 0.05 \
          --runs runs/opd_drawsvg_shared_iter $O --candidates shared_iter shared_iter6 --out-dir $D ;;
heldout)
  heldout_tables DrawSVG-v1 $O $D shared_iter6
  heldout_disagreement DrawSVG-v1 $O $D shared_iter6 ;;
esac
