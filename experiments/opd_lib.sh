# Shared by the OPD protocol scripts (experiments/<task>/<protocol>/run.sh); source it
# after `cd` to the repository root. CORE picks the core (default 1).
CORE=${CORE:-1}
P=experiments/PullCube-v1/opd_default  # heldout.py, choose.py, analyse.py
# one pinned single-threaded process
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
# train_seeds CONFIG_DIR OUT_DIR RECIPE...: wamopd opd for seeds 0 1 2 (seed-major),
# skipping finished runs, with one wall-time line per run in OUT_DIR/driver.log
train_seeds() {
  local cfgs=$1 out_root=$2; shift 2
  mkdir -p "$out_root"
  for s in 0 1 2; do for r in "$@"; do
    local out=$out_root/${r}_s$s start
    [ -f "$out/.done" ] && continue
    start=$(date +%s)
    run wamopd opd --config "$cfgs/${r}_s$s.json" --out "$out" --overwrite > "$out.log" 2>&1
    echo "${r}_s$s $(( $(date +%s) - start )) s" >> "$out_root/driver.log"
    touch "$out/.done"
  done; done
}
# python_for WORKERS: one pinned worker, or unpinned for the process backend
python_for() { if [ "$1" = 1 ]; then echo "run python"; else echo "env OMP_NUM_THREADS=1 .venv/bin/python"; fi; }
