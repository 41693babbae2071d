"""Test settings: JAX on CPU, MuJoCo's EGL renderer, and a persistent compilation cache.

Many tests (and the CLI subprocesses they start) compile the same tiny training programs; the on-disk cache
lets each be compiled once per test run (measured: a tiny training run 69 s cold, 21 s warm, 2 CPU cores).
"""
import os
import tempfile

os.environ.setdefault('JAX_PLATFORMS', 'cpu')
os.environ.setdefault('MUJOCO_GL', 'egl')
os.environ.setdefault('JAX_COMPILATION_CACHE_DIR', os.path.join(tempfile.gettempdir(), 'ccem_jax_jit_cache'))
os.environ.setdefault('JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS', '0')
os.environ.setdefault('JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES', '0')


# Tests sharing in-process compiled programs run in one pytest-xdist worker: each file is one group
# (its module fixtures run once), and the parity tests join test_envs.py, whose compiled resets and steps
# they reuse. The longest groups go first, so that the two workers finish close together. Without xdist
# the marks do nothing and only the order of files changes.
_GROUP_OF_FILE = {'test_env_parity': 'test_envs'}
_LONGEST_FIRST = ('test_train', 'test_envs', 'test_learning', 'test_paper', 'test_render')


def _group(item):
  return _GROUP_OF_FILE.get(item.path.stem, item.path.stem)


def _rank(item):
  group = _group(item)
  return _LONGEST_FIRST.index(group) if group in _LONGEST_FIRST else len(_LONGEST_FIRST)


def pytest_collection_modifyitems(items):
  import pytest
  items.sort(key=_rank)  # stable: each file keeps its own order
  for item in items:
    item.add_marker(pytest.mark.xdist_group(_group(item)))
