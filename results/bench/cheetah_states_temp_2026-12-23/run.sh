#!/bin/bash
# exploratory (fixed in advance: results/bench/cheetah_states_temp_2026-12-23/README.md): temperature 0.0833
s=$1; cd /work/main; W=scratch/tmp_s$s
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 --set=temperature=0.0833 \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "seed $s rc=$? $(date -u)" >> scratch/tmp_done.txt
