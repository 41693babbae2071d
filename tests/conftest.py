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
