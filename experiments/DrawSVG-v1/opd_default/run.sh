#!/bin/bash
# PROTOCOL.md. Usage: run.sh precache | train RECIPE | heldout RECIPE...
# CORE picks the core (default 1). Outputs under runs/opd_drawsvg/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/DrawSVG-v1/opd_default
O=runs/opd_drawsvg; mkdir -p "$O"
# SEED_CACHE: a paired.json to seed the cache from (same host only; amendment 3 sets none)
SEED_CACHE=${SEED_CACHE-experiments/DrawSVG-v1/video_first_20k_teacher/heldout/paired.json}
[ "$SEED_CACHE" = none ] && SEED_CACHE=
case "$1" in
precache) precache_baselines DrawSVG-v1 $O "$SEED_CACHE" ;;
train) train_seeds $D $O "$2" ;;
heldout) shift; heldout_tables DrawSVG-v1 $O $D "$@" ;;  # amendment 4: SCENES=40
esac
