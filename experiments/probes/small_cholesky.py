r"""Probe: MJX's dense Cholesky factor + solve (jax.scipy.linalg, i.e. cusolver/cuBLAS on a GPU) against the
same factorisation written out in jnp for small static n, at the sizes of our tasks' mass matrices.

  python experiments/probes/small_cholesky.py [--sizes=2,6,9] [--batches=1,1024]

Why: on the H100 at batch 1, cusolver's potrf and cuBLAS's triangular solve on 2x2 matrices were 48% of the
MJX step's device time (BUILD_NOTES.md "GPU, session 3"): each is a separate library call. Written out, the
factorisation of an n x n matrix is n(n+1)/2 scalar updates that XLA fuses into a few kernels. This probe
measures both and their largest difference; nothing here is used by the library.
"""
import os
import sys

from absl import app
from absl import flags
import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import median_seconds  # pylint: disable=wrong-import-position

_SIZES = flags.DEFINE_list('sizes', ['2', '6', '9'], 'Matrix sizes (cartpole nv=2, cheetah 9, walker 9).')
_BATCHES = flags.DEFINE_list('batches', ['1', '1024'], 'Batch sizes.')
_REPEATS = 20  # calls, each of _STEPS solves inside a scan
_STEPS = 50


def library_solve(m, b):
  return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(m), b)


def written_out_solve(m, b):
  """Cholesky-Banachiewicz and two substitutions with Python loops over the static size n."""
  n = m.shape[-1]
  low = [[None] * n for _ in range(n)]
  for i in range(n):
    for j in range(i + 1):
      s = m[..., i, j] - sum(low[i][k] * low[j][k] for k in range(j))
      low[i][j] = jnp.sqrt(s) if i == j else s / low[j][j]
  y = []
  for i in range(n):
    y.append((b[..., i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i])
  x = [None] * n
  for i in reversed(range(n)):
    x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
  return jnp.stack(x, axis=-1)


def main(argv):
  del argv
  print(f'# {jax.devices()[0].device_kind}; ms per solve, inside a {_STEPS}-step scan (as in a physics loop)')
  for n in map(int, _SIZES.value):
    for batch in map(int, _BATCHES.value):
      key_a, key_b = jax.random.split(jax.random.PRNGKey(n))
      a = jax.random.normal(key_a, (batch, n, n))
      m = a @ jnp.swapaxes(a, -1, -2) + n * jnp.eye(n)
      b = jax.random.normal(key_b, (batch, n))
      for name, solve in (('library', library_solve), ('written out', written_out_solve)):
        def loop(m, b, solve=solve):
          return jax.lax.scan(lambda x, _: (solve(m, x), None), b, None, length=_STEPS)[0]
        seconds = median_seconds(jax.jit(loop).lower(m, b).compile(), m, b, repeats=_REPEATS)
        print(f'n={n} batch={batch:5d} {name:12s} {1e3 * seconds / _STEPS:8.4f} ms', flush=True)
      diff = jnp.max(jnp.abs(library_solve(m, b) - written_out_solve(m, b)))
      print(f'n={n} batch={batch:5d} max |library - written out| after one solve: {float(diff):.2e}')


if __name__ == '__main__':
  app.run(main)
