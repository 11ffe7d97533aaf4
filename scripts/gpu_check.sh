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
#      against ManiSkill's own vector-env loop in the same run);
#   4. a 1-GPU DDP smoke run: benchmarks/ddp_update.py --device cuda --ranks 1 (torchrun,
#      nccl, DistributedDataParallel over the LoRA adapters; fails if its adapters differ
#      from the one-process run's by more than 1e-5);
#   5. the teacher-labelling pool on the GPU: benchmarks/labelling_throughput.py
#      --pool-workers 2 --only-pool --device cuda (two Ray actors sharing the GPU; fails
#      unless their labels are bit-identical to the local labeller's).
#
# Outputs (pytest log, benchmark tables) go to outputs/gpu_check/ too. Exit status: 0 when
# the tests pass and every check ran and passed, 1 otherwise, 2 without an NVIDIA GPU (then
# nothing is installed or run).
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
export WAMOPD_EXTRAS=${WAMOPD_EXTRAS:-dev,ray}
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

say "1-GPU DDP smoke: benchmarks/ddp_update.py --device cuda --ranks 1"
if "$VPY" -c "import torch.distributed as d; raise SystemExit(not d.is_nccl_available())"; then
  "$VPY" benchmarks/ddp_update.py --device cuda --ranks 1 --tiny --steps 10 2>&1 \
    | tee "$OUT/ddp_update.md"
  [ "${PIPESTATUS[0]}" -eq 0 ] || { say "DDP smoke FAILED"; status=1; }
else
  say "DDP smoke skipped: this torch build has no NCCL"
fi

say "labelling pool on the GPU: benchmarks/labelling_throughput.py --pool-workers 2 --only-pool"
if "$VPY" -c "import ray" 2>/dev/null; then
  CUBLAS_WORKSPACE_CONFIG=:4096:8 "$VPY" benchmarks/labelling_throughput.py --pool-workers 2 \
    --only-pool --device cuda --contexts 64 2>&1 | tee "$OUT/labelling_pool.md"
  [ "${PIPESTATUS[0]}" -eq 0 ] || { say "labelling pool FAILED"; status=1; }
else
  say "labelling pool skipped: Ray is not installed in $VENV (WAMOPD_EXTRAS=dev,ray)"
fi

say "done (status $status); outputs in $OUT/"
exit "$status"
