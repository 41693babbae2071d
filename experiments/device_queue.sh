#!/bin/bash
# paper.py queue on the device tool's GPU for one command; nvidia-smi samples utilisation every 5 s.
# Run after the tool's wheel prefix: HARD=440 LIMIT=400 bash experiments/device_queue.sh (HARD: kill after, s;
# LIMIT: the queue's --time_limit_s; MIN_START: its --min_start_s, default 150: on a session's last call set it
# to a whole run's time, e.g. MIN_START=320, since a run cut short loses its checkpoint with the machine;
# WORKERS: processes sharing the GPU, default 1; with 2, MIN_START=320 keeps it to two runs, 8 files; on an
# H200 two ran at half speed each, 1.04x one's throughput: BUILD_NOTES "GPU, session 33").
# RUN: instead of the queue, `paper.py run $RUN --split_seeds --set=physics=host` (the queue's physics), e.g.
# RUN='--task=cartpole-swingup --variant=tdmpc --seed=1 --num_seeds=2' MIN_START=250: named 1-seed runs one
# after another, for a budget too short for the queue's next run (one worker only).
# Session 12 ran the same commands as scratch/gpu_q1.sh.
# Files land directly in $OUT (3 per run + q0.txt + the compilation cache <= 8 files for two runs). A background
# loop copies each run's eval.csv / metrics.jsonl every 10 s, so a kill by the tool still brings rows back.
# TASKS: the queue's --queue_tasks (comma-separated; default every task), e.g. TASKS=cartpole-swingup.
# VARIANTS: its --queue_variants (comma-separated; default every variant), e.g. VARIANTS=tdmpc.
# FIT=1: paper.py --fit_runs, for a last call: no further run starts with less time left than the longest
# whole run of this call took (session 50's last call started one it cut at 90k: BUILD_NOTES "GPU, session 50").
HARD=${HARD:-460}; LIMIT=${LIMIT:-420}; MIN_START=${MIN_START:-150}; WORKERS=${WORKERS:-1}; RUN=${RUN:-}
TASKS=${TASKS:-}; VARIANTS=${VARIANTS:-}; FIT=${FIT:-0}
if [ "$FIT" != 0 ] && [ "$FIT" != 1 ]; then echo "invalid FIT=$FIT: allowed 0 or 1" >&2; exit 2; fi
FIT_FLAG=$([ "$FIT" = 1 ] && echo --fit_runs || echo --nofit_runs)
if [ -n "$RUN" ] && [ "$WORKERS" != 1 ]; then echo "invalid WORKERS=$WORKERS with RUN: allowed 1" >&2; exit 2; fi
# Every compile's cache-key parts (backend version, flags, compile options...) and each miss, in q0.txt, so two
# machines' logs show which part kept a carried entry from being hit (BUILD_NOTES.md "GPU, session 56").
export JAX_DEBUG_LOG_MODULES=${JAX_DEBUG_LOG_MODULES-jax._src.cache_key,jax._src.compiler}
touch /tmp/queue_call_start  # runs finished before this call are not copied again (8 files per command)
nvidia-smi -L > $OUT/q0.txt 2>&1
# The compilation cache of an earlier machine with this card, if this one has none yet (carry .jax_cache).
source experiments/device_cache.sh; cache_load $OUT/q0.txt
# nvidia-smi's samples go to q0.txt at the end (one file fewer: 8 files per command).
nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used,power.draw --format=csv -l 5 > /tmp/smi.csv 2>&1 &
SMI=$!
( while sleep 10; do for d in /tmp/*__*__s*-*/; do [ -n "$(find $d -maxdepth 1 -name eval.csv \
    -newer /tmp/queue_call_start)" ] || continue; n=$(basename $d)
    for p in eval.csv metrics.jsonl; do [ -f $d/$p ] && cp $d/$p $OUT/${n}__$p.tmp && mv $OUT/${n}__$p.tmp $OUT/${n}__$p; done
  done; done ) &
CP=$!
date -u >> $OUT/q0.txt
# WORKERS=2: two processes share the GPU, each training every second queued run (paper.py --workers); their
# logs go to /tmp and are appended to q0.txt at the end (3 files per run: two runs + q0.txt + the cache = 8).
for ((w = 0; w < WORKERS; w++)); do
  if [ -n "$RUN" ]; then MODE="run $RUN --split_seeds --set=physics=host"
  else MODE="queue --workers=$WORKERS --worker=$w --queue_tasks=$TASKS --queue_variants=$VARIANTS"; fi
  ( timeout $HARD python3 experiments/paper.py $MODE --out=$OUT --update_ms=20 \
      --time_limit_s=$LIMIT --min_start_s=$MIN_START $FIT_FLAG > /tmp/queue_w$w.txt 2>&1
    echo "worker $w rc=$? at $(date -u)" >> /tmp/queue_w$w.txt ) &
  PIDS+=($!)
done
wait "${PIDS[@]}"
for ((w = 0; w < WORKERS; w++)); do echo "== worker $w" >> $OUT/q0.txt; cat /tmp/queue_w$w.txt >> $OUT/q0.txt; done
date -u >> $OUT/q0.txt
kill $SMI $CP
echo "== nvidia-smi every 5 s" >> $OUT/q0.txt; cat /tmp/smi.csv >> $OUT/q0.txt
cache_save $OUT/q0.txt  # for the next machine with this card
python3 -c 'import jax; print("jax", jax.__version__, jax.devices())' >> $OUT/q0.txt 2>&1
ls -la $OUT >> $OUT/q0.txt
# Last, so the tool's output tail shows it above nothing else: each run the time limit stopped. Its checkpoint
# lives on this machine only, so resume it with the same command in the next call, before the machine goes
# (session 61 started the next run instead and lost a cheetah run at 90k: BUILD_NOTES.md "GPU, session 61").
for ((w = 0; w < WORKERS; w++)); do grep -h "time limit: stopped" /tmp/queue_w$w.txt; done |
  sed 's/^/UNFINISHED (resume with the same command on this machine): /' | tee -a $OUT/q0.txt
