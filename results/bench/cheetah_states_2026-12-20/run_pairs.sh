#!/bin/bash
# cheetah-run from states, ccem vs tdmpc, one seed of each at a time (two cores).
D=/work/main/results/bench/cheetah_states_2026-12-20; mkdir -p $D
for s in "$@"; do
  for v in ccem tdmpc; do
    ( /usr/bin/time -v python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 \
        --planner=$v --seed=$s --workdir=/tmp/c_${v}_s$s > /tmp/c_${v}_s$s.log 2>&1
      cp /tmp/c_${v}_s$s/eval.csv $D/${v}_s${s}_100k_eval.csv
      cp /tmp/c_${v}_s$s/metrics.jsonl $D/${v}_s${s}_100k_metrics.jsonl ) &
  done
  wait
  echo "seed $s done $(date -u)"
done
