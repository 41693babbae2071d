"""experiments/probes/planner_swap_eval.py: its evaluation is the training loop's, for any action selection."""
import json
import os
import sys

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments', 'probes'))
import planner_swap_eval  # pylint: disable=wrong-import-position

from ccem_jax import train  # pylint: disable=wrong-import-position
from ccem_jax.checkpoint import config_dict  # pylint: disable=wrong-import-position
from ccem_jax.config import Config  # pylint: disable=wrong-import-position

# tests/test_train.py's TINY from states: two 320-env-step periods of 2 evaluation episodes.
TINY_STATE = dict(task='cartpole-swingup', obs='state', episode_length=160, action_repeat=8, env_steps=640,
                  eval_every=320, eval_episodes=2, seed_steps=20, horizon=3, horizon_schedule_steps=40,
                  std_schedule_steps=40, num_samples=16, num_elites=4, iterations=2, batch_size=8,
                  mlp_dim=32, enc_dim=32, latent_dim=8, num_channels=4)


def test_config_round_trips_through_checkpoint_meta():
  config = Config(**TINY_STATE)
  saved = json.loads(json.dumps(config_dict(config)))  # as Checkpointer stores it beside the state
  assert planner_swap_eval.config_from_meta(saved) == config


def test_own_planner_repeats_the_last_eval_row_and_others_run(tmp_path):
  config = Config(**TINY_STATE)
  rows = train.train_and_evaluate(config, str(tmp_path))
  trainer, params, agent_step, key = planner_swap_eval.restore(str(tmp_path))
  assert agent_step * config.repeat == config.env_steps and trainer.config == config
  returns = {choice: np.asarray(planner_swap_eval.make_evaluate(trainer, choice, config.eval_episodes)(
      params, key, jnp.int32(agent_step))) for choice in ('own', 'tdmpc', 'rewards', 'policy')}
  np.testing.assert_allclose(returns['own'].mean(), rows[-1]['ret'], rtol=1e-5, atol=1e-4)
  for choice, ret in returns.items():
    assert ret.shape == (config.eval_episodes,) and np.all(np.isfinite(ret)), choice
  # A score other than the run's own selects other actions: not the same returns to the last digit.
  assert not np.array_equal(returns['policy'], returns['own'])
