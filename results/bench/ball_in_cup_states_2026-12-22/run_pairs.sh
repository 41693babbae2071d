#!/bin/bash
# ball_in_cup-catch from states, ccem vs tdmpc, one seed of each at a time (two cores); resumable: run folders live in
# scratch/ (gitignored, kept between sessions on this machine), and a seed whose files are stored is skipped.
D=/work/main/results/bench/ball_in_cup_states_2026-12-22; W=/work/main/scratch
for s in "$@"; do
  for v in ccem tdmpc; do
    [ -f $D/${v}_s${s}_100k_eval.csv ] && continue
    R=; [ -d $W/bc_${v}_s$s ] && R=--resume
    ( /usr/bin/time -v python3 experiments/train.py --preset=cpu_state --task=ball_in_cup-catch --env_steps=100000 \
        --planner=$v --seed=$s --workdir=$W/bc_${v}_s$s $R >> $W/bc_${v}_s$s.log 2>&1 &&
      [ "$(tail -1 $W/bc_${v}_s$s/eval.csv | cut -d, -f1)" = 100000 ] &&
      cp $W/bc_${v}_s$s/eval.csv $D/${v}_s${s}_100k_eval.csv &&
      cp $W/bc_${v}_s$s/metrics.jsonl $D/${v}_s${s}_100k_metrics.jsonl ) &
  done
  wait
  echo "seed $s done $(date -u)"
done
