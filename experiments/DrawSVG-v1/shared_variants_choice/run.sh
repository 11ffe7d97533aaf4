#!/bin/bash
# PROTOCOL.md. Usage: run.sh train RECIPE [SEED...] | [R32=1] choose | disagreement[_r32] | heldout RECIPE
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared_variants/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/shared_variants_choice
O=runs/opd_drawsvg_shared_variants; mkdir -p "$O"
case "$1" in
train) SEEDS="${*:3}" train_seeds $D $O "$2" ;;
choose) .venv/bin/python $P/choose.py --rule success --incumbent shared_iter --margin 0.05 \
          --runs runs/opd_drawsvg_shared_iter_recorded $O \
          --candidates shared_iter shared_exact shared_iter_lr1e3 ${R32:+shared_iter_r32} --out-dir $D ;;
disagreement) NOISES=shared heldout_disagreement DrawSVG-v1 $O $D shared_exact shared_iter_lr1e3 ;;
disagreement_r32) NOISES=shared TAG=_r32 heldout_disagreement DrawSVG-v1 $O $D shared_iter_r32 ;;
heldout) heldout_tables DrawSVG-v1 $O $D "$2" ;;
esac
