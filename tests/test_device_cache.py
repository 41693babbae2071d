"""experiments/device_cache.sh's cache_save, run with a stand-in nvidia-smi on a tiny cache: it counts the
programs written since cache_load, keeps the programs hit or written most recently when the archive must shrink,
and leaves the machine's own cache whole."""
import os
import subprocess
import tarfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_cache_save_drops_least_recently_used(tmp_path):
  bin_dir, cache, out = tmp_path / 'bin', tmp_path / 'cache', tmp_path / 'out'
  for d in (bin_dir, cache, out):
    d.mkdir()
  smi = bin_dir / 'nvidia-smi'
  smi.write_text('#!/bin/bash\nif [[ "$*" == *driver* ]]; then echo "Test Card, 1.0"; else echo "Test Card"; fi\n')
  smi.chmod(0o755)
  rng = np.random.default_rng(0)
  names = [f'jit_f{i}-{i:064x}' for i in range(4)]  # f0 oldest ... f3 newest
  for i, name in enumerate(names):
    path = cache / f'{name}-cache'
    path.write_bytes(rng.bytes(40_000))  # incompressible: 4 programs gzip to about 160 kB
    os.utime(path, (1_000_000 + 100 * i, 1_000_000 + 100 * i))
  log = tmp_path / 'q0.txt'
  # f0, the oldest, was hit this call: it counts as used now and is kept; f1 and f2 are dropped.
  log.write_text("I1225 compiler.py:166] Persistent compilation cache hit for 'jit_f0' with key "
                 f"'{names[0]}'\n")
  script = ('source experiments/device_cache.sh; touch -d @1000250 /tmp/cache_load_mark; '
            f'cache_save {log}')
  env = dict(os.environ, PATH=f'{bin_dir}:{os.environ["PATH"]}', JAX_COMPILATION_CACHE_DIR=str(cache),
             OUT=str(out), CACHE_MAX_BYTES='100000')
  subprocess.run(['bash', '-c', script], cwd=REPO, env=env, check=True)
  text = log.read_text()
  assert '1 programs written since cache_load (misses)' in text  # only f3 is newer than the mark
  assert f'dropped the least recently used program {names[1]}-cache' in text
  assert f'dropped the least recently used program {names[2]}-cache' in text
  assert '2 programs brought back' in text
  with tarfile.open(out / 'jax_cache__Test_Card.tgz') as tar:
    kept = sorted(os.path.basename(m.name) for m in tar.getmembers() if m.isfile())
  assert kept == [f'{names[0]}-cache', f'{names[3]}-cache']
  assert len(list(cache.iterdir())) == 4  # the machine's cache keeps every program
