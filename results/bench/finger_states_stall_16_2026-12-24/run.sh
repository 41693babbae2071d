#!/usr/bin/env bash
# finger-spin stall test, 16 seeds an arm (README.md here): for each seed given, the tdmpc and values runs side by
# side on a 2-core CPU. `bash results/bench/finger_states_stall_16_2026-12-24/run.sh 10 11 12` from the repo root;
# a run whose workdir exists is resumed (--resume), one that reached 50k is skipped.
cd "$(dirname "$0")/../../.." || exit 1
dst=results/bench/finger_states_stall_16_2026-12-24
run() {  # run PLANNER SEED
  local p=$1 s=$2 d=scratch/fst16_$1_s$2 extra=""
  [ -f $dst/${p}_s${s}_50k_eval.csv ] && return 0
  [ -d "$d" ] && extra="--resume"
  echo "start $p s$s $(date -u)" >> scratch/fst16_done.log
  python3 experiments/train.py --preset=cpu_state --task=finger-spin --env_steps=50000 \
    --planner=$p --seed=$s --workdir=$d $extra > scratch/fst16_${p}_s${s}.log 2>&1
  local rc=$?
  echo "rc=$rc $p s$s $(date -u)" >> scratch/fst16_done.log
  if [ $rc = 0 ] && [ "$(tail -1 $d/eval.csv | cut -d, -f1)" = 50000 ]; then
    cp $d/eval.csv $dst/${p}_s${s}_50k_eval.csv; cp $d/metrics.jsonl $dst/${p}_s${s}_50k_metrics.jsonl
    cp $d/versions.jsonl $dst/${p}_s${s}_versions.jsonl
  fi
}
mkdir -p scratch
for s in "$@"; do
  run tdmpc $s & run values $s & wait
done
