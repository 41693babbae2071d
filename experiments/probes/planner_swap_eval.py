r"""Probe: a finished run's last checkpoint evaluated under every planner score and under its policy alone.

  python experiments/probes/planner_swap_eval.py --workdirs=<workdir>[,<workdir>...] [--episodes=10]

Why: two CCEM seeds of finger-spin from states (results/bench/finger_states_2026-12-24, seeds 3 and 4) stalled
at a fixed return (seed 4 held 290-305 for 80k env steps) while the other three reached 757-831. A stall can
sit in the planner's score (Eq. 10's sum of Q under a curious Q) or in what the networks learned. This keeps
the networks of the checkpoint and changes only the action selection: the run's own planner, each other score
of ccem_jax.planner.SCORES over the same networks ('values' scores as 'ccem' does, so it is left out), and
the policy prior pi(z) with no planning ('policy'). If another score lifts the return, the stall is in the
score; if none does, it is in the learned model, value or policy. Every evaluation uses the same episode
keys (`--episode_seed`, default the run's own evaluation key of its last period), the checkpoint's agent step
(horizon and std schedules) and the eval planner (no exploration noise), as ccem_jax.train's evaluation
does: with both defaults, "own" repeats the run's last eval.csv row (tests/test_planner_swap_probe.py).
MJX backend only. Nothing here is used by the library. Result: BUILD_NOTES.md ("finger-spin from states,
what the stalled CCEM seeds learned").
"""
import dataclasses

from absl import app
from absl import flags
from absl import logging
import jax
import jax.numpy as jnp
import numpy as np

from ccem_jax import planner as planner_lib
from ccem_jax import train
from ccem_jax.checkpoint import Checkpointer
from ccem_jax.config import Config

_WORKDIRS = flags.DEFINE_list('workdirs', None, 'Training workdirs with a checkpoint.', required=True)
_CHOICES = ('own', 'ccem', 'tdmpc', 'rewards', 'policy')
_ACTIONS = flags.DEFINE_list('actions', list(_CHOICES), f'Action selections to evaluate, of {_CHOICES}; '
                             '"own" is the run\'s own planner.')
_EPISODES = flags.DEFINE_integer('episodes', None, 'Evaluation episodes per action selection; default the '
                                 'run\'s eval_episodes, which with --episode_seed unset repeats its last '
                                 'eval.csv row under "own".')
_EPISODE_SEED = flags.DEFINE_integer('episode_seed', None, 'Seed of the episode keys (the same for every '
                                     'selection); default the run\'s own evaluation key of its last period.')


def config_from_meta(saved: dict) -> Config:
  """The Config of a checkpoint's meta (JSON lists back to tuples)."""
  names = {f.name for f in dataclasses.fields(Config)}
  return Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in names})


def restore(workdir: str):
  """(trainer, seed-0 params, agent step, eval key of the last period) of the workdir's latest checkpoint."""
  ckpt = Checkpointer(workdir)
  step = ckpt.latest_step()
  if step is None:
    raise ValueError(f'invalid workdir={workdir!r}: allowed a training workdir with a checkpoint')
  config = config_from_meta(ckpt.restore_meta(step)['config'])
  trainer = train.make_train(config)
  states = train.init_seeds(trainer)
  saved, meta = ckpt.restore(step, train.checkpointed(states), config)
  ckpt.close()
  chunks_done = int(meta['chunks_done'])
  agent_step = chunks_done * trainer.episodes_per_chunk * config.agent_steps_per_episode
  params = jax.tree.map(lambda x: x[0], saved['agent'].params)
  return trainer, params, agent_step, train.eval_keys(config, chunks_done - 1)[0]


def make_evaluate(trainer, choice: str, episodes: int):
  """jitted (params, key, step) -> (episodes,) returns of one action selection."""
  config, env, nets = trainer.config, trainer.env, trainer.nets
  if choice == 'policy':
    act = lambda params, pstate, obs, key, step: (nets.pi_mean(params, nets.encode(params['encoder'], obs)),
                                                  pstate)
    planner = trainer.eval_planner  # its init only: a state to carry
  else:
    planner = trainer.eval_planner if choice == 'own' else planner_lib.make_planner(
        dataclasses.replace(config, planner=choice), nets, train=False)
    act = planner.plan

  def evaluate(params, key, step):
    # The keys as ccem_jax.train's evaluate_seeds splits those of one seed: with the run's eval key of a
    # period and its eval_episodes, the run's own planner gives that period's row of eval.csv.
    keys = jax.random.split(key, 2 * episodes)
    env_states = jax.vmap(env.reset)(keys[:episodes])
    pstate = jax.vmap(lambda _: planner.init(step))(jnp.arange(episodes))
    plan = jax.vmap(act, in_axes=(None, 0, 0, 0, None))

    def step_fn(carry, _):
      env_states, pstate, key_plan, ret = carry
      keys = jax.vmap(jax.random.split)(key_plan)
      action, pstate = plan(params, pstate, env_states.obs, keys[:, 0], step)
      env_states = jax.vmap(env.step)(env_states, action)
      return (env_states, pstate, keys[:, 1], ret + env_states.reward), None

    init = (env_states, pstate, keys[episodes:], jnp.zeros((episodes,), jnp.float32))
    (_, _, _, returns), _ = jax.lax.scan(step_fn, init, None, length=config.agent_steps_per_episode)
    return returns

  return jax.jit(evaluate)


def main(argv):
  del argv
  logging.set_verbosity(logging.WARNING)  # orbax logs every restore at INFO
  bad = [a for a in _ACTIONS.value if a not in _CHOICES]
  if bad:
    raise app.UsageError(f'invalid actions={bad[0]!r}: allowed {", ".join(_CHOICES)}')
  print(f'{"workdir":32s} {"planner":>8s} {"step":>7s}  ' + '  '.join(f'{a:>15s}' for a in _ACTIONS.value))
  for workdir in _WORKDIRS.value:
    trainer, params, agent_step, key = restore(workdir)
    if trainer.config.backend != 'mjx':
      raise app.UsageError(f'invalid backend={trainer.config.backend!r} of {workdir}: allowed mjx')
    if _EPISODE_SEED.value is not None:
      key = jax.random.PRNGKey(_EPISODE_SEED.value)
    episodes = trainer.config.eval_episodes if _EPISODES.value is None else _EPISODES.value
    cells = []
    for choice in _ACTIONS.value:
      returns = np.asarray(make_evaluate(trainer, choice, episodes)(params, key, jnp.int32(agent_step)))
      cells.append(f'{returns.mean():7.1f} +- {returns.std(ddof=1):5.1f}')
    print(f'{workdir:32s} {trainer.config.planner:>8s} {agent_step * trainer.config.repeat:7d}  '
          + '  '.join(f'{c:>15s}' for c in cells), flush=True)


if __name__ == '__main__':
  app.run(main)
