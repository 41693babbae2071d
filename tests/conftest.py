"""Test settings: JAX on CPU, MuJoCo's EGL renderer, float32 everywhere."""
import os

os.environ.setdefault('JAX_PLATFORMS', 'cpu')
os.environ.setdefault('MUJOCO_GL', 'egl')
