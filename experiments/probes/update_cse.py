r"""Probe: convolutions and FLOPs of one update as lowered (what `benchmark.py` counts) and as XLA:CPU
compiles it, for each `encoder_adam`.

  python experiments/probes/update_cse.py --batch=16

With per-loss Adams the encoder handles hold equal values, so the model's and the contrastive loss's
forward passes of o_0 are the same convolutions of the same inputs; the question is whether XLA's
common-subexpression pass merges them (it does: BUILD_NOTES.md, "Decisions", per-loss encoder Adam).
Nothing here is used by the library.
"""
import os
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import update_batch  # pylint: disable=wrong-import-position

from ccem_jax import agent as agent_lib, networks  # pylint: disable=wrong-import-position
from ccem_jax.config import ENCODER_ADAMS, Config  # pylint: disable=wrong-import-position

_BATCH = flags.DEFINE_integer('batch', 16, 'Update batch size.')


def _flops(cost) -> float:
  cost = cost[0] if isinstance(cost, (list, tuple)) else cost
  return float(cost['flops'])


def main(argv):
  del argv
  obs_shape, action_dim = (84, 84, 9), 6
  key = jax.random.PRNGKey(0)
  for adam in ENCODER_ADAMS:
    config = Config(batch_size=_BATCH.value, encoder_adam=adam)
    agent = agent_lib.make_agent(config, networks.make_networks(config, obs_shape, action_dim))
    batch = update_batch(config, obs_shape, action_dim, key)
    lowered = jax.jit(agent.update).lower(agent.init(key), batch, key)
    compiled = lowered.compile()
    print(f'encoder_adam={adam:8s} B={config.batch_size}: convolutions lowered '
          f'{lowered.as_text().count("stablehlo.convolution")}, compiled '
          f'{compiled.as_text().count(" convolution(")}; GFLOP lowered {_flops(lowered.cost_analysis()) / 1e9:.2f}, '
          f'compiled {_flops(compiled.cost_analysis()) / 1e9:.2f} ({jax.devices()[0].platform})', flush=True)


if __name__ == '__main__':
  app.run(main)
