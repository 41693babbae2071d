"""ccem_jax: TD-MPC with the Curiosity Cross-Entropy Method and temporal contrastive learning, in JAX.

Importing the package turns off XLA:CPU's concurrency-optimized scheduler (unless XLA_FLAGS already names
it): with it, multi-seed pixel training deadlocked on a 2-core CPU (BUILD_NOTES.md, "Known problems"). The flag
touches only the CPU backend and takes effect when JAX starts its backends, so import ccem_jax before the
first JAX computation of a CPU process.
"""
import os as _os

_FLAG = 'xla_cpu_enable_concurrency_optimized_scheduler'
if _FLAG not in _os.environ.get('XLA_FLAGS', ''):
  _os.environ['XLA_FLAGS'] = (_os.environ.get('XLA_FLAGS', '') + f' --{_FLAG}=false').strip()
