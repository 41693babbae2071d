#!/bin/bash
# fixed in advance (results/bench/cheetah_states_temp_confirm_2026-12-23/README.md): run.sh <arm> <seed>,
# arm ccem (the paper's temperature 0.5) or temp (0.0833); a pair runs side by side on the 2-core CPU.
arm=$1; s=$2; cd /work/main; W=scratch/tmp_${arm}_s$s
extra=(); [ "$arm" = temp ] && extra=(--set=temperature=0.0833)
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 "${extra[@]}" \
  --seed=$s --workdir=$W > $W.log 2>&1
echo "$arm seed $s rc=$? $(date -u)" >> scratch/tmp_done.txt
