"""Test settings: JAX on CPU, MuJoCo's EGL renderer, and a persistent compilation cache.

Many tests (and the CLI subprocesses they start) compile the same tiny training programs; the on-disk cache
lets each be compiled once per test run (measured: a tiny training run 69 s cold, 21 s warm, 2 CPU cores).
"""
import os
import tempfile

import pytest

os.environ.setdefault('JAX_PLATFORMS', 'cpu')
os.environ.setdefault('MUJOCO_GL', 'egl')
os.environ.setdefault('JAX_COMPILATION_CACHE_DIR', os.path.join(tempfile.gettempdir(), 'ccem_jax_jit_cache'))
os.environ.setdefault('JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS', '0')
os.environ.setdefault('JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES', '0')


# pytest-xdist groups (the README runs the suite on two workers, `--dist loadgroup`): a test runs in the
# group its own `xdist_group` mark names, else in its file's, so that the tests sharing a module fixture or
# in-process compiled programs run in one worker; the parity tests join test_envs.py, whose compiled resets
# and steps they reuse. The longest groups go first, so that the workers finish close together. Without
# xdist the marks do nothing and only the order of the files changes.
_GROUP_OF_FILE = {'test_env_parity': 'test_envs'}
_LONGEST_FIRST = ('test_envs', 'test_train', 'test_agent', 'pixel_smoke', 'test_learning', 'test_render',
                  'test_planner')  # measured: 788, 685, 416, 336, 185, 122, 81 s (BUILD_NOTES, session 17)


def _group(item):
  mark = item.get_closest_marker('xdist_group')
  if mark is not None:
    return mark.args[0]
  return _GROUP_OF_FILE.get(item.path.stem, item.path.stem)


def _rank(item):
  group = _group(item)
  return _LONGEST_FIRST.index(group) if group in _LONGEST_FIRST else len(_LONGEST_FIRST)


def pytest_configure(config):
  # Registered here too, for runs without pytest-xdist (`-p no:xdist`), where the marks only do nothing.
  config.addinivalue_line('markers', 'xdist_group(name): run in the pytest-xdist worker of group `name`')


def pytest_collection_modifyitems(items):
  items.sort(key=_rank)  # stable: the tests of a group keep their order
  for item in items:
    if item.get_closest_marker('xdist_group') is None:
      item.add_marker(pytest.mark.xdist_group(_group(item)))
