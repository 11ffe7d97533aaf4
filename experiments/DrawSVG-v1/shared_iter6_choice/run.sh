#!/bin/bash
# PROTOCOL.md. Usage: run.sh train SEED... | precache | check | choose | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared_iter6/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/shared_iter6_choice
O=runs/opd_drawsvg_shared_iter6; mkdir -p "$O"
case "$1" in
train) # each seed: a copy of the incumbent's finished 3-round run, resumed to 6 rounds;
  # without it (a new host, amendment 1) the 6-round run from scratch
  for s in "${@:2}"; do
    out=$O/shared_iter6_s$s inc=runs/opd_drawsvg_shared_iter/shared_iter_s$s
    [ -f "$out/.done" ] && continue
    [ -d "$out" ] || { [ -f "$inc/.done" ] && cp -a "$inc" "$out"; } || true
    rm -f "$out/.done"
    start=$(date +%s)
    run wamopd opd --config $D/shared_iter6_s$s.json --out "$out" --resume > "$out.log" 2>&1
    echo "shared_iter6_s$s $(( $(date +%s) - start )) s" >> "$O/driver.log"
    touch "$out/.done"
  done ;;
precache) precache_baselines DrawSVG-v1 $O ;;
check) .venv/bin/python $D/host_check.py --runs $O --recorded $D/../shared_iter_choice/selection \
         --recorded-runs runs/opd_drawsvg_shared_iter_recorded | tee $D/host_check.md ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_iter --margin 0.05 \
          --runs runs/opd_drawsvg_shared_iter runs/opd_drawsvg_shared_iter_recorded $O \
          --candidates shared_iter shared_iter6 --out-dir $D ;;
heldout)
  heldout_tables DrawSVG-v1 $O $D shared_iter6
  heldout_disagreement DrawSVG-v1 $O $D shared_iter6 ;;
esac
