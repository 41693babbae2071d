r"""Probe: how exactly does prioritised replay draw each slice start at its P(i)? flat vs two-level CDF.

  python experiments/probes/per_cdf_precision.py --episodes=500 --steps=500

Why: the sampler inverts a float32 CDF with float32 uniforms, so an entry's drawn probability is resolved
only to the float32 spacing of that CDF. For E episodes x T starts with priorities log-normal (sd 2, as TD
errors spread) and alpha 0.6, this computes each entry's exact drawn probability under float32 (all 2^23
values `jax.random.uniform` returns, scaled and compared as the draw does) through one flat cumsum over all
E*T entries (the sampler before 2026-12-18) and through `replay.two_level_cdfs` (rows `--rows`), relative
to P(i) in float64; then the time per draw of 256 of each sampler inside a 100-draw scan (min of 3). Result: BUILD_NOTES.md ("Replay", "Sampler"). Nothing here is used by the library.
"""
import os
import sys
import time

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from ccem_jax.replay import inverse_cdf_draw, two_level_cdfs

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), 'tests'))
from test_replay import drawn_probability  # pylint: disable=wrong-import-position

_EPISODES = flags.DEFINE_integer('episodes', 500, 'E, episodes stored.')
_STEPS = flags.DEFINE_integer('steps', 500, 'T, slice starts per episode.')


def flat_draw(mass, key, batch):
  """The sampler before 2026-12-18: one cumsum over all entries and a binary search."""
  m = mass.reshape(-1)
  cdf = jnp.cumsum(m)
  last = m.shape[0] - 1 - jnp.argmax(m[::-1] > 0)
  u = jax.random.uniform(key, (batch,)) * cdf[-1]
  return jnp.minimum(jnp.searchsorted(cdf, u, side='right', method='scan_unrolled'), last)


def two_level_draw(mass, key, batch):
  episode, step = inverse_cdf_draw(*two_level_cdfs(mass), jax.random.uniform(key, (2, batch)))
  return episode * mass.shape[1] + step


def ms_per_draw(draw, mass, batch=256, draws=100):
  @jax.jit
  def loop(mass, key):
    return jax.lax.scan(lambda c, k: (c + draw(mass, k, batch).sum(), None), 0,
                        jax.random.split(key, draws))[0]
  loop(mass, jax.random.PRNGKey(0)).block_until_ready()
  times = []
  for i in range(3):
    start = time.perf_counter()
    loop(mass, jax.random.PRNGKey(i)).block_until_ready()
    times.append(time.perf_counter() - start)
  return min(times) / draws * 1e3


def main(argv):
  del argv
  E, T = _EPISODES.value, _STEPS.value
  priority = np.exp(np.random.default_rng(0).normal(0.0, 2.0, (E, T))).astype(np.float32)
  mass = priority ** np.float32(0.6)
  exact = mass.astype(np.float64) / mass.astype(np.float64).sum()
  flat = drawn_probability(np.asarray(jax.jit(jnp.cumsum)(jnp.asarray(mass.reshape(-1)))))
  rel = np.abs(flat / exact.reshape(-1) - 1)
  print(f'E={E} T={T} flat: max {rel.max():.3g}, 99th percentile {np.quantile(rel, 0.99):.3g}, '
        f'median {np.median(rel):.3g}')
  episode_cdf, step_cdf = map(np.asarray, jax.jit(two_level_cdfs)(jnp.asarray(mass)))
  p_episode = drawn_probability(episode_cdf)
  rows = sorted({0, 1, E // 2, E - 2, E - 1} & set(range(E)))
  worst = max(np.abs(p_episode[e] * drawn_probability(step_cdf[e]) / exact[e] - 1).max() for e in rows)
  print(f'E={E} T={T} two-level: max {worst:.3g} over rows {rows}')
  print(f'E={E} T={T} ms per draw of 256 ({jax.devices()[0].platform}): flat '
        f'{ms_per_draw(flat_draw, jnp.asarray(mass)):.3f}, two-level '
        f'{ms_per_draw(two_level_draw, jnp.asarray(mass)):.3f}')


if __name__ == '__main__':
  app.run(main)
