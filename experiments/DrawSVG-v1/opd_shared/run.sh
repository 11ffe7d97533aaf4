#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train | heldout
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg_shared/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/opd_shared
O=runs/opd_drawsvg_shared; mkdir -p "$O"
case "$1" in
precache) precache_baselines DrawSVG-v1 $O ;;  # this host's cache
train) train_seeds $D $O shared_long ;;
heldout)
  heldout_tables DrawSVG-v1 $O $D shared_long
  A=""; for s in 0 1 2; do A="$A shared_long_s$s=$O/shared_long_s$s/selected/adapters.safetensors"; done
  for noise in shared independent; do
    X=$([ $noise = independent ] && echo "--teacher-row --draws 4" || echo "--teacher-noise shared")
    run python benchmarks/opd_disagreement.py --task DrawSVG-v1 --seeds 10 $X --adapters $A \
      --json "$D/disagreement_$noise.json" | tee "$D/disagreement_$noise.md"
  done ;;
esac
