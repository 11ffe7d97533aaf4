#!/bin/bash
# PROTOCOL.md. Usage: run.sh configs | train | ppo | screening | heldout (then analyse.py)
#   | pull_train | pull_heldout (Part D) | pull_released (Part E)
#   | act_train | act_heldout (Part F) | g_train (Parts G, H) | g_heldout | h_heldout
#   | compare_act (Part I).
# Outputs under runs/screen_free/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
source experiments/opd_lib.sh
D=experiments/PushCube-v1/screen_free
O=runs/screen_free; mkdir -p "$O"
PY="env OMP_NUM_THREADS=1 .venv/bin/python"
case "$1" in
configs) for s in 3 4 5; do
           .venv/bin/wamopd opd --task PushCube-v1 --recipe long_iter --seed $s --no-screen \
             --out x --print-config > $D/long_iter_s$s.json
         done
         for s in 0 1 2; do
           .venv/bin/wamopd opd --task PullCube-v1 --recipe long_iter --seed $s --no-screen \
             --out x --print-config > $D/pullcube_long_iter_s$s.json
         done ;;
train) CORE=0 SEEDS="3 5" train_seeds $D $O long_iter &
       CORE=1 SEEDS=4 train_seeds $D $O long_iter &
       wait ;;
ppo) start=$(date +%s)  # Part C, pinned to CORE (default 1)
     run wamopd compare --task PushCube-v1 --seeds 80 --banks 0 1 --cache runs/outcome_cache \
       --methods ppo_scratch --ppo-budgets 10000 20000 30000 --seed 0 --out $O/ppo_s0 \
       > $O/ppo_s0.log 2>&1
     echo "ppo_s0 $(( $(date +%s) - start )) s (core $CORE)" >> $O/driver.log ;;
screening) $PY $D/scales.py --split screening --scales 0.4 --released-scales 0.8 0.6 0.4 \
             --students long_iter_s0=runs/temperature/long_iter_s0 \
               long_iter_s1=runs/temperature/long_iter_s1 long_iter_s2=runs/temperature/long_iter_s2 \
             --out $O/screening
           $PY $D/choose.py $O/screening/paired.json \
             --earlier experiments/PushCube-v1/student_temperature/choice.json \
             --out $D/choice.json ;;
heldout) S=$($PY -c "import json; print(json.load(open('$D/choice.json'))['s_dep'])")
         $PY $D/scales.py --split heldout --scales "$S" 1 --released-scales "$S" \
           --students long_iter_s3=$O/long_iter_s3 long_iter_s4=$O/long_iter_s4 \
                      long_iter_s5=$O/long_iter_s5 \
           --out $O/heldout --cache runs/outcome_cache ;;
pull_train) CORE=0 SEEDS="0 2" train_seeds $D $O pullcube_long_iter &
            CORE=1 SEEDS=1 train_seeds $D $O pullcube_long_iter &
            wait ;;
pull_heldout) S=$($PY -c "import json; print(json.load(open('$D/choice.json'))['s_dep'])")
              $PY -m torchrl_wamopd.cli eval --task PullCube-v1 --seeds 80 --banks 0 1 \
                --adapters long_iter_s0=$O/pullcube_long_iter_s0/selected/adapters.safetensors \
                           long_iter_s1=$O/pullcube_long_iter_s1/selected/adapters.safetensors \
                           long_iter_s2=$O/pullcube_long_iter_s2/selected/adapters.safetensors \
                --noise-scales 1 "$S" --workers 2 --cache runs/outcome_cache \
                --out $O/pull_heldout > $O/pull_heldout.log 2>&1 ;;
pull_released) $PY $D/scales.py --task PullCube-v1 --split screening --scales 1 \
                 --released-scales 1 0.8 0.6 0.4 --out $O/pull_released_screening ;;
act_train) CORE=0 SEEDS="3 5" train_seeds $D $O long_iter_act &
           CORE=1 SEEDS=4 train_seeds $D $O long_iter_act &
           wait ;;
act_heldout) $PY $D/scales.py --split heldout --scales 0.4 \
               --students long_iter_act_s3=$O/long_iter_act_s3 long_iter_act_s4=$O/long_iter_act_s4 \
                          long_iter_act_s5=$O/long_iter_act_s5 \
               --out $O/heldout_act --cache runs/outcome_cache
             $PY $D/analyse.py --part f $O/heldout_act/paired.json --runs $O \
               --host $O/heldout/paired.json --twins $O/heldout/paired.json ;;
g_train) CORE=0 SEEDS="6 8" train_seeds $D $O long_iter_act &
         CORE=1 SEEDS="7" train_seeds $D $O long_iter_act &&
           CORE=1 SEEDS="0 1 2" train_seeds $D $O pullcube_long_iter_act &
         wait ;;
g_heldout) $PY $D/scales.py --split heldout --scales 0.4 \
             --students long_iter_act_s6=$O/long_iter_act_s6 long_iter_act_s7=$O/long_iter_act_s7 \
                        long_iter_act_s8=$O/long_iter_act_s8 \
             --out $O/heldout_act_g --cache runs/outcome_cache ;;
h_heldout) $PY $D/scales.py --task PullCube-v1 --split heldout --scales 0.4 \
             --students long_iter_act_s0=$O/pullcube_long_iter_act_s0 \
                        long_iter_act_s1=$O/pullcube_long_iter_act_s1 \
                        long_iter_act_s2=$O/pullcube_long_iter_act_s2 \
             --out $O/pull_heldout_act --cache runs/outcome_cache ;;
compare_act) run wamopd compare --task PushCube-v1 --seeds 80 --banks 0 1 --cache runs/outcome_cache \
               --methods opd_iterative --opd-recipe long_iter_act --no-opd-screen \
               --wam-budgets 7680 --seed 6 --out $O/compare_act_s6 > $O/compare_act_s6.log 2>&1 ;;
esac
