#!/bin/bash
# JAX's compilation cache across device machines of one card, sourced by device_queue.sh and device_bench.sh.
# cache_load: unpack a carried .jax_cache/<card>.tgz into an empty cache (carry .jax_cache; the files come from
# earlier calls' $OUT/jax_cache__<card>.tgz, stored here as .jax_cache/<card>.tgz). cache_save: bring the cache
# back as $OUT/jax_cache__<card>.tgz, its oldest programs dropped until it fits one returned file (16 MB). JAX
# keys each program by its HLO, jax/XLA versions, flags and device kind, so a stale or foreign entry is never
# used; the key also holds the cache's own path (XLA's autotune folder inside it), so the path must stay
# /tmp/jax_cache (BUILD_NOTES.md "GPU, session 49"). Each logs one line to the file named by its argument.
CARD=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1 | tr -c 'A-Za-z0-9\n' '_')
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
# Whether a carried entry is ever hit on a fresh machine: cache_load logs the card's driver and cache_save counts
# the programs written this call, each a miss (BUILD_NOTES.md "GPU, session 56"; device_queue.sh also logs every
# key's parts).
cache_load() {  # cache_load LOG
  mkdir -p $JAX_COMPILATION_CACHE_DIR; touch /tmp/cache_load_mark
  echo "cache: card, driver: $(nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | head -1)" >> $1
  if [ -f .jax_cache/$CARD.tgz ] && [ -z "$(ls -A $JAX_COMPILATION_CACHE_DIR)" ]; then
    tar xzf .jax_cache/$CARD.tgz -C $JAX_COMPILATION_CACHE_DIR && echo "cache: $(ls $JAX_COMPILATION_CACHE_DIR \
| wc -l) files from .jax_cache/$CARD.tgz" >> $1
  else echo "cache: none carried for $CARD, or this machine has one" >> $1; fi
}
cache_save() {  # cache_save LOG
  local size
  tar czf /tmp/jax_cache.tgz -C $JAX_COMPILATION_CACHE_DIR . && size=$(stat -c %s /tmp/jax_cache.tgz)
  echo "cache: $(ls $JAX_COMPILATION_CACHE_DIR | wc -l) files, $(du -sb $JAX_COMPILATION_CACHE_DIR | cut -f1) \
bytes, $size bytes compressed; $(find $JAX_COMPILATION_CACHE_DIR -maxdepth 1 -name '*-cache' \
-newer /tmp/cache_load_mark | wc -l) programs written since cache_load (misses)" >> $1
  # Over one returned file (16 MB): drop the oldest programs (by write time) until it fits.
  while [ "$size" -gt 16000000 ] && [ "$(ls $JAX_COMPILATION_CACHE_DIR/*-cache 2>/dev/null | wc -l)" -gt 1 ]; do
    rm "$(ls -tr $JAX_COMPILATION_CACHE_DIR/*-cache | head -1)"
    tar czf /tmp/jax_cache.tgz -C $JAX_COMPILATION_CACHE_DIR . && size=$(stat -c %s /tmp/jax_cache.tgz)
    echo "cache: dropped the oldest program, $size bytes compressed" >> $1
  done
  if [ "$size" -le 16000000 ]; then cp /tmp/jax_cache.tgz $OUT/jax_cache__$CARD.tgz; fi
}
