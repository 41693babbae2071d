#!/bin/bash
# fixed in advance (results/bench/cheetah_states_parts_2026-12-25/README.md): run.sh <arm> <seed>, arm values
# (Eq. 10's score, no ICM bonus) or tdmpc_int (TD-MPC's score, Q on r_e + r_i); a pair runs side by side.
arm=$1; s=$2; cd /work/main; W=scratch/parts_${arm}_s$s; D=results/bench/cheetah_states_parts_2026-12-25
case $arm in values) extra=(--planner=values);; tdmpc_int) extra=(--planner=tdmpc --intrinsic);;
  tdmpc) extra=(--planner=tdmpc);;  # added in session 64 (README)
  *) echo "invalid arm $arm: allowed values, tdmpc_int, tdmpc" >&2; exit 2;; esac
python3 experiments/train.py --preset=cpu_state --task=cheetah-run --env_steps=100000 "${extra[@]}" \
  --seed=$s --workdir=$W > $W.log 2>&1
rc=$?
[ $rc = 0 ] && cp $W/eval.csv $D/${arm}_s${s}_100k_eval.csv && cp $W/metrics.jsonl $D/${arm}_s${s}_100k_metrics.jsonl
echo "$arm seed $s rc=$rc $(date -u)" >> scratch/parts_done.txt
