#!/usr/bin/env bash
# The GPU path in one command, on a machine with an NVIDIA GPU:
#
#   bash scripts/gpu_check.sh [gpu_throughput.py flags, e.g. --batches 16 1024]
#
#   1. a virtual environment of its own (outputs/gpu_check/.venv, git-ignored;
#      VENV=... to change), set up by
#      scripts/install.sh with a CUDA torch build (WAMOPD_TORCH_SPEC, default
#      torch==2.13.0, from WAMOPD_TORCH_INDEX, default the cu128 wheel index) and the
#      package with its dev extra (WAMOPD_EXTRAS);
#   2. the gpu-marked tests (pytest -m gpu: ManiSkillEnv(num_envs=B,
#      sim_backend="physx_cuda", device="cuda") end to end);
#   3. benchmarks/gpu_throughput.py (PickCube-v1 state and rgb 64x64, B = 16 ... 1024,
#      against ManiSkill's own vector-env loop in the same run).
#
# Outputs (pytest log, benchmark table) go to outputs/gpu_check/ too. Exit status: 0 when
# the tests pass and the benchmark ran, 1 otherwise, 2 without an NVIDIA GPU.
set -uo pipefail
cd "$(dirname "$0")/.."

say() { printf '[gpu_check] %s\n' "$*"; }
die() { printf '[gpu_check] ERROR: %s\n' "$1" >&2; exit "${2:-1}"; }

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L >/dev/null 2>&1; then
  die "no NVIDIA GPU here (nvidia-smi finds none): ManiSkill's GPU sim needs one" 2
fi
nvidia-smi -L

export VENV=${VENV:-outputs/gpu_check/.venv}
export WAMOPD_TORCH_SPEC=${WAMOPD_TORCH_SPEC:-torch==2.13.0}
export WAMOPD_TORCH_INDEX=${WAMOPD_TORCH_INDEX:-https://download.pytorch.org/whl/cu128}
export WAMOPD_EXTRAS=${WAMOPD_EXTRAS:-dev}
say "setting up $VENV ($WAMOPD_TORCH_SPEC from $WAMOPD_TORCH_INDEX, extras $WAMOPD_EXTRAS)"
bash scripts/install.sh || die "scripts/install.sh failed (see above)"
VPY="$VENV/bin/python"

"$VPY" - <<'EOF' || die "torch in $VENV sees no CUDA device: it holds a CPU build? delete $VENV, or set WAMOPD_TORCH_INDEX to the CUDA wheel index matching this driver, and rerun"
import torch
assert torch.cuda.is_available(), torch.__version__
print(f"[gpu_check] torch {torch.__version__} (CUDA {torch.version.cuda}) on {torch.cuda.get_device_name()}")
EOF

OUT=outputs/gpu_check
mkdir -p "$OUT"
status=0
say "gpu-marked tests"
"$VENV/bin/pytest" tests -m gpu -q -p no:cacheprovider 2>&1 | tee "$OUT/pytest_gpu.log"
[ "${PIPESTATUS[0]}" -eq 0 ] || { say "gpu tests FAILED (log: $OUT/pytest_gpu.log)"; status=1; }

say "benchmarks/gpu_throughput.py $*"
"$VPY" benchmarks/gpu_throughput.py "$@" 2>&1 | tee "$OUT/gpu_throughput.md"
[ "${PIPESTATUS[0]}" -eq 0 ] || { say "gpu_throughput.py FAILED"; status=1; }

say "done (status $status); outputs in $OUT/"
exit "$status"
