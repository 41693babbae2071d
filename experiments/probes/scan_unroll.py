r"""Probe: the paper-size update (B=256, H=5, pixels) and one plan step (batch 1 and 64) with every `lax.scan`
of the library rolled (as it ships) or fully unrolled (`unroll=True`).

  python experiments/probes/scan_unroll.py --unroll=false
  python experiments/probes/scan_unroll.py --unroll=true

Unrolling is done here by wrapping `jax.lax.scan` before the library is imported, so the library needs no
option for it. The question: on the GPU every iteration of a rolled scan is a while-loop iteration (its
trip-count test, and the residual stacking of the backward pass); does removing them shorten the
latency-bound plan step (6 CEM iterations x 5 horizon steps + 5 policy steps) and the update (5 rollout
steps, forward and backward)? On the CPU (B=32, a one-off comparison of saved outputs) unrolling changed 3 of 81
leaves of the new params, the update's metrics and one planned action, by at most 6e-8: not bit-for-bit
the same program.
Each row: median ms of --repeats calls after a warm-up call. Nothing here is used by the library.
"""
import os
import sys
import time

from absl import app
from absl import flags

_UNROLL = flags.DEFINE_bool('unroll', False, 'Unroll every lax.scan of the library.')
_BATCH = flags.DEFINE_integer('batch', 256, 'Update batch size.')
_PLAN_BATCHES = flags.DEFINE_list('plan_batches', ['1', '64'], 'Env batch sizes of the plan rows.')
_REPEATS = flags.DEFINE_integer('repeats', 10, 'Timed calls per row.')


def main(argv):
  del argv
  import jax
  if _UNROLL.value:
    rolled = jax.lax.scan

    def unrolled(*args, **kwargs):
      kwargs['unroll'] = True
      return rolled(*args, **kwargs)
    jax.lax.scan = unrolled  # the library calls lax.scan through the module at call time
  import ccem_jax  # pylint: disable=unused-import,import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  from profile_ops import median_seconds, update_batch  # pylint: disable=import-outside-toplevel
  from ccem_jax import agent as agent_lib, networks, planner as planner_lib  # pylint: disable=import-outside-toplevel
  from ccem_jax.config import Config  # pylint: disable=import-outside-toplevel

  config = Config(batch_size=_BATCH.value)
  obs_shape, action_dim = (84, 84, 9), 6
  nets = networks.make_networks(config, obs_shape, action_dim)
  agent = agent_lib.make_agent(config, nets)
  H, B = config.horizon, config.batch_size
  key = jax.random.PRNGKey(0)
  batch = update_batch(config, obs_shape, action_dim, key)
  state = agent.init(key)
  tag = 'unrolled' if _UNROLL.value else 'rolled'
  t0 = time.perf_counter()
  update = jax.jit(agent.update).lower(state, batch, key).compile()
  compile_s = time.perf_counter() - t0
  ms = 1e3 * median_seconds(update, state, batch, key, repeats=_REPEATS.value)
  print(f'{tag:8s} update B={B} H={H} {ms:9.3f} ms (compile {compile_s:.1f} s) {jax.devices()[0].device_kind}',
        flush=True)
  planner = planner_lib.make_planner(config, nets, train=True)
  step = jnp.int32(config.seed_steps + config.horizon_schedule_steps)  # full horizon
  plan = jax.jit(jax.vmap(planner.plan, in_axes=(None, 0, 0, 0, None)))
  for n in map(int, _PLAN_BATCHES.value):
    pstate = jax.vmap(lambda _: planner.init(step))(jnp.arange(n))
    obs = jnp.zeros((n,) + obs_shape, jnp.uint8)
    keys = jax.random.split(key, n)
    t0 = time.perf_counter()
    compiled = plan.lower(state.params, pstate, obs, keys, step).compile()
    compile_s = time.perf_counter() - t0
    ms = 1e3 * median_seconds(compiled, state.params, pstate, obs, keys, step, repeats=_REPEATS.value)
    print(f'{tag:8s} plan batch {n:<4d} {ms:9.3f} ms ({ms / n:.3f} ms/env; compile {compile_s:.1f} s)',
          flush=True)


if __name__ == '__main__':
  app.run(main)
