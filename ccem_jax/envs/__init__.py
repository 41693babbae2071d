"""Environments: the six DMC tasks of the paper on MJX (`backend='mjx'`) or dm_control ('dmc').

    env = make_env('cartpole-swingup', obs='state')
    state = jax.jit(jax.vmap(env.reset))(keys)                  # keys: (B,) keys
    state = jax.jit(jax.vmap(env.step))(state, actions)         # actions: (B, A) in [-1, 1]
"""
from __future__ import annotations

from typing import Optional, Union

from ccem_jax import config
from ccem_jax.envs.base import EnvState, MjxEnv, MjxTask, check_action, check_state
from ccem_jax.envs.dmc import DmcEnv
from ccem_jax.envs.rewards import tolerance

__all__ = ['EnvState', 'MjxEnv', 'MjxTask', 'DmcEnv', 'make_env', 'check_action', 'check_state',
           'tolerance']


def make_env(task: str, backend: str = 'mjx', obs: str = 'pixels', seed: int = 0, *,
             action_repeat: Optional[int] = None, episode_length: int = 1000,
             img_size: int = 84, physics: str = 'mjx') -> Union[MjxEnv, DmcEnv]:
  """One environment of `task` (a key of config.TASKS).

  Args:
    task: e.g. 'cartpole-swingup'.
    backend: 'mjx' (pure, jittable) or 'dmc' (dm_control, host numpy).
    obs: 'pixels' ((img_size, img_size, 9) uint8) or 'state' ((D,) float32).
    seed: dm_control's task seed (dmc only; MJX draws from the key given to reset).
    action_repeat: None for Table 1's value.
    episode_length: environment steps per episode (a multiple of the action repeat).
    img_size: height and width of rendered frames.
    physics: MJX backend only: 'mjx' (MJX on the device) or 'host' (MuJoCo's C step called back from
      the compiled step, envs/host.py).
  Raises:
    ValueError naming the bad value and the allowed ones.
  """
  if task not in config.TASKS:
    raise ValueError(f'invalid task={task!r}: allowed {", ".join(config.TASKS)}')
  if backend not in config.BACKENDS:
    raise ValueError(f'invalid backend={backend!r}: allowed {", ".join(config.BACKENDS)}')
  if obs not in config.OBS_TYPES:
    raise ValueError(f'invalid obs={obs!r}: allowed {", ".join(config.OBS_TYPES)}')
  if physics not in config.PHYSICS:
    raise ValueError(f'invalid physics={physics!r}: allowed {", ".join(config.PHYSICS)}')
  spec = config.TASKS[task]
  repeat = spec.action_repeat if action_repeat is None else action_repeat
  if not (isinstance(repeat, int) and repeat >= 1):
    raise ValueError(f'invalid action_repeat={action_repeat!r}: allowed None or an integer >= 1')
  if not (isinstance(episode_length, int) and episode_length >= 1 and episode_length % repeat == 0):
    raise ValueError(f'invalid episode_length={episode_length!r}: allowed a positive multiple of '
                     f'the action repeat {repeat}')
  if backend == 'dmc':
    return DmcEnv(spec.domain, spec.task, name=task, obs=obs, seed=seed, action_repeat=repeat,
                  episode_length=episode_length, img_size=img_size)
  from ccem_jax.envs.tasks import TASK_CLASSES  # pylint: disable=import-outside-toplevel
  return MjxEnv(TASK_CLASSES[task](), name=task, obs=obs, action_repeat=repeat,
                episode_length=episode_length, img_size=img_size, physics=physics)
