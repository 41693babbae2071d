"""Parity of the MJX tasks with dm_control: rewards, observations, reset statistics, physics.

dm_control (MuJoCo, float64) is the truth. States come from dm_control episodes under uniform random
actions, with velocities and a few task-specific positions perturbed so that every reward branch is
visited; each is set in both simulators and forwarded.
"""
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from dm_control import suite

from ccem_jax import config
from tests.test_envs import N_STEP, compiled, reset_batch

TASKS = tuple(config.TASKS)
N_STATES = 64  # Random physics states per task for reward parity (>= 50).
# Agent steps of physics parity: >= 20 control (environment) steps for every task.
PARITY_AGENT_STEPS = {task: -(-20 // spec.action_repeat) for task, spec in config.TASKS.items()}


def _dmc_env(task: str, seed: int):
  spec = config.TASKS[task]
  return suite.load(spec.domain, spec.task, task_kwargs={'random': seed})


def _target(physics, task):
  """(nmocap, 3) mocap positions in our model: reacher's target; empty otherwise."""
  if task != 'reacher-easy':
    return np.zeros((0, 3))
  return physics.named.model.geom_pos['target'][None].copy()


def _snapshot(physics, task):
  d = physics.data
  return dict(qpos=d.qpos.copy(), qvel=d.qvel.copy(), ctrl=d.ctrl.copy(),
              mocap_pos=_target(physics, task), qacc_warmstart=d.qacc_warmstart.copy())


def _perturb(physics, task, rng, i):
  """Task-specific state changes that reach the rare reward branches (in place, dm_control)."""
  d, named = physics.data, physics.named
  if i % 2:
    d.qvel[:] = rng.normal(0, 5, d.qvel.shape)
    if task == 'finger-spin':
      named.data.qvel['hinge'] = rng.uniform(-30, 0)
    if task in ('cheetah-run', 'walker-walk'):
      d.qvel[physics.model.joint('rootx').dofadr[0]] = rng.uniform(-2, 20)
  if task == 'cartpole-swingup' and i % 2 == 0:  # random episodes only hang down: reach upright, off-centre
    named.data.qpos['hinge_1'] = rng.uniform(-np.pi, np.pi)
    named.data.qpos['slider'] = rng.uniform(-1.5, 1.5)
  if task == 'ball_in_cup-catch' and i % 3 == 0:
    named.data.qpos['ball_x'] = named.data.qpos['cup_x'] + rng.uniform(-.04, .04)
    named.data.qpos['ball_z'] = named.data.qpos['cup_z'] + .35 + rng.uniform(-.06, .06)
  if task == 'reacher-easy' and i % 3 == 0:
    physics.forward()
    finger = named.data.geom_xpos['finger', :2]
    named.model.geom_pos['target', :2] = finger + rng.uniform(-.07, .07, 2)
  d.ctrl[:] = rng.uniform(-1, 1, d.ctrl.shape)
  physics.forward()


@functools.lru_cache(maxsize=None)
def dmc_states(task: str):
  """N_STATES dm_control states (dict of stacked arrays), their rewards and flat observations."""
  env = _dmc_env(task, seed=1)
  rng = np.random.default_rng(1)
  snaps, rewards, observations = [], [], []
  action_dim = env.action_spec().shape[0]
  for i in range(N_STATES):
    env.reset()
    for _ in range(rng.integers(0, 40)):
      env.step(rng.uniform(-1, 1, action_dim))
    _perturb(env.physics, task, rng, i)
    snaps.append(_snapshot(env.physics, task))
    rewards.append(env.task.get_reward(env.physics))
    observations.append(np.concatenate(
        [np.asarray(v).ravel() for v in env.task.get_observation(env.physics).values()]))
  stacked = {k: np.stack([s[k] for s in snaps]) for k in snaps[0]}
  return stacked, np.asarray(rewards), np.stack(observations)


@pytest.mark.parametrize('task', TASKS)
def test_reward_and_observation_parity(task):
  _, _, _, set_state = compiled(task)
  states, expected_reward, expected_obs = dmc_states(task)
  _, reward, obs = set_state(**{k: jnp.asarray(v, jnp.float32) for k, v in states.items()})
  np.testing.assert_allclose(np.asarray(reward), expected_reward, atol=1e-5)
  # Observations in float32: positions and velocities to float32 rounding of forwarded
  # kinematics; finger's touch sensors (log1p of contact normal forces) carry the solver's
  # float32 residual.
  np.testing.assert_allclose(np.asarray(obs), expected_obs, rtol=1e-3, atol=1e-3)
  if task == 'cartpole-swingup':  # The upright, centred part of the reward is reached, not only ~0.
    assert expected_reward.max() > 0.5, expected_reward.max()
  if task in ('finger-spin', 'reacher-easy', 'ball_in_cup-catch'):  # Sparse: both branches seen.
    assert np.any(expected_reward == 1) and np.any(expected_reward == 0), expected_reward


def _moments_close(ours, theirs, name):
  """Two-sample z-tests at 5 sigma on the mean and the standard deviation of each column.

  The standard error of a sample std uses the delta method, var(s) ~= (m4 - s^4) / (4 s^2 n),
  valid for any distribution with a finite fourth moment (uniform, normal, settled poses).
  """
  for col in range(ours.shape[1]):
    a, b = ours[:, col].astype(np.float64), theirs[:, col]
    sa, sb = a.std(), b.std()
    if sa < 1e-6 and sb < 1e-6:  # A coordinate the reset leaves fixed in both.
      np.testing.assert_allclose(a.mean(), b.mean(), atol=1e-5, err_msg=f'{name}[{col}]')
      continue
    se_mean = np.sqrt(sa**2 / len(a) + sb**2 / len(b))
    assert abs(a.mean() - b.mean()) < 5 * se_mean, (name, col, a.mean(), b.mean(), se_mean)
    var_s = lambda x, s: (np.mean((x - x.mean())**4) - s**4) / (4 * s**2 * len(x))
    se_std = np.sqrt(var_s(a, sa) + var_s(b, sb))
    assert abs(sa - sb) < 5 * se_std, (name, col, sa, sb, se_std)


@pytest.mark.parametrize('task', TASKS)
def test_reset_distribution_parity(task):
  env, _, _, _ = compiled(task)
  state = reset_batch(task)
  dmc = _dmc_env(task, seed=2)
  theirs = {'qpos': [], 'qvel': [], 'mocap_pos': []}
  for _ in range(len(state.step)):
    dmc.reset()
    for k, v in _snapshot(dmc.physics, task).items():
      if k in theirs:
        theirs[k].append(v.ravel())
  ours = dict(qpos=state.data.qpos, qvel=state.data.qvel,
              mocap_pos=state.data.mocap_pos.reshape(len(state.step), -1))
  for k in theirs:
    _moments_close(np.asarray(ours[k]), np.stack(theirs[k]), f'{task} {k}')
  # Rejection rules, checked in float64 MuJoCo on our reset poses.
  data = mujoco.MjData(env.mj_model)
  for qpos in np.asarray(state.data.qpos):
    data.qpos[:] = qpos
    mujoco.mj_forward(env.mj_model, data)
    if task in ('finger-spin', 'ball_in_cup-catch'):
      assert data.ncon == 0, (task, qpos)
  if task == 'ball_in_cup-catch':
    # dm_control rejects only penetration: a ball drawn inside the cup without touching it stays
    # (about 2% of resets, 0.125 * 1/6). Same frequency here: a two-proportion z-test at 5 sigma.
    ours_in = _in_target_fraction(env, np.asarray(state.data.qpos))
    theirs_in = _in_target_fraction(env, np.stack(theirs['qpos']))
    p = (ours_in + theirs_in) / 2
    assert abs(ours_in - theirs_in) < 5 * np.sqrt(2 * p * (1 - p) / len(state.step)) + 1e-9
    assert theirs_in > 0  # dm_control does start inside the cup (so must we).


def _in_target_fraction(env, qpos):
  data = mujoco.MjData(env.mj_model)
  hits = []
  for q in qpos:
    data.qpos[:] = q
    mujoco.mj_forward(env.mj_model, data)
    hits.append(bool(env.mjx_task.in_target(data)))
  return np.mean(hits)


def _parity_tolerance(task, states, actions, repeat):
  """Per-step state tolerance: 10x dm_control's own spread under a float32-sized perturbation,
  plus a floor of 1e-3 (1 + |x|) for float32 arithmetic itself.

  MJX computes in float32, so it cannot track float64 MuJoCo closer than MuJoCo tracks itself from
  a state rounded at float32 precision; contacts and chaotic dynamics amplify that rounding. The
  floor covers the float32 constraint solve (its residual, times the timestep, enters qvel at each
  sub-step; ball_in_cup's stiff string limit gives ~2e-4 after one step).
  """
  exact = _dmc_rollout(task, states, actions, repeat, rel_noise=0.0)
  rounded = _dmc_rollout(task, states, actions, repeat, rel_noise=1e-6)
  return exact, 10 * np.abs(exact - rounded) + 1e-3 * (1 + np.abs(exact))


def _dmc_rollout(task, states, actions, repeat, rel_noise):
  """(N_STEP, T, nq + nv + 1) dm_control trajectories from `states` under `actions` (N_STEP, T, A): qpos,
  qvel and the reward summed over the action repeat, after each agent step."""
  env = _dmc_env(task, seed=0)
  rng = np.random.default_rng(0)
  out = []
  for i in range(N_STEP):
    env.reset()
    physics = env.physics
    if task == 'reacher-easy':
      physics.named.model.geom_pos['target'] = states['mocap_pos'][i, 0]
    for k in ('qpos', 'qvel', 'ctrl', 'qacc_warmstart'):
      value = states[k][i]
      getattr(physics.data, k)[:] = value * (1 + rel_noise * rng.standard_normal(value.shape))
    physics.forward()
    traj = []
    for action in actions[i]:
      reward = sum(env.step(action).reward or 0.0 for _ in range(repeat))
      traj.append(np.concatenate([physics.data.qpos, physics.data.qvel, [reward]]))
    out.append(traj)
  return np.asarray(out)


@pytest.mark.parametrize('task', TASKS)
def test_physics_parity(task):
  env, _, step, set_state = compiled(task)
  states, _, _ = dmc_states(task)
  states = {k: v[:N_STEP] for k, v in states.items()}
  n = PARITY_AGENT_STEPS[task]
  actions = np.random.default_rng(3).uniform(-1, 1, (N_STEP, n, env.action_dim))
  expected, tol = _parity_tolerance(task, states, actions, env.action_repeat)
  data, _, _ = set_state(**{k: jnp.asarray(np.concatenate(
      [v, np.zeros((N_STATES - N_STEP,) + v.shape[1:])]), jnp.float32) for k, v in states.items()})
  data = jax.tree.map(lambda x: x[:N_STEP], data)
  state = jax.tree.map(lambda x: x[:N_STEP], reset_batch(task)).replace(data=data)
  errors = []
  for t in range(n):
    state = step(state.replace(step=jnp.zeros_like(state.step)), jnp.asarray(actions[:, t],
                                                                               jnp.float32))
    # The reward (summed over the repeat) is checked like a state coordinate.
    ours = np.concatenate([np.asarray(state.data.qpos), np.asarray(state.data.qvel),
                           np.asarray(state.reward)[:, None]], axis=-1)
    errors.append(np.abs(ours - expected[:, t]))
    bad = errors[-1] > tol[:, t]
    assert not np.any(bad), (task, t, errors[-1][bad], tol[:, t][bad])
  errors = np.asarray(errors)
  print(f'{task}: max |qpos,qvel error| over {n * env.action_repeat} env steps '
        f'{np.max(errors[..., :-1]):.2e}, max |reward error| {np.max(errors[..., -1]):.2e}')
