#!/bin/bash
# reacher-easy from states, ccem vs tdmpc, one seed of each at a time (two cores).
D=/work/main/results/bench/reacher_states_2026-12-20; mkdir -p $D
for s in "$@"; do
  for v in ccem tdmpc; do
    ( /usr/bin/time -v python3 experiments/train.py --preset=cpu_state --task=reacher-easy --env_steps=100000 \
        --planner=$v --seed=$s --workdir=/tmp/r_${v}_s$s > /tmp/r_${v}_s$s.log 2>&1
      cp /tmp/r_${v}_s$s/eval.csv $D/${v}_s${s}_100k_eval.csv
      cp /tmp/r_${v}_s$s/metrics.jsonl $D/${v}_s${s}_100k_metrics.jsonl ) &
  done
  wait
  echo "seed $s done $(date -u)"
done
