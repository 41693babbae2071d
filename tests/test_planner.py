"""Tests of the CEM planner on fake `Networks` whose optimum and scores are known by hand."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ccem_jax import planner as planner_lib
from ccem_jax.config import Config
from ccem_jax.networks import Networks

# ------------------------------------------------------------------------------------ toy model
# Latent z = [x (2), one-hot time (H+1)]; z' = [x + a, time + 1]. Reward and Q are peaked at
# different known action sequences, the policy points elsewhere, and the terminal terms do not
# depend on the actions, so the best sequence is R_TARGET[:h] for the reward scores and Q_TARGET[:h]
# for the Q scores.
H = 5
A = 2
Q_TARGET = np.array([[0.5, -0.3], [-0.6, 0.2], [0.1, 0.7], [-0.4, -0.5], [0.3, 0.0], [0.0, 0.0]])
R_TARGET = np.array([[-0.2, 0.4], [0.3, -0.5], [0.6, 0.1], [0.2, 0.3], [-0.5, 0.6], [0.0, 0.0]])
PI_TARGET = np.zeros((H + 1, A))


def toy_networks(trace_counter=None):
  """A `Networks` with the peaked toy model; `trace_counter` (a list) counts traces of encode."""

  def target(table, z):
    return jnp.einsum('...h,ha->...a', z[..., A:], table)

  def peaked(table, z, a):
    return -jnp.sum((a - target(table, z)) ** 2, axis=-1)

  def encode(encoder_params, obs):
    del encoder_params
    if trace_counter is not None:
      trace_counter.append(1)
    return obs

  def next_(params, z, a):
    del params
    return jnp.concatenate([z[..., :A] + a, jnp.roll(z[..., A:], 1, axis=-1)], axis=-1)

  def reward(params, z, a):
    return peaked(params['r_target'], z, a)

  def q(params, z, a):
    q1 = peaked(params['q_target'], z, a)
    return q1, q1 + 1.0

  def pi_mean(params, z):
    return jnp.tanh(target(params['pi_target'], z))

  def unused(*args):
    raise NotImplementedError('not used by the planner')

  return Networks(init=unused, encode=encode, next=next_, reward=reward, q=q, pi_mean=pi_mean,
                  inverse=unused, action_features=unused, latent_dim=A + H + 1, action_dim=A)


def toy_params(dtype=jnp.float32):
  return {'encoder': {}, 'q_target': jnp.asarray(Q_TARGET, dtype),
          'r_target': jnp.asarray(R_TARGET, dtype), 'pi_target': jnp.asarray(PI_TARGET, dtype)}


def toy_obs(dtype=jnp.float32):
  return jnp.zeros(A + H + 1, dtype).at[A].set(1.0)


def toy_config(**overrides):
  # step 30_000 is past both schedules: horizon 5, min std 0.05.
  return Config(obs='state', **{'seed_steps': 125, **overrides})


def small_config(**overrides):
  """Fewer samples (64 + 3 policy trajectories, 8 elites, 3 iterations) for the mechanics tests."""
  return toy_config(**{'num_samples': 64, 'num_elites': 8, 'iterations': 3, **overrides})


TRACES = []  # One entry per trace of the small planners' encode.


@functools.lru_cache(maxsize=None)
def small_planner(train, horizon=H):
  """(planner, jitted plan, jitted optimize) of `small_config`, compiled once for all tests."""
  nets = toy_networks(TRACES)
  planner = planner_lib.make_planner(small_config(horizon=horizon), nets, train=train)
  return planner, jax.jit(planner.plan), jax.jit(planner.optimize)


LATE = 30_000

# ------------------------------------------------------------------------------------ linear model
# 1-D z and a: z' = z + a, R = z + 2a, Q1 = z - a, Q2 = 1.2 - a, pi(z) = 0.5 z, gamma = 0.5.
# z_0 = 1, a = (0.5, -0.25): z_1 = 1.5, z_2 = 1.25.
#   R_0 = 2, R_1 = 1, minQ_0 = min(0.5, 0.7) = 0.5, minQ_1 = min(1.75, 1.45) = 1.45.
#   h = 2: a_2 = pi(1.25) = 0.625, minQ(z_2, a_2) = min(0.625, 0.575) = 0.575, R(z_2, a_2) = 2.5.
#   h = 1: a_1 = pi(1.5) = 0.75, minQ(z_1, a_1) = min(0.75, 0.45) = 0.45, R(z_1, a_1) = 3.
HAND_SCORES = {
    # h: 2 -> 0.5 + 0.5 * 1.45 + 0.25 * 0.575;  h: 1 -> 0.5 + 0.5 * 0.45
    'ccem': {2: 1.36875, 1: 0.725},
    'values': {2: 1.36875, 1: 0.725},
    # h: 2 -> 2 + 0.5 * 1 + 0.25 * 0.575;  h: 1 -> 2 + 0.5 * 0.45
    'tdmpc': {2: 2.64375, 1: 2.225},
    # h: 2 -> 2 + 0.5 * 1 + 0.25 * 2.5;  h: 1 -> 2 + 0.5 * 3
    'rewards': {2: 3.125, 1: 3.5},
}


def linear_networks():
  def encode(encoder_params, obs):
    del encoder_params
    return obs

  def next_(params, z, a):
    return params['d_z'] * z + params['d_a'] * a

  def reward(params, z, a):
    return (params['r_z'] * z + params['r_a'] * a)[..., 0]

  def q(params, z, a):
    return (z - a)[..., 0], (params['q2_bias'] - a)[..., 0]

  def pi_mean(params, z):
    return params['pi'] * z

  return Networks(init=None, encode=encode, next=next_, reward=reward, q=q, pi_mean=pi_mean,
                  inverse=None, action_features=None, latent_dim=1, action_dim=1)


def linear_params(dtype=jnp.float32):
  values = {'d_z': 1.0, 'd_a': 1.0, 'r_z': 1.0, 'r_a': 2.0, 'q2_bias': 1.2, 'pi': 0.5}
  return {'encoder': {}, **{k: jnp.asarray(v, dtype) for k, v in values.items()}}


LINEAR_Z0 = jnp.array([1.0])
LINEAR_ACTIONS = jnp.array([[0.5], [-0.25]])


# ------------------------------------------------------------------------------------ scores
@pytest.mark.parametrize('name', planner_lib.SCORES)
@pytest.mark.parametrize('horizon', [1, 2])
def test_score_equals_hand_computed_value(name, horizon):
  config = Config(obs='state', planner=name, horizon=2, discount=0.5)
  planner = planner_lib.make_planner(config, linear_networks(), train=False)
  score = jax.jit(planner.score)(linear_params(), LINEAR_Z0, LINEAR_ACTIONS, jnp.int32(horizon))
  np.testing.assert_allclose(score, HAND_SCORES[name][horizon], rtol=1e-6)
  unjitted = planner.score(linear_params(), LINEAR_Z0, LINEAR_ACTIONS, jnp.int32(horizon))
  np.testing.assert_allclose(unjitted, score, rtol=1e-6)


def test_score_ignores_actions_past_horizon():
  score_fn = planner_lib.SCORES['tdmpc']
  changed = LINEAR_ACTIONS.at[1].set(0.9)
  args = (linear_networks(), linear_params(), LINEAR_Z0)
  for actions in (LINEAR_ACTIONS, changed):
    score = score_fn(*args, actions, jnp.int32(1), jnp.zeros(1), 0.5)
    np.testing.assert_allclose(score, HAND_SCORES['tdmpc'][1], rtol=1e-6)
  # With h = 2 the second action counts: R_1 = 1.5 + 1.8 = 3.3, z_2 = 2.4, and the terminal action
  # pi(2.4) = 1.2 is clipped to 1: minQ(2.4, 1) = min(1.4, 0.2) = 0.2.
  score = score_fn(*args, changed, jnp.int32(2), jnp.zeros(1), 0.5)
  np.testing.assert_allclose(score, 2.0 + 0.5 * 3.3 + 0.25 * 0.2, rtol=1e-6)


def test_terminal_noise_is_added_to_policy_action():
  # h = 2, noise 0.1: a_2 = 0.725, minQ(1.25, 0.725) = min(0.525, 0.475); 0.5 + 0.725 + 0.25 * 0.475.
  score = planner_lib.ccem_score(linear_networks(), linear_params(), LINEAR_Z0, LINEAR_ACTIONS,
                                 jnp.int32(2), jnp.array([0.1]), 0.5)
  np.testing.assert_allclose(score, 1.34375, rtol=1e-6)


# ------------------------------------------------------------------------------------ schedules
def test_horizon_and_min_std_schedules():
  config = Config()  # horizon 1 -> 5 and min std 0.5 -> 0.05 over 25k steps.
  horizons = [int(planner_lib.horizon_schedule(config, s)) for s in (0, 6249, 6250, 24999, 25000,
                                                                      10**6)]
  assert horizons == [1, 1, 2, 4, 5, 5]
  stds = [float(planner_lib.min_std_schedule(config, s)) for s in (0, 12_500, 25_000, 10**6)]
  np.testing.assert_allclose(stds, [0.5, 0.275, 0.05, 0.05], rtol=1e-6)


def test_warm_start_shifts_by_one_and_masks():
  mean = jnp.array([[1.0], [2.0], [3.0], [4.0], [5.0]])
  pstate = planner_lib.PlannerState(mean=mean, horizon=jnp.int32(3), std=jnp.ones(1),
                                    t0=jnp.bool_(False))
  # h = 3: entry h-1 = 2 becomes 0 (TD-MPC's appended zero) and t >= h stays masked.
  np.testing.assert_array_equal(planner_lib.warm_start_mean(pstate)[:, 0], [2.0, 3.0, 0, 0, 0])
  full = pstate.replace(horizon=jnp.int32(5))
  np.testing.assert_array_equal(planner_lib.warm_start_mean(full)[:, 0], [2.0, 3.0, 4.0, 5.0, 0])
  np.testing.assert_array_equal(planner_lib.warm_start_mean(pstate.replace(t0=jnp.bool_(True))),
                                jnp.zeros((5, 1)))


# ------------------------------------------------------------------------------------ planning
def test_optimize_starts_from_the_warm_start_mean():
  # With std <= 0.1 the CEM moves little from where it starts, so the start shows in the result.
  config = small_config(max_std=0.1, min_std_start=0.05, min_std_end=0.05)
  planner = planner_lib.make_planner(config, toy_networks(), train=False)
  optimize = jax.jit(planner.optimize)
  previous = jnp.concatenate([jnp.zeros((1, A)), Q_TARGET[:4]])  # Shifted: Q_TARGET[:4], then 0.
  pstate = planner.init(LATE).replace(mean=previous, t0=jnp.bool_(False))
  key, step = jax.random.key(12), jnp.int32(LATE)
  warm = optimize(toy_params(), pstate, toy_obs(), key, step).mean
  cold = optimize(toy_params(), pstate.replace(t0=jnp.bool_(True)), toy_obs(), key, step).mean
  np.testing.assert_allclose(warm[:4], Q_TARGET[:4], atol=0.05)
  assert np.abs(cold[:4] - Q_TARGET[:4]).max() > 0.2


@pytest.mark.parametrize('name', planner_lib.SCORES)
def test_planner_finds_toy_optimum(name):
  planner = planner_lib.make_planner(toy_config(planner=name), toy_networks(), train=False)
  pstate = planner.init(LATE)
  assert int(pstate.horizon) == H
  result = jax.jit(planner.optimize)(toy_params(), pstate, toy_obs(), jax.random.key(0),
                                     jnp.int32(LATE))
  target = R_TARGET if name in ('tdmpc', 'rewards') else Q_TARGET
  np.testing.assert_allclose(result.mean, target[:H], atol=0.05)
  # Elites are sorted, and the weights are softmax(0.5 * (v - max v)).
  assert np.all(np.diff(result.elite_scores) <= 0)
  np.testing.assert_allclose(result.elite_weights,
                             jax.nn.softmax(0.5 * (result.elite_scores - result.elite_scores[0])),
                             rtol=1e-5)


def _is_elite_first_action(action, optimize, params, pstate, key, step):
  """Whether `action` is exactly the first action of one elite of the plan step's CEM."""
  key_cem = jax.random.split(key, 4)[0]  # plan's split: (key_cem, key_select, key_noise, key_seed).
  result = optimize(params, pstate, toy_obs(), key_cem, jnp.int32(step))
  distances = np.abs(np.asarray(result.elite_actions[:, 0]) - np.asarray(action)).max(-1)
  return distances.min() < 1e-6, result


def test_plan_updates_state_and_eval_action_is_an_elite_first_action():
  planner, plan, optimize = small_planner(train=False)
  params, pstate, key = toy_params(), planner.init(LATE), jax.random.key(1)
  action, new_pstate = plan(params, pstate, toy_obs(), key, jnp.int32(LATE))
  is_elite, result = _is_elite_first_action(action, optimize, params, pstate, key, LATE)
  assert is_elite  # No noise in eval mode.
  np.testing.assert_allclose(new_pstate.mean, result.mean, rtol=1e-6)
  np.testing.assert_allclose(new_pstate.std, result.std[0], rtol=1e-6)
  assert not bool(new_pstate.t0) and int(new_pstate.horizon) == H
  again, _ = plan(params, pstate, toy_obs(), key, jnp.int32(LATE))
  np.testing.assert_array_equal(again, action)
  # Eval mode never seeds: at step 10 it plans too.
  early, _ = plan(params, pstate, toy_obs(), key, jnp.int32(10))
  assert _is_elite_first_action(early, optimize, params, pstate, key, 10)[0]
  # Reset zeroes the mean, re-arms t0 and fixes the horizon from the step (2 at step 6250).
  reset = planner.reset(new_pstate, 6250)
  assert bool(reset.t0) and int(reset.horizon) == 2 and not np.any(reset.mean)


def test_train_noise_and_seed_phase():
  train, train_plan, _ = small_planner(train=True)
  _, eval_plan, _ = small_planner(train=False)
  params, pstate, key = toy_params(), train.init(LATE), jax.random.key(2)
  train_action, train_pstate = train_plan(params, pstate, toy_obs(), key, jnp.int32(LATE))
  eval_action, _ = eval_plan(params, pstate, toy_obs(), key, jnp.int32(LATE))
  # Same key: same CEM and elite, plus N(0, std_0^2) noise in training.
  noise = np.asarray(train_action - eval_action)
  assert np.all(np.abs(noise) > 0) and np.all(np.abs(noise) < 5 * np.asarray(train_pstate.std))
  # Seed phase (step < 125) of a batch of envs: uniform in [-1, 1], whatever the observation.
  keys = jax.random.split(jax.random.key(3), 2000)
  batched = jax.jit(jax.vmap(train.plan, in_axes=(None, None, None, 0, 0)))
  actions, pstates = batched(params, pstate, toy_obs(), keys, jnp.full((2000,), 10, jnp.int32))
  actions = np.asarray(actions)
  assert actions.min() >= -1 and actions.max() <= 1
  np.testing.assert_allclose(actions.mean(0), 0.0, atol=0.05)
  np.testing.assert_allclose(actions.std(0), 1 / np.sqrt(3), atol=0.03)
  assert actions.min() < -0.99 and actions.max() > 0.99
  assert not np.any(pstates.t0) and not np.any(pstates.mean)
  # A batched step mixes both branches per env.
  mixed, _ = batched(params, pstate, toy_obs(), jnp.stack([key, key]), jnp.array([10, LATE]))
  np.testing.assert_allclose(mixed[1], train_action, rtol=1e-5)
  assert np.abs(np.asarray(mixed[0]) - np.asarray(train_action)).max() > 1e-3


def test_vmap_over_envs_and_seeds_matches_single_calls():
  planner, plan, _ = small_planner(train=True)
  num_seeds, num_envs = 3, 4
  obs = jnp.stack([toy_obs().at[0].set(0.1 * i) for i in range(num_envs)])
  pstate = jax.vmap(planner.init)(jnp.full((num_envs,), LATE))
  params = jax.tree.map(lambda x: jnp.stack([x + 0.01 * s for s in range(num_seeds)]), toy_params())
  keys = jax.random.split(jax.random.key(4), (num_seeds, num_envs))
  over_envs = jax.vmap(planner.plan, in_axes=(None, 0, 0, 0, None))
  over_seeds = jax.jit(jax.vmap(over_envs, in_axes=(0, None, None, 0, None)))
  actions, pstates = over_seeds(params, pstate, obs, keys, jnp.int32(LATE))
  assert actions.shape == (num_seeds, num_envs, A)
  assert pstates.mean.shape == (num_seeds, num_envs, H, A) and pstates.std.shape == (3, 4, A)
  single_params = jax.tree.map(lambda x: x[2], params)
  single = jax.tree.map(lambda x: x[1], pstate)
  action, one = plan(single_params, single, obs[1], keys[2, 1], jnp.int32(LATE))
  np.testing.assert_allclose(actions[2, 1], action, atol=1e-5)
  np.testing.assert_allclose(pstates.mean[2, 1], one.mean, atol=1e-5)


def test_horizon_mask_matches_a_planner_of_that_horizon():
  """H_max = 5 with h = 1 acts like H_max = 1: steps t >= h change nothing."""
  obs, key = toy_obs(), jax.random.key(5)
  outputs = []
  for horizon_max in (5, 1):
    planner, plan, _ = small_planner(train=True, horizon=horizon_max)
    pstate = planner.init(0).replace(t0=jnp.bool_(False))  # h = 1 at step 0.
    assert int(pstate.horizon) == 1
    outputs.append(plan(toy_params(), pstate, obs, key, jnp.int32(LATE)))
  (action_5, pstate_5), (action_1, pstate_1) = outputs
  np.testing.assert_allclose(action_5, action_1, atol=1e-6)
  np.testing.assert_allclose(pstate_5.std, pstate_1.std, atol=1e-6)
  np.testing.assert_allclose(pstate_5.mean[:1], pstate_1.mean, atol=1e-6)
  np.testing.assert_array_equal(pstate_5.mean[1:], 0.0)
  np.testing.assert_allclose(pstate_1.mean[0], Q_TARGET[0], atol=0.1)


def test_no_retrace_on_new_step_state_or_key():
  planner, plan, _ = small_planner(train=True)
  pstate = planner.init(LATE)
  _, pstate = plan(toy_params(), pstate, toy_obs(), jax.random.key(6), jnp.int32(6000))
  traces = len(TRACES)
  _, pstate = plan(toy_params(), planner.reset(pstate, 7000), toy_obs(), jax.random.key(7),
                   jnp.int32(7000))
  _, _ = plan(toy_params(), pstate, toy_obs(), jax.random.key(8), jnp.int32(50))
  assert len(TRACES) == traces >= 1


# ------------------------------------------------------------------------------------ gradients
def _central_difference(f, params, direction, eps):
  plus = jax.tree.map(lambda p, d: p + eps * d, params, direction)
  minus = jax.tree.map(lambda p, d: p - eps * d, params, direction)
  return (f(plus) - f(minus)) / (2 * eps)


def _random_direction(params, key):
  leaves, treedef = jax.tree.flatten(params)
  keys = jax.random.split(key, len(leaves))
  return jax.tree.unflatten(
      treedef, [jax.random.normal(k, x.shape, x.dtype) for k, x in zip(keys, leaves)])


def test_gradient_of_cem_mean_matches_finite_differences():
  # 'tdmpc' scores with R at the steps and Q at the terminal: both heads get a gradient.
  with jax.enable_x64(True):
    planner = planner_lib.make_planner(small_config(planner='tdmpc'), toy_networks(), train=False)
    pstate = planner.init(LATE)
    weights = jnp.arange(H * A, dtype=jnp.float64).reshape(H, A) / 10.0
    key = jax.random.key(9)

    def objective(params):
      result = planner.optimize(params, pstate, toy_obs(jnp.float64), key, jnp.int32(LATE))
      return jnp.sum(weights * result.mean) + jnp.sum(result.elite_scores)

    params = toy_params(jnp.float64)
    grad = jax.jit(jax.grad(objective))(params)
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grad))
    assert np.abs(np.asarray(grad['r_target'])).max() > 1e-3
    assert np.abs(np.asarray(grad['q_target'])).max() > 1e-3
    objective_jit = jax.jit(objective)
    for i in range(3):
      direction = _random_direction(params, jax.random.key(10 + i))
      analytic = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad),
                                                    jax.tree.leaves(direction)))
      numeric = _central_difference(objective_jit, params, direction, 1e-6)
      np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-6)


def test_gradient_of_score_matches_finite_differences():
  with jax.enable_x64(True):
    config = Config(obs='state', planner='tdmpc', horizon=2, discount=0.5)
    planner = planner_lib.make_planner(config, linear_networks(), train=False)
    params = linear_params(jnp.float64)
    score = lambda p: planner.score(p, LINEAR_Z0.astype(jnp.float64),
                                    LINEAR_ACTIONS.astype(jnp.float64), jnp.int32(2))
    grad = jax.grad(score)(params)
    # By hand: dG/dr_a = a_0 + 0.5 a_1 = 0.375; dG/dr_z = z_0 + 0.5 z_1 = 1.75;
    # dG/dpi = 0.25 * dminQ/da * z_2 = 0.25 * (-1) * 1.25 (the Q2 head is the min at z_2).
    np.testing.assert_allclose(grad['r_a'], 0.375, rtol=1e-9)
    np.testing.assert_allclose(grad['r_z'], 1.75, rtol=1e-9)
    np.testing.assert_allclose(grad['pi'], -0.3125, rtol=1e-9)
    direction = _random_direction(params, jax.random.key(11))
    analytic = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad),
                                                  jax.tree.leaves(direction)))
    np.testing.assert_allclose(analytic, _central_difference(score, params, direction, 1e-6),
                               rtol=1e-7)
