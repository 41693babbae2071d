r"""Probe: does an update cost more when its replay batch is closed over (a constant in the HLO) than when
it is passed as an argument?

  python experiments/probes/closure_vs_arg.py [--batch=32] [--order=closure,arg,closure,arg]

Why: until session 31 benchmark.py's update part jitted `lambda s: update(s, batches, keys)`, so the batch
(97.5 MB of uint8 frames at B = 256) was a literal in the program, not data as in training, and its lone
update timed 1.37x slower on an H200 than the updates inside a training run (BUILD_NOTES.md "GPU, session
31"). This compiles the 1-seed vmapped update each way, in the given order, and prints lowering and compile
time, the median of 3 calls and the StableHLO size; nothing here is used by the library.
"""
import os
import sys
import time

from absl import app
from absl import flags
import jax
import jax.numpy as jnp

from ccem_jax import agent as agent_lib
from ccem_jax import networks
from ccem_jax.config import Config

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import median_seconds, update_batch  # pylint: disable=wrong-import-position

_BATCH = flags.DEFINE_integer('batch', 32, 'Replay batch size B of the update.')
_ORDER = flags.DEFINE_list('order', ['closure', 'arg', 'closure', 'arg'], 'Ways to time, in order.')

_OBS_SHAPE, _ACTION_DIM = (84, 84, 9), 6


def main(_):
  for way in _ORDER.value:
    if way not in ('closure', 'arg'):
      raise app.UsageError(f'invalid order entry {way!r}: allowed closure, arg')
  config = Config(batch_size=_BATCH.value)
  nets = networks.make_networks(config, _OBS_SHAPE, _ACTION_DIM)
  agent = agent_lib.make_agent(config, nets)
  key = jax.random.PRNGKey(0)
  batch = update_batch(config, _OBS_SHAPE, _ACTION_DIM, key)
  states = jax.jit(lambda k: jax.lax.map(agent.init, k))(jax.random.split(key, 1))
  batches = jax.tree.map(lambda x: jnp.broadcast_to(x, (1,) + x.shape), batch)
  keys = jax.random.split(key, 1)
  update = jax.jit(jax.vmap(agent.update))
  print(f'# {jax.devices()[0].device_kind}, jax {jax.__version__}, pixels, B={_BATCH.value}, 1 seed')
  for way in _ORDER.value:
    if way == 'closure':
      fn, args = jax.jit(lambda s: update(s, batches, keys)), (states,)
    else:
      fn, args = update, (states, batches, keys)
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    seconds = median_seconds(compiled, *args, repeats=3)
    print(f'{way}: lower {t1 - t0:.1f} s, compile {t2 - t1:.1f} s, median update {1e3 * seconds:.0f} ms, '
          f'StableHLO {len(lowered.as_text()) / 1e6:.1f} MB', flush=True)


if __name__ == '__main__':
  app.run(main)
