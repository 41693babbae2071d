r"""Probe: do whole episodes on MJX give dm_control's returns? (distributions, not trajectories)

  python experiments/probes/episode_returns_parity.py [--tasks=...] [--episodes=32]

Why: tests/test_env_parity.py checks rewards at random states, reset distributions and 20-24 control steps
of physics; nothing compared whole episodes (1000 env steps), where MJX's float32 physics drifts from
dm_control's float64 and contacts can take another branch. Trajectories are chaotic, so per-episode returns
are not comparable; their distributions are. For each task, `--episodes` episodes per backend from states
(no rendering), under two open-loop policies drawn from the same keys on both backends:
  uniform: a ~ U[-1, 1] each agent step (the random policy of tests/test_learning.py);
  held:    a = +-1 per dimension, the sign redrawn every 5 agent steps (larger, slower motions: more swing-ups
           and contacts than uniform noise).
Printed: mean +- std of the return per backend and the Welch z of the difference of means; |z| > 3 would
point at a dynamics or reward difference that the short tests miss. MJX backend with `physics='mjx'` (the
CLI default; `physics='host'` is dm_control's step bit for bit, tested). Result: BUILD_NOTES.md
("Environments"). Nothing here is used by the library.
"""
import time

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
import jax
import jax.numpy as jnp
import numpy as np

from ccem_jax import envs
from ccem_jax.config import TASKS

_TASKS = flags.DEFINE_list('tasks', list(TASKS), 'Tasks.')
_EPISODES = flags.DEFINE_integer('episodes', 32, 'Episodes per task, policy and backend.')
_HOLD = 5  # agent steps a sign of the `held` policy is kept


def actions(policy: str, key, steps: int, episodes: int, action_dim: int) -> np.ndarray:
  """(episodes, steps, action_dim) open-loop actions of `policy`."""
  if policy == 'uniform':
    return np.asarray(jax.random.uniform(key, (episodes, steps, action_dim), minval=-1.0, maxval=1.0))
  signs = jnp.sign(jax.random.normal(key, (episodes, -(-steps // _HOLD), action_dim)))
  return np.asarray(jnp.repeat(signs, _HOLD, axis=1)[:, :steps])


def mjx_returns(task: str, keys, acts) -> np.ndarray:
  env = envs.make_env(task, obs='state')

  @jax.jit
  def run(keys, acts):
    states = jax.vmap(env.reset)(keys)

    def step(carry, a_t):
      states, ret = carry
      states = jax.vmap(env.step)(states, a_t)
      return (states, ret + states.reward), None
    (_, ret), _ = jax.lax.scan(step, (states, jnp.zeros(keys.shape[0])), jnp.swapaxes(acts, 0, 1))
    return ret
  return np.asarray(run(keys, jnp.asarray(acts)))


def dmc_returns(task: str, keys, acts) -> np.ndarray:
  env = envs.make_env(task, backend='dmc', obs='state')
  out = []
  for key, episode in zip(keys, acts):
    state, ret = env.reset(key), 0.0
    for a_t in episode:
      state = env.step(state, a_t)
      ret += float(state.reward)
    out.append(ret)
  return np.asarray(out)


def main(argv):
  del argv
  n = _EPISODES.value
  print('| task | policy | MJX mean +- std | dm_control mean +- std | Welch z | seconds (MJX / dmc) |')
  print('|---|---|---|---|---|---|')
  for task in _TASKS.value:
    spec = TASKS[task]
    probe = envs.make_env(task, obs='state')
    steps = probe.episode_length // spec.action_repeat
    for p, policy in enumerate(('uniform', 'held')):
      key_reset, key_act = jax.random.split(jax.random.PRNGKey(1000 * p + 7))
      keys = jax.random.split(key_reset, n)
      acts = actions(policy, key_act, steps, n, probe.action_dim)
      t0 = time.time()
      ours = mjx_returns(task, keys, acts)
      t1 = time.time()
      theirs = dmc_returns(task, np.asarray(keys), acts)
      t2 = time.time()
      se = np.sqrt(ours.var(ddof=1) / n + theirs.var(ddof=1) / n)
      z = (ours.mean() - theirs.mean()) / se if se > 0 else 0.0
      print(f'| {task} | {policy} | {ours.mean():.1f} +- {ours.std(ddof=1):.1f} | '
            f'{theirs.mean():.1f} +- {theirs.std(ddof=1):.1f} | {z:+.2f} | {t1 - t0:.0f} / {t2 - t1:.0f} |',
            flush=True)


if __name__ == '__main__':
  app.run(main)
