#!/bin/bash
# fixed in advance (results/bench/cheetah_states_authors_2026-12-25/README.md): run.sh <arm> <seed>, arm ccem (the
# paper's Eq. 3) or authors (the authors' code's Eq. 3: L2 norm, decay on the update step); two runs side by side.
arm=$1; s=$2; cd /work/main; W=scratch/tmp_${arm}_s$s
extra=(); [ "$arm" = authors ] && extra=(--set=intrinsic_norm=l2 --set=intrinsic_decay_clock=update_step)
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 "${extra[@]}" \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "$arm seed $s rc=$? $(date -u)" >> scratch/tmp_done.txt
