"""Environment API tests: tolerance() vs dm_control, jit + vmap of reset/step, bad input, dmc shapes.

Compiled functions are cached per task (`compiled`) and shared with tests/test_env_parity.py when
both files run in one pytest process: MJX compiles take 5-30 s per function on CPU.
"""
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from dm_control.utils import rewards as dm_rewards
from mujoco import mjx

from ccem_jax import config
from ccem_jax.envs import EnvState, check_action, check_state, make_env, rewards

TASKS = tuple(config.TASKS)
N_STEP = 8  # Batch of the vmapped step under test.
N_RESET = 256  # Batch of the vmapped reset (>= 200 resets for the statistics of test_env_parity).


@functools.lru_cache(maxsize=None)
def compiled(task: str):
  """(env, reset, step, set_state) for `task` with state obs; jitted and vmapped, cached.

  set_state(qpos (B, nq), qvel (B, nv), ctrl (B, nu), mocap_pos (B, nmocap, 3), qacc_warmstart (B, nv))
    -> (data, reward (B,), obs (B, D)) after mjx.forward, as dm_control's physics.forward().
  """
  env = make_env(task, 'mjx', 'state', episode_length=2 * config.TASKS[task].action_repeat)

  def set_state(qpos, qvel, ctrl, mocap_pos, qacc_warmstart):
    d = env.init_data.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, mocap_pos=mocap_pos,
                              qacc_warmstart=qacc_warmstart)
    d = mjx.forward(env.mjx_model, d)
    return d, env.mjx_task.reward(env.mjx_model, d), env.mjx_task.observation(env.mjx_model, d)

  return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)), jax.jit(jax.vmap(set_state))


@functools.lru_cache(maxsize=None)
def reset_batch(task: str):
  """EnvState of N_RESET resets of `task` from keys split off key(0)."""
  _, reset, _, _ = compiled(task)
  return jax.block_until_ready(reset(jax.random.split(jax.random.key(0), N_RESET)))


# ------------------------------------------------------------------ tolerance
@pytest.mark.parametrize('sigmoid', rewards.SIGMOIDS)
@pytest.mark.parametrize('bounds,margin,value_at_margin', [
    ((0.0, 0.0), 2.0, 0.1), ((-0.5, 1.0), 0.7, 0.3), ((10.0, float('inf')), 10.0, 0.0),
    ((1.0, float('inf')), 0.5, 0.5), ((0.0, 0.06), 0.0, 0.1)])
def test_tolerance_matches_dm_control(sigmoid, bounds, margin, value_at_margin):
  if value_at_margin == 0 and sigmoid not in ('linear', 'quadratic', 'cosine'):
    pytest.skip('dm_control allows value_at_margin=0 only for linear, quadratic, cosine')
  x = np.linspace(-25.0, 25.0, 1001)
  expected = dm_rewards.tolerance(x, bounds, margin, sigmoid, value_at_margin)
  ours = jax.jit(lambda x: rewards.tolerance(x, bounds, margin, sigmoid, value_at_margin))(x)
  np.testing.assert_allclose(np.asarray(ours), expected, atol=1e-6)


def test_tolerance_hand_values():
  # Inside the bounds 1; at distance == margin exactly value_at_margin; linear halfway 1 - 0.5 * 0.9.
  np.testing.assert_allclose(rewards.tolerance(jnp.array([0.3, 1.5]), (0, 0.5), 1.0), [1.0, 0.1],
                             rtol=1e-6)
  np.testing.assert_allclose(rewards.tolerance(0.5, margin=1.0, sigmoid='linear'), 0.55, rtol=1e-6)
  np.testing.assert_allclose(rewards.tolerance(-1.0, margin=1.0, value_at_margin=0,
                                               sigmoid='quadratic'), 0.0)
  with pytest.raises(ValueError, match='gaussian, hyperbolic'):
    rewards.tolerance(1.0, margin=1.0, sigmoid='nope')


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize('kwargs,match', [
    (dict(task='cartpole-balance'), 'finger-spin, cartpole-swingup'),
    (dict(task='finger-spin', backend='brax'), 'mjx, dmc'),
    (dict(task='finger-spin', obs='depth'), 'pixels, state'),
    (dict(task='finger-spin', episode_length=999), 'multiple of the action repeat 2'),
])
def test_make_env_rejects_bad_values(kwargs, match):
  with pytest.raises(ValueError, match=match):
    make_env(**kwargs)


def test_wrong_action_shape_raises_at_trace_time():
  env, _, _, _ = compiled('reacher-easy')
  state = jax.tree.map(lambda x: x[0], reset_batch('reacher-easy'))
  with pytest.raises(ValueError, match=r'\(3,\): expected \(2,\)'):
    jax.jit(env.step)(state, jnp.zeros(3))


def test_check_action_and_check_state():
  np.testing.assert_array_equal(check_action([0.5, -1.0], 2), np.float32([0.5, -1.0]))
  with pytest.raises(ValueError, match='nan'):
    check_action([0.5, np.nan], 2)
  with pytest.raises(ValueError, match=r'expected \(2,\)'):
    check_action([0.5], 2)


def test_nonfinite_action_sets_invalid_and_is_not_applied():
  env, _, step, _ = compiled('reacher-easy')
  state = jax.tree.map(lambda x: x[:N_STEP], reset_batch('reacher-easy'))
  action = jnp.zeros((N_STEP, env.action_dim)).at[3, 1].set(jnp.nan)
  next_state = step(state, action)
  np.testing.assert_array_equal(np.asarray(next_state.invalid), np.arange(N_STEP) == 3)
  # Env 3 got the zero action instead: same physics as an explicit zero action.
  zero_state = step(state, jnp.zeros((N_STEP, env.action_dim)))
  np.testing.assert_array_equal(np.asarray(next_state.obs[3]), np.asarray(zero_state.obs[3]))
  assert np.all(np.isfinite(np.asarray(next_state.obs)))
  with pytest.raises(ValueError, match=r'envs \[3\]'):
    check_state(next_state)
  check_state(zero_state)


# ------------------------------------------------------------------ jit + vmap
@pytest.mark.parametrize('task', TASKS)
def test_reset_and_step_jit_vmap_no_nan(task):
  env, _, step, _ = compiled(task)
  state = jax.tree.map(lambda x: x[:N_STEP], reset_batch(task))
  assert state.obs.shape == (N_STEP, *env.obs_shape) and state.obs.dtype == jnp.float32
  np.testing.assert_array_equal(np.asarray(state.step), 0)
  actions = jax.random.uniform(jax.random.key(1), (2, N_STEP, env.action_dim), minval=-1, maxval=1)
  for t in range(2):  # episode_length = 2 agent steps: done on the second.
    state = step(state, actions[t])
    np.testing.assert_array_equal(np.asarray(state.step), (t + 1) * env.action_repeat)
    np.testing.assert_array_equal(np.asarray(state.done), t == 1)
    for leaf in (state.obs, state.reward, state.data.qpos, state.data.qvel):
      assert np.all(np.isfinite(np.asarray(leaf))), task
    assert not np.any(np.asarray(state.invalid))
    # Rewards of every task are in [0, 1] per env step.
    assert np.all((np.asarray(state.reward) >= 0) & (np.asarray(state.reward) <= env.action_repeat))
  assert state.reward.shape == (N_STEP,) and state.reward.dtype == jnp.float32


def test_step_does_not_retrace():
  env, _, step, _ = compiled('reacher-easy')
  state = jax.tree.map(lambda x: x[:N_STEP], reset_batch('reacher-easy'))
  action = jnp.zeros((N_STEP, env.action_dim))
  step(state, action)
  size = step._cache_size()  # pylint: disable=protected-access
  step(step(state, action), action)
  assert step._cache_size() == size  # pylint: disable=protected-access


# ------------------------------------------------------------------ dmc backend
@pytest.mark.parametrize('task', TASKS)
def test_dmc_backend_matches_mjx_shapes(task):
  env, _, _, _ = compiled(task)
  dmc = make_env(task, 'dmc', 'state', seed=0, episode_length=2 * env.action_repeat)
  assert (dmc.action_dim, dmc.obs_shape, dmc.obs_dtype) == (env.action_dim, env.obs_shape,
                                                             env.obs_dtype)
  state = dmc.reset()
  assert state.obs.shape == env.obs_shape and state.obs.dtype == np.float32
  state = dmc.step(state, np.zeros(dmc.action_dim))
  state = dmc.step(state, np.ones(dmc.action_dim))
  assert bool(state.done) and int(state.step) == 2 * env.action_repeat
  assert state.reward.dtype == np.float32 and 0 <= state.reward <= env.action_repeat
  with pytest.raises(ValueError, match='finite'):
    dmc.step(state, np.full(dmc.action_dim, np.inf))


def test_dmc_reset_key_reseeds_initial_state():
  dmc = make_env('cartpole-swingup', 'dmc', 'state', seed=0)
  first = dmc.reset(jax.random.PRNGKey(3)).data
  dmc.reset()  # advances dm_control's own RandomState; the key reseeds it
  np.testing.assert_array_equal(dmc.reset(jax.random.PRNGKey(3)).data, first)
  np.testing.assert_array_equal(dmc.reset(jax.random.key(3)).data, first)
  assert not np.array_equal(dmc.reset(jax.random.PRNGKey(4)).data, first)


def test_dmc_episode_longer_than_dm_controls_time_limit_does_not_reset():
  # dm_control's tasks reset themselves after 1000 env steps; episode_length alone must end an episode.
  dmc = make_env('cartpole-swingup', 'dmc', 'state', seed=0, episode_length=1016)
  state = dmc.reset(jax.random.PRNGKey(0))
  for _ in range(1016 // 8):
    state = dmc.step(state, np.zeros(dmc.action_dim))
  assert bool(state.done) and int(state.step) == 1016
  np.testing.assert_allclose(dmc.physics.data.time, 1016 * dmc.physics.timestep())


def test_dmc_pixels_shape_and_stack():
  dmc = make_env('cartpole-swingup', 'dmc', 'pixels', seed=0)
  state = dmc.reset()
  assert state.obs.shape == (84, 84, 9) and state.obs.dtype == np.uint8
  np.testing.assert_array_equal(state.obs[..., :3], state.obs[..., 6:])  # First frame repeated.
  next_state = dmc.step(state, np.ones(1))
  np.testing.assert_array_equal(next_state.obs[..., :6], state.obs[..., 3:])  # Oldest dropped.
  assert not np.array_equal(next_state.obs[..., 6:], state.obs[..., 6:])  # The cart moved.


def test_mjx_pixels_shape_and_stack():
  pytest.importorskip('ccem_jax.envs.render', reason='pixel path needs ccem_jax/envs/render.py')
  env = make_env('cartpole-swingup', 'mjx', 'pixels', img_size=32)
  assert env.obs_shape == (32, 32, 9) and env.obs_dtype == jnp.uint8
  state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 2))
  assert state.obs.shape == (2, 32, 32, 9) and state.obs.dtype == jnp.uint8
  obs = np.asarray(state.obs)
  np.testing.assert_array_equal(obs[..., :3], obs[..., 6:])  # First frame repeated.
  next_state = jax.jit(jax.vmap(env.step))(state, jnp.ones((2, 1)))
  next_obs = np.asarray(next_state.obs)
  np.testing.assert_array_equal(next_obs[..., :6], obs[..., 3:])  # Oldest frame dropped.
  assert not np.array_equal(next_obs[..., 6:], obs[..., 6:])  # 8 env steps at full force: moved.


def test_while_loop_line_search_equals_mjx_scan_and_does_not_leak():
  """Our line search loop (envs/base.py) gives bitwise the physics of MJX's scan version: cheetah-run,
  whose ground contacts keep the constraint solver busy, 30 sub-steps of random actions on a vmapped
  batch of 3, 10 on one env; MJX's own function is back in place afterwards."""
  from mujoco.mjx._src import solver as mjx_solver
  from ccem_jax.envs import base
  original = mjx_solver._while_loop_scan  # pylint: disable=protected-access
  env = make_env('cheetah-run', backend='mjx', obs='state')
  m, n = env.mjx_model, env.mjx_task.n_sub_steps
  ours = jax.jit(jax.vmap(lambda d, c: base.physics_step(m, d.replace(ctrl=c), n)))
  mjx_own = jax.jit(jax.vmap(lambda d, c: base.physics_step.__wrapped__(m, d.replace(ctrl=c), n)))
  # Reset poses from the parity tests' compiled reset: no program of its own to compile.
  d_ours = d_mjx = jax.tree.map(lambda x: x[:3], reset_batch('cheetah-run').data)
  ctrls = jax.random.uniform(jax.random.PRNGKey(1), (30, 3, env.action_dim), minval=-1, maxval=1)
  for ctrl in ctrls:
    d_ours, d_mjx = ours(d_ours, ctrl), mjx_own(d_mjx, ctrl)
  assert np.any(np.asarray(d_mjx._impl.contact.dist) < 0.01)  # the solver had contacts to handle
  np.testing.assert_array_equal(np.asarray(d_ours.qpos), np.asarray(d_mjx.qpos))
  np.testing.assert_array_equal(np.asarray(d_ours.qvel), np.asarray(d_mjx.qvel))
  ours_1 = jax.jit(lambda d, c: base.physics_step(m, d.replace(ctrl=c), n))
  mjx_own_1 = jax.jit(lambda d, c: base.physics_step.__wrapped__(m, d.replace(ctrl=c), n))
  d_ours_1 = d_mjx_1 = jax.tree.map(lambda x: x[0], d_ours)
  for ctrl in ctrls[:10, 0]:
    d_ours_1, d_mjx_1 = ours_1(d_ours_1, ctrl), mjx_own_1(d_mjx_1, ctrl)
  np.testing.assert_array_equal(np.asarray(d_ours_1.qvel), np.asarray(d_mjx_1.qvel))
  assert mjx_solver._while_loop_scan is original  # pylint: disable=protected-access


def test_changed_mjx_line_search_loop_raises_a_clear_error(monkeypatch):
  from mujoco.mjx._src import solver as mjx_solver
  from ccem_jax.envs import base
  env = make_env('cartpole-swingup', backend='mjx', obs='state')
  monkeypatch.setattr(mjx_solver, '_while_loop_scan', lambda cond, body, init: init)
  with pytest.raises(RuntimeError, match='_while_loop_scan is gone or has changed'):
    base.physics_step(env.mjx_model, env.init_data, 1)


# ------------------------------------------------------------------ physics='host' (envs/host.py)
@pytest.mark.parametrize('task', TASKS)
def test_host_physics_follows_dm_control_bit_for_bit(task):
  """From the same float64 state and actions, env.step with physics='host' (jitted, vmapped) gives
  dm_control's physics state exactly: MuJoCo's integration state, compared bitwise."""
  from dm_control import suite
  from ccem_jax.envs import host as host_lib
  spec = config.TASKS[task]
  dmc = suite.load(spec.domain, spec.task, task_kwargs={'random': 0})
  dmc.reset()  # applies the model edits of the task's initialize_episode (e.g. finger's hinge damping)
  physics = dmc.physics
  env = make_env(task, 'mjx', 'state', physics='host', episode_length=8 * spec.action_repeat)
  size = mujoco.mj_stateSize(env.mj_model, host_lib.SPEC)
  if size != mujoco.mj_stateSize(physics.model.ptr, host_lib.SPEC):
    pytest.skip(f'{task}: our model differs from dm_control\'s (a mocap target), so do the states')
  rng = np.random.default_rng(0)
  physics.data.qvel[:] = rng.normal(0, 2, physics.model.nv)
  physics.forward()
  start = np.empty(size)
  mujoco.mj_getState(physics.model.ptr, physics.data.ptr, start, host_lib.SPEC)
  # A batch of one whose physics is dm_control's state; the float32 fields are overwritten by the first
  # step (a reset would only compile another program).
  state = EnvState(obs=jnp.zeros((1,) + env.obs_shape), reward=jnp.zeros(1), done=jnp.zeros(1, bool),
                   step=jnp.zeros(1, jnp.int32), invalid=jnp.zeros(1, bool),
                   data=jax.tree.map(lambda x: x[None], env.init_data),
                   host=jnp.asarray(start.view(np.uint32))[None])
  step = jax.jit(jax.vmap(env.step))
  lower, upper = physics.model.actuator_ctrlrange.T
  for _ in range(8):
    action = rng.integers(-8, 9, env.action_dim) / 8  # on a grid where the ctrl map is exact in float32
    state = step(state, jnp.asarray(action[None], jnp.float32))
    physics.set_control(lower + (action + 1) / 2 * (upper - lower))
    for _ in range(spec.action_repeat):
      physics.step(env.mjx_task.n_sub_steps)
  want = np.empty(size)
  mujoco.mj_getState(physics.model.ptr, physics.data.ptr, want, host_lib.SPEC)
  got = np.asarray(state.host[0]).view(np.float64)
  np.testing.assert_array_equal(got, want)
  np.testing.assert_allclose(np.asarray(state.data.qpos[0]), physics.data.qpos, rtol=1e-6, atol=1e-6)
  assert not bool(state.invalid[0])


def test_host_physics_matches_mjx_physics_and_flags_bad_states():
  task = 'cheetah-run'
  # The MJX side runs the parity tests' compiled programs; the host side starts from the same reset states
  # (its reset is MJX's plus this conversion to float64; run in tests/test_train.py's host-physics run).
  mjx_env, _, step_a, _ = compiled(task)
  host_env = make_env(task, 'mjx', 'state', physics='host', episode_length=mjx_env.episode_length)
  a = jax.tree.map(lambda x: x[:N_STEP], reset_batch(task))
  to_host = jax.jit(jax.vmap(host_env._host.jax_initial_state))  # pylint: disable=protected-access
  b = a.replace(host=to_host(a.data))
  step_b = jax.jit(jax.vmap(host_env.step))
  for t in range(10):
    actions = jax.random.uniform(jax.random.key(t), (N_STEP, mjx_env.action_dim), minval=-1, maxval=1)
    a, b = step_a(a, actions), step_b(b, actions)
    # float32 MJX against float64 MuJoCo: the same dynamics to float32 accuracy.
    np.testing.assert_allclose(np.asarray(b.obs), np.asarray(a.obs), atol=1e-3, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(b.reward), np.asarray(a.reward), atol=1e-4)
  assert not np.any(np.asarray(b.invalid))
  # A state MuJoCo rejects (non-finite velocity) marks the env invalid instead of being reset silently.
  bits = np.asarray(b.host).copy()
  states = bits.view(np.float64)
  nq = host_env.mj_model.nq
  states[1, 1 + nq] = np.nan  # qvel[0] (the state is time, qpos, qvel, ...)
  b = step_b(b.replace(host=jnp.asarray(bits)), jnp.zeros((N_STEP, mjx_env.action_dim)))
  assert np.asarray(b.invalid).tolist() == [False, True] + [False] * (N_STEP - 2)


def test_host_physics_renders_the_same_frames_as_mjx_physics():
  task = 'cartpole-swingup'
  frames = []
  for physics in ('mjx', 'host'):
    env = make_env(task, 'mjx', 'pixels', physics=physics)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(2), 2))
    step = jax.jit(jax.vmap(env.step))
    for t in range(3):
      state = step(state, jax.random.uniform(jax.random.key(t), (2, env.action_dim), minval=-1, maxval=1))
    frames.append(np.asarray(state.obs, np.float32))
  # The same poses to float32 accuracy: at most a few edge pixels differ.
  assert np.mean(np.abs(frames[0] - frames[1])) < 0.5
  assert np.mean(frames[0] != frames[1]) < 0.01
