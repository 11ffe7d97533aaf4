# Shared by the OPD protocol scripts (experiments/<task>/<protocol>/run.sh); source it
# after `cd` to the repository root. CORE picks the core (default 1).
CORE=${CORE:-1}
P=experiments/PullCube-v1/opd_default  # heldout.py, choose.py, analyse.py
# one pinned single-threaded process
run() { OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c "$CORE" .venv/bin/"$@"; }
# train_seeds CONFIG_DIR OUT_DIR RECIPE...: wamopd opd for seeds $SEEDS (default 0 1 2;
# seed-major), skipping finished runs, with one wall-time line per run in
# OUT_DIR/driver.log. Two cores: CORE=0 SEEDS="0 2" ... & CORE=1 SEEDS=1 ...
train_seeds() {
  local cfgs=$1 out_root=$2; shift 2
  mkdir -p "$out_root"
  for s in ${SEEDS:-0 1 2}; do for r in "$@"; do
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
# heldout_tables TASK RUNS_DIR TABLE_DIR RECIPE...: the recipes' selected checkpoints
# (training seeds 0 1 2) beside the cached teacher / released on the held-out units,
# WORKERS processes (default 2), then one table per recipe in TABLE_DIR. SCENES: held-out
# scenes (default 80 = 160 units); another count suffixes the folder and tables (_80u).
heldout_tables() {
  local task=$1 runs=$2 tables=$3 w=${WORKERS:-2} s=${SCENES:-80} x r; shift 3
  x=$([ "$s" = 80 ] || echo "_$((2 * s))u")
  $(python_for "$w") $P/heldout.py --task "$task" --recipe "$@" --runs "$runs" \
    --seeds "$s" --out "$runs/heldout$x" --workers "$w" --cache runs/outcome_cache
  for r in "$@"; do
    .venv/bin/python $P/analyse.py "$runs/heldout$x/paired.json" --recipe "$r" \
      --out "$tables/table_$r$x.json" | tee "$tables/table_$r$x.md"
  done
}
# precache_baselines TASK RUNS_DIR [SEED_FILE]: teacher and released on the 160 held-out
# units into runs/outcome_cache, one pinned process (SEED_FILE: an earlier paired.json of
# this host whose outcomes seed the cache)
precache_baselines() {
  run python $P/heldout.py --task "$1" --recipe --train-seeds --runs "$2" \
    --out "$2/precache" --workers 1 --cache runs/outcome_cache ${3:+--seed-cache-from "$3"}
}
# heldout_disagreement TASK RUNS_DIR TABLE_DIR RECIPE...: the recipes' selected
# checkpoints (training seeds 0 1 2) on benchmarks/opd_disagreement.py, 10 held-out scenes,
# each yardstick of NOISES (default both): shared noise, then independent with K = 4 and
# the teacher as its own student; disagreement_{shared,independent}TAG.{md,json} in TABLE_DIR
heldout_disagreement() {
  local task=$1 runs=$2 tables=$3 a="" r s noise x; shift 3
  for r in "$@"; do for s in 0 1 2; do
    a="$a ${r}_s$s=$runs/${r}_s$s/selected/adapters.safetensors"
  done; done
  for noise in ${NOISES:-shared independent}; do
    x=$([ $noise = independent ] && echo "--teacher-row --draws 4" || echo "--teacher-noise shared")
    # shellcheck disable=SC2086  # $x and $a are word lists
    run python benchmarks/opd_disagreement.py --task "$task" --seeds 10 $x --adapters $a \
      --json "$tables/disagreement_$noise${TAG:-}.json" | tee "$tables/disagreement_$noise${TAG:-}.md"
  done
}
