#!/bin/bash
# PROTOCOL.md. Usage: run.sh train | heldout | disagreement. CORE picks the core (default 1).
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PullCube-v1/long_iter_replication
O=runs/opd_pull_replication
case "$1" in
train) train_seeds $D $O long_iter ;;
heldout) heldout_tables PullCube-v1 $O $D long_iter ;;
disagreement) heldout_disagreement PullCube-v1 $O $D long_iter ;;
esac
