"""Learning, not only running: cartpole-swingup from states, 10k env steps on CPU, against a random policy.

Margin: a uniform random policy (actions held for the task's 8-step action repeat) scores about 125 with a
per-episode std of about 66 on this task (measured over 20 episodes; the test measures it again). We require
the agent's 5-episode evaluation mean to exceed the random mean by 250, i.e. by about 4 per-episode stds and
8 stds of a 5-episode mean: a random or broken agent cannot pass by luck. With this config the agent reached
561, 433, 523 and 447 (seeds 0 (the test's) to 3) at 10k env steps against the test's random mean of 111
(CPU, 2026-12-18, the two-level replay sampler; with the flat sampler before it, same code otherwise: 710,
538, 533, 442; the samplers draw the same distribution, other slices), so the margin also leaves room for
seed-to-seed spread. The config is the CLI's `--preset=cpu_state` (ccem_jax/config.py) cut to 10k env
steps. Its mlp_dim is 128, not the paper's 512 (or 256 as before): the planner's Q heads and the update's
MLPs then cost 38 and 37 ms per call here instead of 71 and 81 ms (`benchmark.py --obs=state`, whose plan
row plans 6 actions), which cut the test's run from about 220 s to 114-184 s on a 2-core CPU.
"""
import jax
import jax.numpy as jnp

from ccem_jax import envs, train
from ccem_jax.config import PRESETS, Config

# The CLI's `--preset=cpu_state` cut to 10k env steps: 500 seed steps (4000 env steps) of random actions,
# then 750 agent steps of planning and learning.
LEARN = dict(PRESETS['cpu_state'], task='cartpole-swingup', env_steps=10_000, eval_every=10_000)
MARGIN = 250.0


def random_policy_return(task: str, episodes: int = 20) -> float:
  env = envs.make_env(task, obs='state')
  steps = env.episode_length // env.action_repeat

  @jax.jit
  def run(key):
    key_reset, key_act = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))

    def step(carry, key_t):
      states, ret = carry
      actions = jax.random.uniform(key_t, (episodes, env.action_dim), minval=-1.0, maxval=1.0)
      states = jax.vmap(env.step)(states, actions)
      return (states, ret + states.reward), None
    (_, ret), _ = jax.lax.scan(step, (states, jnp.zeros(episodes)), jax.random.split(key_act, steps))
    return ret
  return float(jnp.mean(run(jax.random.PRNGKey(123))))


def test_cartpole_swingup_from_states_beats_random_policy(tmp_path):
  random_return = random_policy_return('cartpole-swingup')
  rows = train.train_and_evaluate(Config(**LEARN), str(tmp_path))
  trained = rows[-1]['ret']
  assert trained > random_return + MARGIN, (trained, random_return)
