"""Imported first by the command-line tools, before JAX starts.

XLA:CPU's concurrency-optimized scheduler deadlocked multi-seed pixel chunks on a 2-core CPU; turning it off
fixed them (BUILD_NOTES.md, "Known problem"). The flag only affects the CPU backend.
"""
import os

if 'xla_cpu_enable_concurrency_optimized_scheduler' not in os.environ.get('XLA_FLAGS', ''):
  os.environ['XLA_FLAGS'] = (os.environ.get('XLA_FLAGS', '') +
                             ' --xla_cpu_enable_concurrency_optimized_scheduler=false').strip()
