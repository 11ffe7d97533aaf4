#!/bin/bash
# PROTOCOL.md. Usage: run.sh link | train RECIPE | choose | heldout | pairs | extend | heldout8
# CORE picks the core (default 1); SEEDS the training seeds. Outputs under runs/opd_push_epochs/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/epochs_choice
O=runs/opd_push_epochs; mkdir -p "$O"
case "$1" in
# the incumbent's runs are ../ema_choice's (this host, this round)
link) for s in 0 1 2; do ln -sfn ../opd_push_ema/long_iter_s$s $O/long_iter_s$s; done ;;
train) train_seeds $D $O "$2" ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent long_iter --margin 0.05 \
          --runs $O --candidates long_iter long_iter_e6 --out-dir $D ;;
# both recipes' selected checkpoints beside the cached teacher / released, 160 units
heldout) heldout_tables PushCube-v1 $O $D long_iter_e6 long_iter ;;
pairs) .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O/heldout/paired.json \
         --challenger long_iter_e6 --out-dir $D ;;
# amendment 1: copy each finished 6-round run and resume it with 8 rounds (SEEDS, CORE)
extend) for s in ${SEEDS:-0 1 2}; do
    src=$O/long_iter_e6_s$s dst=$O/long_iter_e6r8_s$s
    [ -f "$dst/.done" ] && continue
    rm -rf "$dst"; cp -r "$src" "$dst"; rm -f "$dst/.done"
    start=$(date +%s)
    run wamopd opd --config $D/long_iter_e6r8_s$s.json --out "$dst" --resume > "$dst.log" 2>&1
    echo "long_iter_e6r8_s$s $(( $(date +%s) - start )) s" >> $O/driver.log; touch "$dst/.done"
  done ;;
# (its own runs folder: $O/heldout/ holds the 6-round evaluation, which paired_evaluate
# refuses to overwrite with another config)
heldout8) O8=runs/opd_push_e6r8; mkdir -p $O8
  for s in 0 1 2; do ln -sfn ../opd_push_epochs/long_iter_e6r8_s$s $O8/long_iter_e6r8_s$s; done
  heldout_tables PushCube-v1 $O8 $D long_iter_e6r8
  .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py $O8/heldout/paired.json \
    --challenger long_iter_e6r8 --out-dir $D ;;
esac
