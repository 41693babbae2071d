#!/bin/bash
# results/bench/cheetah_states_floor_2026-12-24/README.md: run.sh <seed>, CCEM with the planner's std floor
# raised to 0.08 (--set=min_std_end=0.08); a pair runs side by side on the 2-core CPU.
s=$1; cd /work/main; W=scratch/tmp_floor_s$s
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 --set=min_std_end=0.08 \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "floor seed $s rc=$? $(date -u)" >> scratch/tmp_done.txt
