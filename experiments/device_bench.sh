#!/bin/bash
# The GPU measurements for one device command, in this order (a short DEADLINE drops the last): first the
# default update and the update with the optimiser's groups raveled (--set=optimizer_layout=flat; session 42:
# 17.63 against 19.91 ms, command buffers off), both with their per-op profile and timeline (profile_ops.py) and
# command buffers off so that every kernel names its HLO op, on one card; then the updates of the
# Non-Contrastive and Non-CCEM ablations (unprofiled; session 62) and the default update alike, with and without
# deterministic GPU ops (session 63); then 5 seeds in one process (#5's "5
# seeds in one process": reacher-easy, MJX with physics=host as the queue runs, 2nd period of 5000 env steps;
# never measured with the queue's physics, cut at 205 s in session 42), the dm_control backend end to end with 5
# seeds (#4; cut by the deadline in sessions 40-42), the update with the space-to-depth stem
# (--set=encoder_stem=space_to_depth; session 41 measured it 1.18-1.20x slower in the update though faster on
# the encoder alone; profiled the same way), dm_control with 1 seed, bfloat16 convs with and without the stem,
# every lax.scan rolled vs unrolled (probes/scan_unroll.py), whether the MJX step's nested jits are inlined
# (probes/nested_jit_inlined.py), the first conv layer alone under four equal formulations
# (probes/first_conv.py; measured in session 42), the replay's flat vs two-level sampler
# (probes/per_cdf_precision.py) and last 1-seed training with the tree and the flat optimizer layout (session
# 43, an H200: 24.44 against 24.54 s for 1250 agent steps, no gain in training, so tree stays the default; rerun
# to check it on another card).
# Run after the tool's wheel prefix:
#   DEADLINE=540 bash experiments/device_bench.sh
# STEPS="train_host_5 train_dmc_5" runs only the named steps (in the order below), e.g. on a short budget.
# DEADLINE (s) bounds the whole script; a step starts only with 30 s left and is cut at its own cap or the
# deadline. Out: $OUT/bench.txt (log, printed tables and the profile) and one JSON of rows per benchmark step
# (8 files: bench.txt and the first 7 JSONs), and the compilation cache when fewer files leave room for it.
DEADLINE=${DEADLINE:-540}; STEPS=${STEPS:-}; START=$(date +%s)
LOG=$OUT/bench.txt
left() { echo $(( DEADLINE - ($(date +%s) - START) )); }
step() {  # step NAME CAP_S COMMAND...
  local name=$1 cap=$2 t; shift 2; t=$(left)
  if [ -n "$STEPS" ] && [[ " $STEPS " != *" $name "* ]]; then return; fi
  if [ "$t" -le 30 ]; then echo "== $name: not run, ${t} s of DEADLINE left" >> $LOG; return; fi
  [ "$cap" -lt "$t" ] && t=$cap
  echo "== $name (timeout $t s) $(date -u +%H:%M:%S)" >> $LOG
  timeout "$t" "$@" >> $LOG 2>&1; echo "== $name: rc=$? $(date -u +%H:%M:%S)" >> $LOG
}
nvidia-smi -L > $LOG 2>&1
source experiments/device_cache.sh; cache_load $LOG  # carry .jax_cache: programs compiled on an earlier machine
B="python3 experiments/benchmark.py"
P="python3 experiments/probes/scan_unroll.py"
NOCB="env XLA_FLAGS=--xla_gpu_enable_command_buffer="
step update_profile 120 $NOCB $B --parts=update --update_seeds=1 --repeats=5 --profile \
  --json_out=$OUT/update_profile.json
step update_flat 120 $NOCB $B --parts=update --update_seeds=1 --repeats=5 --profile \
  --set=optimizer_layout=flat --json_out=$OUT/update_flat.json
# The updates of the two ablations, timed alike (command buffers on, no profile): Non-Contrastive's (Eq. 9's
# inverse model through all H+1 encodings with gradient, no Eq. 11) and Non-CCEM's (no r^i, so no Eq. 9; with
# Eq. 11). From cheetah's period times on one H200 the first costs about 5 ms more, an estimate (BUILD_NOTES.md
# "GPU, session 62"). STEPS="update_non_contrastive update_non_ccem".
step update_non_contrastive 100 $B --parts=update --update_seeds=1 --repeats=10 --set=contrastive=False \
  --json_out=$OUT/update_non_contrastive.json
step update_non_ccem 100 $B --parts=update --update_seeds=1 --repeats=10 --set=planner=tdmpc \
  --json_out=$OUT/update_non_ccem.json
# The default update timed as the two above (command buffers on, unprofiled), then with XLA's deterministic GPU
# ops, which should make a seed's GPU run repeat bit for bit: one seed gave two curves on two H200s from the same
# compiled programs (BUILD_NOTES.md "GPU, session 63"). STEPS="update_default update_deterministic".
step update_default 100 $B --parts=update --update_seeds=1 --repeats=10 --json_out=$OUT/update_default.json
step update_deterministic 100 env XLA_FLAGS=--xla_gpu_deterministic_ops=true $B --parts=update --update_seeds=1 \
  --repeats=10 --json_out=$OUT/update_deterministic.json
T="$B --parts=train --train_backends=mjx --tasks=reacher-easy --train_env_steps=10000 --set=seed_steps=250 \
  --set=physics=host"
# 5 seeds: periods of 2000 env steps (500 agent steps; the later --train_env_steps overrides T's); 10000 did not finish in 400 s (session 44: compile and
# 1st period 264 s, the 2nd not ended 119 s later).
step train_host_5 450 $T --train_seeds=5 --train_env_steps=4000 --json_out=$OUT/train_host_5.json
step train_dmc_5 400 $B --parts=train --train_backends=dmc --train_env_steps=4000 --set=seed_steps=250 \
  --train_seeds=5 --json_out=$OUT/train_dmc_5.json
step update_s2d 120 $NOCB $B --parts=update --update_seeds=1 --repeats=5 --profile \
  --set=encoder_stem=space_to_depth --json_out=$OUT/update_s2d.json
step train_dmc_1 200 $B --parts=train --train_backends=dmc --train_env_steps=10000 --set=seed_steps=250 \
  --train_seeds=1 --json_out=$OUT/train_dmc_1.json
step update_bf16 100 $B --parts=update --update_seeds=1 --repeats=10 --set=encoder_dtype=bfloat16 \
  --json_out=$OUT/update_bf16.json
step update_s2d_bf16 100 $B --parts=update --update_seeds=1 --repeats=10 --set=encoder_stem=space_to_depth \
  --set=encoder_dtype=bfloat16 --json_out=$OUT/update_s2d_bf16.json
step scan_rolled 90 $P --unroll=false
step scan_unrolled 90 $P --unroll=true
step nested_jit 60 python3 experiments/probes/nested_jit_inlined.py
step first_conv 60 python3 experiments/probes/first_conv.py
step per_sampler 45 python3 experiments/probes/per_cdf_precision.py --episodes=100 --steps=250
step train_tree_1 240 $T --train_seeds=1 --json_out=$OUT/train_tree_1.json
step train_flat_1 240 $T --train_seeds=1 --set=optimizer_layout=flat --json_out=$OUT/train_flat_1.json
echo "== done $(date -u +%H:%M:%S), $(left) s of DEADLINE left" >> $LOG
# The cache back only while it keeps the call to 8 returned files (e.g. with STEPS naming a few).
if [ "$(ls $OUT | wc -l)" -le 7 ]; then cache_save $LOG; else echo "cache: not brought back (8 files)" >> $LOG; fi
