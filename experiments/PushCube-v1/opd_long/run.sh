#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | heldout. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/opd_long
O=runs/opd_long_push
case "$1" in
train) train_seeds $D $O long_iter ;;
heldout) heldout_tables PushCube-v1 $O $D long_iter ;;
esac
