#!/bin/bash
# fixed in advance (README.md here): run.sh <seed>: Eq. 10's score without the ICM, the elite temperature scaled
# to it (0.5 / (H + 1)), cheetah-run from states, 100k env steps. Do not edit while a run executes it.
s=$1; cd /work/main; W=scratch/values_temp_s$s; D=results/bench/cheetah_states_values_temp_2026-12-25
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 --planner=values \
  --set=temperature=0.0833 --seed=$s --workdir=$W > $W.log 2>&1
rc=$?
[ $rc = 0 ] && cp $W/eval.csv $D/values_temp_s${s}_100k_eval.csv && cp $W/metrics.jsonl $D/values_temp_s${s}_100k_metrics.jsonl
echo "values_temp seed $s rc=$rc $(date -u)" >> scratch/values_temp_done.txt
