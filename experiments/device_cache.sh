#!/bin/bash
# JAX's compilation cache across device machines of one card, sourced by device_queue.sh and device_bench.sh.
# cache_load: unpack a carried .jax_cache/<card>.tgz into an empty cache (carry .jax_cache; the files come from
# earlier calls' $OUT/jax_cache__<card>.tgz, stored here as .jax_cache/<card>.tgz). cache_save: bring the cache
# back as $OUT/jax_cache__<card>.tgz, its least recently used programs dropped until it fits one returned file
# (16 MB). JAX keys each program by its HLO, jax/XLA versions, flags and device kind, so a stale or foreign entry
# is never used (and one machine of a card may key a program differently from another: BUILD_NOTES.md "GPU,
# session 57"); the key also holds the cache's own path (XLA's autotune folder inside it), so the path must stay
# /tmp/jax_cache (BUILD_NOTES.md "GPU, session 49"). Each logs its lines to the file named by its argument.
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
  local size out=/tmp/jax_cache_out max=${CACHE_MAX_BYTES:-16000000}
  echo "cache: $(ls $JAX_COMPILATION_CACHE_DIR | wc -l) files, $(du -sb $JAX_COMPILATION_CACHE_DIR | cut -f1) \
bytes; $(find $JAX_COMPILATION_CACHE_DIR -maxdepth 1 -name '*-cache' -newer /tmp/cache_load_mark | wc -l) \
programs written since cache_load (misses)" >> $1
  # A program hit this call (LOG's "cache hit ... with key" lines) counts as used now, so the trim below keeps
  # the most recently written or hit: an old carried entry that still hits is kept (BUILD_NOTES.md "GPU,
  # session 57"). Its file's mtime says so on the next machine too.
  grep -oE "Persistent compilation cache hit for '[^']*' with key '[^']+'" $1 | sed -E "s/.*key '([^']+)'$/\1/" |
    sort -u | while read -r key; do
      [ -f "$JAX_COMPILATION_CACHE_DIR/$key-cache" ] && touch "$JAX_COMPILATION_CACHE_DIR/$key-cache"; done
  # Trimmed in a copy, so later calls on this machine keep every program.
  rm -rf $out; cp -a $JAX_COMPILATION_CACHE_DIR $out
  tar czf /tmp/jax_cache.tgz -C $out . && size=$(stat -c %s /tmp/jax_cache.tgz)
  # Over one returned file (16 MB, or CACHE_MAX_BYTES): drop the least recently used programs until it fits.
  while [ "$size" -gt "$max" ] && [ "$(ls $out/*-cache 2>/dev/null | wc -l)" -gt 1 ]; do
    local lru; lru=$(ls -tr $out/*-cache | head -1); rm "$lru"
    tar czf /tmp/jax_cache.tgz -C $out . && size=$(stat -c %s /tmp/jax_cache.tgz)
    echo "cache: dropped the least recently used program $(basename "$lru"), $size bytes compressed" >> $1
  done
  echo "cache: $(ls $out/*-cache 2>/dev/null | wc -l) programs brought back, $size bytes compressed" >> $1
  if [ "$size" -le "$max" ]; then cp /tmp/jax_cache.tgz $OUT/jax_cache__$CARD.tgz; fi
  rm -rf $out
}
