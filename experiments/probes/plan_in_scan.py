r"""Probe: one plan step at batch 1 and 5, with shared or seed-stacked params, and inside a 20-step scan.

  python experiments/probes/plan_in_scan.py

The paper's planner settings on 84x84 pixels (random weights, zero observations). Answers whether the
planner is slower inside the training loop than alone (it is not: BUILD_NOTES.md "GPU, session 3"). Each
row: median ms per plan step of 5 calls, then the device profile of one more call (experiments/
profile_ops.py). Nothing here is used by the library.
"""
import os
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import median_seconds, profile  # pylint: disable=wrong-import-position

from ccem_jax import networks, planner as planner_lib  # pylint: disable=wrong-import-position
from ccem_jax.config import Config  # pylint: disable=wrong-import-position

_SCAN_STEPS = 20


def main(argv):
  del argv
  config = Config(task='cartpole-swingup', obs='pixels')
  nets = networks.make_networks(config, (84, 84, 9), 1)
  planner = planner_lib.make_planner(config, nets, train=True)
  step = jnp.int32(config.seed_steps + config.horizon_schedule_steps)  # full horizon
  plan_seeds = jax.vmap(planner.plan, in_axes=(0, 0, 0, 0, None))

  def in_scan(params, pstate, obs, keys, step):
    def body(carry, t):
      pstate, keys = carry
      keys = jax.vmap(jax.random.split)(keys)
      action, pstate = plan_seeds(params, pstate, obs, keys[:, 0], step + t)
      return (pstate, keys[:, 1]), action
    return jax.lax.scan(body, (pstate, keys), jnp.arange(_SCAN_STEPS))[1]

  for seeds in (1, 5):
    params = jax.vmap(nets.init)(jax.random.split(jax.random.PRNGKey(0), seeds))
    pstate = jax.vmap(lambda _: planner.init(step))(jnp.arange(seeds))
    obs = jnp.zeros((seeds, 84, 84, 9), jnp.uint8)
    keys = jax.random.split(jax.random.PRNGKey(1), seeds)
    shared = jax.tree.map(lambda x: x[0], params)
    cases = [('shared params', jax.vmap(planner.plan, in_axes=(None, 0, 0, 0, None)), shared, 1),
             ('seed-stacked params', plan_seeds, params, 1),
             (f'seed-stacked params, inside a {_SCAN_STEPS}-step scan', in_scan, params, _SCAN_STEPS)]
    for name, fn, p, steps in cases:
      args = (p, pstate, obs, keys, step)
      compiled = jax.jit(fn).lower(*args).compile()
      seconds = median_seconds(compiled, *args, repeats=5)
      print(f'{seeds} seed(s), {name}: {1e3 * seconds / steps:.2f} ms per plan step')
      print('\n'.join(profile(compiled, *args, top=6)), flush=True)


if __name__ == '__main__':
  app.run(main)
