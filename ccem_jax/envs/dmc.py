"""The same functional interface on dm_control itself (host-side numpy, not jittable).

`suite.load(domain, task, task_kwargs={'random': seed})`; pixels from MuJoCo's renderer (EGL when
MUJOCO_GL=egl, the default when it is unset and there is no display) at camera 0, 3 stacked frames. The
environment is stateful underneath: `reset(key)`
reseeds dm_control's task RandomState from the key (so a run that stores its keys, e.g. in a checkpoint,
replays the same initial states), `reset()` continues the RandomState seeded by `seed`; `step` must be
given the latest state. `EnvState.data` is the flattened physics state
(`physics.get_state()`, float64).
"""
from __future__ import annotations

import os

import jax
import numpy as np

from ccem_jax.envs import base


def _key_words(key) -> list[int]:
  """The integers of a JAX key, typed (jax.random.key) or raw ((2,) uint32)."""
  if jax.dtypes.issubdtype(getattr(key, 'dtype', None), jax.dtypes.prng_key):
    key = jax.random.key_data(key)
  return np.asarray(key, np.uint32).ravel().tolist()


class DmcEnv:
  """dm_control task with MjxEnv's attributes and reset/step signatures."""

  def __init__(self, domain: str, task_name: str, *, name: str, obs: str, seed: int,
               action_repeat: int, episode_length: int, img_size: int):
    if obs == 'pixels' and not os.environ.get('DISPLAY'):
      os.environ.setdefault('MUJOCO_GL', 'egl')  # GLFW (MuJoCo's default) needs a display.
    from dm_control import suite  # pylint: disable=import-outside-toplevel
    self.task = name
    self.obs_type = obs
    self.action_repeat = action_repeat
    self.episode_length = episode_length
    self._img_size = img_size
    # dm_control's own time limit (1000 env steps, then a silent reset) is off: `done` follows
    # episode_length like MjxEnv.
    self._env = suite.load(domain, task_name, task_kwargs={'random': seed, 'time_limit': float('inf')},
                           environment_kwargs={'flat_observation': False})
    self.physics = self._env.physics
    self.mj_model = self.physics.model._model  # pylint: disable=protected-access
    self.mjx_model = None
    self.action_dim = int(self.mj_model.nu)
    self._ctrl_range = np.asarray(self.mj_model.actuator_ctrlrange, np.float64)
    if obs == 'pixels':
      self.obs_shape = (img_size, img_size, 3 * base.FRAME_STACK)
      self.obs_dtype = np.uint8
    else:
      spec = self._env.observation_spec()
      self.obs_shape = (int(sum(np.prod(s.shape, dtype=int) for s in spec.values())),)
      self.obs_dtype = np.float32

  def _state_obs(self, observation) -> np.ndarray:
    return np.concatenate([np.asarray(v, np.float32).ravel() for v in observation.values()])

  def _frame(self) -> np.ndarray:
    return self.physics.render(self._img_size, self._img_size, camera_id=0)

  def reset(self, key=None) -> base.EnvState:
    """New episode from dm_control's initial-state distribution; a JAX key (raw (2,) uint32 or typed)
    reseeds the task's RandomState first, None continues it."""
    if key is not None:
      self._env.task.random.seed(np.random.SeedSequence(_key_words(key)).generate_state(1)[0])
    time_step = self._env.reset()
    if self.obs_type == 'pixels':
      obs = np.tile(self._frame(), (1, 1, base.FRAME_STACK))
    else:
      obs = self._state_obs(time_step.observation)
    return base.EnvState(obs=obs, reward=np.float32(0.0), done=np.bool_(False), step=np.int32(0),
                         invalid=np.bool_(False), data=self.physics.get_state().copy())

  def step(self, state: base.EnvState, action) -> base.EnvState:
    """`action_repeat` dm_control steps; action (A,) in [-1, 1]; ValueError on bad shape or value."""
    action = base.check_action(action, self.action_dim)
    ctrl = base.action_to_ctrl(action.astype(np.float64), self._ctrl_range)
    reward = 0.0
    for _ in range(self.action_repeat):  # Host loop: dm_control is not jittable.
      time_step = self._env.step(ctrl)
      reward += time_step.reward or 0.0
    if self.obs_type == 'pixels':
      obs = np.concatenate([state.obs[..., 3:], self._frame()], axis=-1)
    else:
      obs = self._state_obs(time_step.observation)
    t = int(state.step) + self.action_repeat
    return base.EnvState(obs=obs, reward=np.float32(reward), done=np.bool_(t >= self.episode_length),
                         step=np.int32(t), invalid=np.bool_(False),
                         data=self.physics.get_state().copy())
