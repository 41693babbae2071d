#!/bin/bash
# exploratory: which loss grows the latents from states (walker 20k); arm s = "<arm>:<seed>"
arm=${1%%:*}; s=${1##*:}; cd /work/main
case $arm in
  tdmpc_nc) A="--planner=tdmpc --nocontrastive";;
  ccem_nc) A="--nocontrastive";;
esac
W=scratch/lat_${arm}_s$s
python3 experiments/train.py --preset=cpu_state --task=walker-walk --env_steps=20000 $A --seed=$s --workdir=$W > $W.log 2>&1
echo "$arm $s rc=$? $(date -u)" >> scratch/lat_done.txt
