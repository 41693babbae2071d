#!/bin/bash
# exploratory: cheetah-run from states, CCEM without Eq. 9 (inverse_coef=0), 100k env steps, seed $1
s=$1; cd /work/main; W=scratch/cni_s$s
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 --set=inverse_coef=0 \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "seed $s rc=$? $(date -u)" >> scratch/cni_done.txt
