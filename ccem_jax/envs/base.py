"""The functional environment API shared by both backends, and the MJX one.

One environment per call: `reset(key) -> EnvState`, `step(state, action) -> EnvState`, both pure and
jittable for MJX; callers `vmap` over a flat batch (seeds x envs flattened into one axis, since nested
vmap over MJX is known to break).

Physics stepping reproduces dm_control's `Physics.step` (legacy_step=True): the data is always kept
"forwarded" (positions, velocities and their sensors up to date with qpos/qvel), a sub-step finishes
the dynamics of the current state (mj_step2: actuation, acceleration, constraint solve, acceleration
sensors, Euler) and then refreshes position and velocity quantities (mj_step1). RK4 models (cartpole)
take full steps and one mj_step1 at the end, as dm_control does.

Non-finite actions cannot be caught by a raise inside jit. `MjxEnv.step` replaces a non-finite action
by zeros and sets the sticky flag `EnvState.invalid`; `check_state` (host side, e.g. between training
chunks) raises on it, and `check_action` raises on a bad action before it reaches either backend.
"""
from __future__ import annotations

import abc
import contextlib
import functools
import inspect
from typing import Any

import chex
import flax.struct
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
from mujoco.mjx._src import solver as _mjx_solver
import numpy as np

FRAME_STACK = 3  # RGB frames stacked into one pixel observation, oldest first.


@flax.struct.dataclass
class EnvState:
  """State of one environment after `reset` or `step`.

  obs:     (H, W, 9) uint8 stacked frames (oldest first, newest in the last 3 channels), or (D,) float32
           (dm_control's observation dict flattened in its key order)
  reward:  () float32, summed over the action repeat (0 at reset)
  done:    () bool, True once `step` reaches `episode_length` env steps (time limit only)
  step:    () int32 environment steps since reset
  invalid: () bool, sticky: a non-finite action or physics state was seen since reset
  data:    mjx.Data (MJX backend) or (S,) float64 numpy physics state (dmc backend)
  host:    None, or with physics='host' the float64 physics state as uint32 (envs/host.py); then
           `data` holds its float32 fields
  """
  obs: chex.Array
  reward: chex.Array
  done: chex.Array
  step: chex.Array
  invalid: chex.Array
  data: Any
  host: Any = None  # (2S,) uint32: float64 MuJoCo integration state (MJX backend, physics='host')


def check_action(action, action_dim: int) -> np.ndarray:
  """Host-side check of one action; returns it as float32 numpy.

  Raises:
    ValueError naming the shape or the non-finite values.
  """
  action = np.asarray(action, np.float32)
  if action.shape != (action_dim,):
    raise ValueError(f'invalid action shape {action.shape}: expected ({action_dim},)')
  if not np.all(np.isfinite(action)):
    raise ValueError(f'invalid action {action.tolist()}: all entries must be finite')
  return action


def check_state(state: EnvState) -> None:
  """Host-side check of a (batched) EnvState; raises if any env saw a non-finite action or state."""
  invalid = np.asarray(state.invalid)
  if np.any(invalid):
    raise ValueError(f'non-finite action or physics state in envs {np.flatnonzero(invalid).tolist()}')


def action_to_ctrl(action, ctrl_range):
  """Maps an action in [-1, 1]^A affinely onto the actuator ctrlrange (A, 2)."""
  lower, upper = ctrl_range[:, 0], ctrl_range[:, 1]
  return lower + (action + 1.0) * 0.5 * (upper - lower)


# ------------------------------------------------------------------ physics (dm_control's step)
def _while_loop_line_search(cond_fun, body_fun, init_val, max_iter):
  """MJX's `solver._while_loop_scan` as a `lax.while_loop`: the same body applications, fewer passes.

  MJX runs the Newton line search as a scan of `ls_iterations` (50) steps, each a `lax.cond` that turns
  into a no-op once the search has converged. That keeps it reverse-differentiable, which we never
  need, and costs all 50 steps every time: on a GPU each is a conditional (a device-to-host round trip
  at batch 1), and under vmap each cond becomes a select that evaluates the body in every step. A while
  loop applies `body_fun` while `cond_fun` holds, at most `max_iter` times, exactly as the scan does,
  and stops there (under vmap: once every batch element has stopped).
  """
  def cond(carry):
    val, i = carry
    return (i < max_iter) & cond_fun(val)

  def body(carry):
    val, i = carry
    return body_fun(val), i + 1

  return jax.lax.while_loop(cond, body, (init_val, jnp.int32(0)))[0]


_LINE_SEARCH_LOOP_ARGS = ['cond_fun', 'body_fun', 'init_val', 'max_iter']


def _check_line_search_loop() -> None:
  """Raises unless MJX still has the line-search loop `_line_search_as_while_loop` replaces."""
  original = getattr(_mjx_solver, '_while_loop_scan', None)
  if original is None or list(inspect.signature(original).parameters) != _LINE_SEARCH_LOOP_ARGS:
    raise RuntimeError('mujoco.mjx._src.solver._while_loop_scan is gone or has changed: this '
                       'mujoco-mjx version is not supported by ccem_jax.envs.base (written against '
                       'mujoco-mjx 3.17.0)')


@contextlib.contextmanager
def _line_search_as_while_loop():
  """While tracing inside it, MJX's line search is `_while_loop_line_search`; restored on exit (nests)."""
  _check_line_search_loop()
  original = _mjx_solver._while_loop_scan
  _mjx_solver._while_loop_scan = _while_loop_line_search
  try:
    yield
  finally:
    _mjx_solver._while_loop_scan = original


def _with_while_line_search(static_argnums=()):
  """Decorator: `fn` traced under `_line_search_as_while_loop`, once per model structure and data shapes.

  The traced function is a `jax.jit`, so every later call with the same model structure, data shapes
  and static args, inside an outer trace too, reuses its jaxpr (and vmap's batched jaxpr): a training
  run traces MJX's step for its chunk, its evaluation and its resets once per process, not once per
  call site and run (about 4 s a trace for cartpole on CPU). The loop check runs at every call.
  `fn.__wrapped__` is `fn` with MJX's own line search, not jitted.
  """
  def decorate(fn):
    def traced(*args):
      with _line_search_as_while_loop():
        return fn(*args)
    jitted = jax.jit(traced, static_argnums=static_argnums)

    @functools.wraps(fn)
    def wrapped(*args):
      _check_line_search_loop()
      return jitted(*args)
    return wrapped
  return decorate


def _step1(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """mj_step1: position- and velocity-dependent quantities and sensors."""
  d = mjx.fwd_position(m, d)
  d = mjx.sensor_pos(m, d)
  d = mjx.fwd_velocity(m, d)
  return mjx.sensor_vel(m, d)


def _step2(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """mj_step2: actuation, acceleration, constraint solve, acceleration sensors, Euler integration."""
  d = mjx.fwd_actuation(m, d)
  d = mjx.fwd_acceleration(m, d)
  # Same branch as mjx.forward: a model without constraint rows has qacc = qacc_smooth.
  if d._impl.efc_J.size == 0:  # pylint: disable=protected-access
    d = d.replace(qacc=d.qacc_smooth)
  else:
    d = mjx.solve(m, d)
    d = mjx.sensor_acc(m, d)
  return mjx.euler(m, d)


@_with_while_line_search(static_argnums=(2,))
def physics_step(m: mjx.Model, d: mjx.Data, n_sub_steps: int) -> mjx.Data:
  """dm_control's `physics.step(n_sub_steps)` on forwarded data; returns forwarded data."""
  if int(m.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_RK4):
    d = jax.lax.fori_loop(0, n_sub_steps, lambda _, d: mjx.step(m, d), d)
    return _step1(m, d)
  if int(m.opt.integrator) != int(mujoco.mjtIntegrator.mjINT_EULER):
    raise ValueError(f'invalid integrator {m.opt.integrator}: allowed Euler or RK4')
  return jax.lax.fori_loop(0, n_sub_steps, lambda _, d: _step1(m, _step2(m, d)), d)


def penetrating(m: mjx.Model, d: mjx.Data) -> jax.Array:
  """() bool: the pose of `d.qpos` has a contact (MuJoCo's ncon > 0; all geom margins are 0)."""
  d = mjx.kinematics(m, d)
  d = mjx.collision(m, d)
  dist = d._impl.contact.dist  # pylint: disable=protected-access
  return jnp.any(dist < 0) if dist.size else jnp.bool_(False)


@_with_while_line_search()
def forward(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """dm_control's `after_reset` (mj_forward; ctrl is 0 so actuation is off as there)."""
  return mjx.forward(m, d)


# ------------------------------------------------------------------ task interface
class MjxTask(abc.ABC):
  """Physics, initial-state distribution, reward and observation of one dm_control task in MJX.

  Subclasses set `domain`, `task`, `n_sub_steps` and implement the four methods; `build_model` reads
  dm_control's own XML from the installed package and applies the changes MJX needs.
  """
  domain: str
  task: str
  n_sub_steps: int  # Physics steps per environment step (dm_control's n_sub_steps).

  def __init__(self):
    self.mj_model = self.build_model()

  @abc.abstractmethod
  def build_model(self) -> mujoco.MjModel:
    """The MuJoCo model, from dm_control's XML plus the changes MJX needs."""

  @abc.abstractmethod
  def initialize(self, key: chex.PRNGKey, m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """dm_control's `initialize_episode` on `d` (reset data, forwarded at qpos0); not forwarded."""

  @abc.abstractmethod
  def reward(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """dm_control's `get_reward` on forwarded data: () float32."""

  @abc.abstractmethod
  def observation(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
    """dm_control's `get_observation`, flattened in its key order: (D,) float32."""


# ------------------------------------------------------------------ the MJX environment
class MjxEnv:
  """One MJX environment as attributes plus pure `reset` / `step` (jit and vmap at the call site).

  Attributes: task (name), obs_type, action_dim, obs_shape, obs_dtype, action_repeat,
  episode_length, mj_model (mujoco.MjModel), mjx_model, mjx_task (reward / observation / initialize
  on mjx.Data), init_data (mjx.Data of dm_control's reset(): qpos0, forwarded).
  """

  def __init__(self, task: MjxTask, *, name: str, obs: str, action_repeat: int,
               episode_length: int, img_size: int, physics: str = 'mjx'):
    self.task = name
    self.obs_type = obs
    self.action_repeat = action_repeat
    self.episode_length = episode_length
    self.mjx_task = task
    self.mj_model = task.mj_model
    self.mjx_model = mjx.put_model(self.mj_model)
    mj_data = mujoco.MjData(self.mj_model)
    mujoco.mj_forward(self.mj_model, mj_data)
    self.init_data = mjx.put_data(self.mj_model, mj_data)  # dm_control's reset(): qpos0, forwarded.
    self.action_dim = int(self.mj_model.nu)
    self._ctrl_range = jnp.asarray(self.mj_model.actuator_ctrlrange, jnp.float32)
    self._host = None
    if physics == 'host':
      from ccem_jax.envs.host import FIELDS, HostPhysics  # pylint: disable=import-outside-toplevel
      self._host = HostPhysics(self.mj_model, task.n_sub_steps,
                               {f: getattr(self.init_data, f).shape for f in FIELDS})
    if obs == 'pixels':
      from ccem_jax.envs.render import make_renderer  # pylint: disable=import-outside-toplevel
      self._renderer = make_renderer(self.mj_model, height=img_size, width=img_size, camera=0)
      self.obs_shape = (img_size, img_size, 3 * FRAME_STACK)
      self.obs_dtype = jnp.uint8
    else:
      self._renderer = None
      state_dim = jax.eval_shape(lambda d: task.observation(self.mjx_model, d), self.init_data)
      self.obs_shape = tuple(state_dim.shape)
      self.obs_dtype = jnp.float32

  def _frame(self, d: mjx.Data) -> jax.Array:
    return self._renderer.rgb(self.mjx_model, d)

  def reset(self, key: chex.PRNGKey) -> EnvState:
    """A new episode from dm_control's initial-state distribution.

    Args:
      key: PRNG key (one env; vmap for a batch).
    Returns:
      EnvState with reward 0, done False, step 0.
    """
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    chex.assert_shape(key, () if typed else (2,))
    m = self.mjx_model
    d = forward(m, self.mjx_task.initialize(key, m, self.init_data))
    host = None if self._host is None else self._host.jax_initial_state(d)
    if self._renderer is None:
      obs = self.mjx_task.observation(m, d).astype(jnp.float32)
    else:
      obs = jnp.tile(self._frame(d), (1, 1, FRAME_STACK))
    return EnvState(obs=obs, reward=jnp.float32(0.0), done=jnp.bool_(False), step=jnp.int32(0),
                    invalid=~_finite(d), data=d, host=host)

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    """`action_repeat` environment steps with the same action.

    Args:
      state: EnvState of one env.
      action: (A,) float32 in [-1, 1], mapped onto the actuator ctrlrange. A non-finite action is
        replaced by zeros and sets `invalid` (see module docstring).
    Returns:
      EnvState with the reward summed over the repeats and the last frame pushed onto the stack.
    Raises:
      ValueError (at trace time) if action is not of shape (action_dim,).
    """
    action = jnp.asarray(action)
    if action.shape != (self.action_dim,):
      raise ValueError(f'invalid action shape {action.shape}: expected ({self.action_dim},)')
    m = self.mjx_model
    action_ok = jnp.all(jnp.isfinite(action))
    action = jnp.where(action_ok, action, 0.0).astype(jnp.float32)
    d = state.data.replace(ctrl=action_to_ctrl(action, self._ctrl_range))

    def env_step(d, _):
      d = physics_step(m, d, self.mjx_task.n_sub_steps)
      return d, self.mjx_task.reward(m, d)

    if self._host is None:
      host = None
      d, rewards = jax.lax.scan(env_step, d, None, length=self.action_repeat)
    else:  # all repeats in one callback; rewards from the fields after each repeat
      host, fields = self._host.jax_step(state.host, d, self.action_repeat)
      rewards = jax.vmap(lambda f: self.mjx_task.reward(m, d.replace(**f)))(fields)
      d = d.replace(**{f: v[-1] for f, v in fields.items()})
    if self._renderer is None:
      obs = self.mjx_task.observation(m, d).astype(jnp.float32)
    else:
      obs = jnp.concatenate([state.obs[..., 3:], self._frame(d)], axis=-1)
    t = state.step + self.action_repeat
    return EnvState(obs=obs, reward=jnp.sum(rewards).astype(jnp.float32),
                    done=t >= self.episode_length, step=t,
                    invalid=state.invalid | ~action_ok | ~_finite(d), data=d, host=host)


def _finite(d: mjx.Data) -> jax.Array:
  return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
