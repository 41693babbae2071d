#!/bin/bash
# results/bench/ball_in_cup_states_temp_early_2026-12-24/README.md: run.sh <seed> (CCEM, elite temperature
# 0.0833), run.sh check (CCEM seed 5 to 5000 env steps, the machine check); two run side by side on the 2-core CPU.
s=$1; cd /work/main; D=results/bench/ball_in_cup_states_temp_early_2026-12-24
if [ "$s" = check ]; then W=scratch/bte_check
  # The stored run's settings (20k env steps: the replay's size depends on them), stopped after its 5k row.
  python3 experiments/train.py --preset=cpu_state --task=ball_in_cup-catch --env_steps=20000 --seed=5 \
    --workdir=$W > $W.log 2>&1 & P=$!
  until grep -q '^5000,' $W/eval.csv 2>/dev/null || ! kill -0 $P 2>/dev/null; do sleep 5; done
  kill $P; cp $W/eval.csv $D/check_ccem_s5_5k_eval.csv
  echo "check done $(date -u)" >> scratch/bte_done.txt; exit; fi
W=scratch/bte_s$s
python3 experiments/train.py --preset=cpu_state --task=ball_in_cup-catch --env_steps=20000 \
  --set=temperature=0.0833 --seed=$s --workdir=$W > $W.log 2>&1
rc=$?
if [ "$(tail -1 $W/eval.csv | cut -d, -f1)" = 20000 ]; then
  cp $W/eval.csv $D/temp_s${s}_20k_eval.csv; cp $W/metrics.jsonl $D/temp_s${s}_20k_metrics.jsonl; fi
echo "temp seed $s rc=$rc $(date -u)" >> scratch/bte_done.txt
