#!/usr/bin/env bash
# finger-spin stall test, the elite temperature scaled to Eq. 10's score (README.md here): for each pair of seeds
# given, two `values_temp` runs side by side on a 2-core CPU.
# `bash results/bench/finger_states_stall_temp_2026-12-25/run.sh 5 6 7 8` from the repo root runs seeds 5 and 6
# together, then 7 and 8; a run whose workdir exists is resumed (--resume), one that reached 50k is skipped.
cd "$(dirname "$0")/../../.." || exit 1
dst=results/bench/finger_states_stall_temp_2026-12-25
run() {  # run SEED
  local s=$1 d=scratch/fstt_s$1 extra=""
  [ -f $dst/values_temp_s${s}_50k_eval.csv ] && return 0
  [ -d "$d" ] && extra="--resume"
  echo "start values_temp s$s $(date -u)" >> scratch/fstt_done.log
  python3 experiments/train.py --preset=cpu_state --task=finger-spin --env_steps=50000 \
    --planner=values --set=temperature=0.0833 --seed=$s --workdir=$d $extra > scratch/fstt_s${s}.log 2>&1
  local rc=$?
  echo "rc=$rc values_temp s$s $(date -u)" >> scratch/fstt_done.log
  if [ $rc = 0 ] && [ "$(tail -1 $d/eval.csv | cut -d, -f1)" = 50000 ]; then
    cp $d/eval.csv $dst/values_temp_s${s}_50k_eval.csv; cp $d/metrics.jsonl $dst/values_temp_s${s}_50k_metrics.jsonl
    cp $d/versions.jsonl $dst/values_temp_s${s}_versions.jsonl
  fi
}
mkdir -p scratch
while [ $# -gt 0 ]; do
  if [ $# -ge 2 ]; then run $1 & run $2 & wait; shift 2; else run $1; shift; fi
done
