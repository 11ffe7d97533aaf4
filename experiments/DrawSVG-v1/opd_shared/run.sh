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
  heldout_disagreement DrawSVG-v1 $O $D shared_long ;;
esac
