#!/bin/bash
# fixed in advance (results/bench/reacher_states_temp_2026-12-25/README.md): run.sh <arm> <seed>, arm ccem (the
# paper's elite temperature 0.5) or temp (0.5 / (H + 1) = 0.0833); each seed's two arms run side by side.
arm=$1; s=$2; cd /work/main; W=scratch/rtemp_${arm}_s$s
extra=(); [ "$arm" = temp ] && extra=(--set=temperature=0.0833)
python3 experiments/train.py --preset=cpu_state --task=reacher-easy --env_steps=100000 "${extra[@]}" \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "$arm seed $s rc=$? $(date -u)" >> scratch/rtemp_done.txt
