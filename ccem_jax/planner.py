"""The CCEM / TD-MPC planner: CEM over latent action sequences, one jitted pure function.

`make_planner(config, nets, *, train)` returns a `Planner` of pure functions. One plan step (TD-MPC's
`plan`, paper §III.B and Algorithm 1):

  1. z_0 = h(obs); roll the policy out once, `num_pi_trajs` trajectories with clipped noise.
  2. mean_0 = last step's mean shifted by one (last entry 0), or 0 at the episode's first step;
     std_0 = max_std.
  3. `iterations` times (a `lax.scan`): draw `num_samples` sequences clip(mean + std * eps, -1, 1),
     add the policy trajectories, score each (the score named by `config.planner`), keep the
     `num_elites` best (`lax.top_k`), weight them w = softmax(temperature * (v - max v)), and set
     mean = momentum * mean + (1 - momentum) * sum_k w_k a_k,
     std = clip(sqrt(sum_k w_k (a_k - new mean)^2), min_std(step), max_std).
  4. Execute the first action of one elite drawn with probability w, plus N(0, std[0]^2) noise in
     training, clamped to [-1, 1]. In training the first `seed_steps` agent steps act uniformly at random.

Every array has the full horizon H_max = `config.horizon`; the horizon h <= H_max of the episode
(`horizon_schedule`) only masks, so nothing retraces as h grows. Entries t >= h of mean and std hold
the prior (0, max_std), and the random draws of step t do not depend on H_max, so a planner with
H_max > h acts exactly like one with H_max = h.

Scores of ONE action sequence (vmapped over samples by the planner), with gamma = `config.discount`,
z_{t+1} = d(z_t, a_t) and the terminal action a_h = clip(pi(z_h) + noise, -1, 1):

  ccem    Eq. 10:           sum_{t<h} gamma^t minQ(z_t, a_t) + gamma^h minQ(z_h, a_h)
  values  (sum of Q):       the same formula; Q is trained without the intrinsic reward (the agent's
                            business), so here it equals ccem
  tdmpc   (TD-MPC):         sum_{t<h} gamma^t R(z_t, a_t) + gamma^h minQ(z_h, a_h)
  rewards (sum of rewards): sum_{t<h} gamma^t R(z_t, a_t) + gamma^h R(z_h, a_h)

The paper writes these sums up to H inclusive with a_H = pi(z_H): that is the terminal term above. As in
TD-MPC's `estimate_value`, the planner draws the terminal noise with `policy_noise_std` (clipped at
`policy_noise_clip`) for every sample of every iteration; `Planner.score` uses no terminal noise, so
that a score is a deterministic function of (params, z_0, actions, h) for the differentiable planner.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
from jax import lax

from ccem_jax.config import Config
from ccem_jax.networks import Networks, Params, policy_action


@flax.struct.dataclass
class PlannerState:
  """What one environment's planner carries from one step to the next.

  mean:    (H_max, A) float32 CEM mean after the last plan step (warm start); 0 for t >= horizon
  horizon: ()         int32   planning horizon h of this episode, 1 <= h <= H_max
  std:     (A,)       float32 std of the first action after the last CEM iteration (logged)
  t0:      ()         bool    whether the next plan step is the first of the episode (no warm start)
  """
  mean: chex.Array
  horizon: chex.Array
  std: chex.Array
  t0: chex.Array


@flax.struct.dataclass
class CEMResult:
  """The outcome of the CEM iterations of one plan step (K = num_elites).

  mean:          (H_max, A) momentum mean after the last iteration (the next warm start)
  std:           (H_max, A) clamped std of the last iteration's elites
  elite_actions: (K, H_max, A) elites of the last iteration
  elite_scores:  (K,) their scores, best first
  elite_weights: (K,) softmax(temperature * (v - max v)), sums to 1
  """
  mean: chex.Array
  std: chex.Array
  elite_actions: chex.Array
  elite_scores: chex.Array
  elite_weights: chex.Array


class Planner(NamedTuple):
  """Pure functions of one environment; vmap them over environments and seeds.

  init(step) -> PlannerState                          state of a new episode starting at `step`
  reset(pstate, step) -> PlannerState                 episode start: zero the mean, fix the horizon
  plan(params, pstate, obs, key, step) -> (action (A,), PlannerState)
  optimize(params, pstate, z_0, key, step) -> CEMResult   the CEM iterations from latent z_0 (L,)
  score(params, z_0, actions (H_max, A), horizon) -> ()   config.planner's score, no terminal noise
  """
  init: Callable[..., PlannerState]
  reset: Callable[..., PlannerState]
  plan: Callable[..., tuple[chex.Array, PlannerState]]
  optimize: Callable[..., CEMResult]
  score: Callable[..., chex.Array]


# ------------------------------------------------------------------------------------ schedules
def horizon_schedule(config: Config, step: chex.Numeric) -> chex.Array:
  """TD-MPC's int(min(H, linear(1, H, horizon_schedule_steps)(step))), in exact integer arithmetic.

  step: () int agent step. Returns () int32 in [1, config.horizon].
  """
  step = jnp.asarray(step, jnp.int32)
  if config.horizon_schedule_steps == 0:
    return jnp.full((), config.horizon, jnp.int32)
  progress = jnp.clip(step, 0, config.horizon_schedule_steps)
  return 1 + (config.horizon - 1) * progress // config.horizon_schedule_steps


def min_std_schedule(config: Config, step: chex.Numeric) -> chex.Array:
  """Lower std clamp: linear from min_std_start to min_std_end over std_schedule_steps. () float32."""
  step = jnp.asarray(step, jnp.float32)
  if config.std_schedule_steps == 0:
    return jnp.full((), config.min_std_end, jnp.float32)
  mix = jnp.clip(step / config.std_schedule_steps, 0.0, 1.0)
  return (1.0 - mix) * config.min_std_start + mix * config.min_std_end


def warm_start_mean(pstate: PlannerState) -> chex.Array:
  """Last step's mean shifted by one with a 0 appended (TD-MPC); zeros if `pstate.t0`.

  Entry t is mean[t + 1] for t < h - 1 and 0 from t = h - 1 on. Returns (H_max, A).
  """
  shifted = jnp.concatenate([pstate.mean[1:], jnp.zeros_like(pstate.mean[:1])], axis=0)
  kept = (jnp.arange(pstate.mean.shape[0]) + 1 < pstate.horizon)[:, None]
  return jnp.where(kept & ~pstate.t0, shifted, 0.0)


# ------------------------------------------------------------------------------------ scores
def _min_q(nets: Networks, params: Params, z: chex.Array, a: chex.Array) -> chex.Array:
  return jnp.minimum(*nets.q(params, z, a))


def _discounted_score(step_value: Callable, terminal_value: Callable, nets: Networks,
                      params: Params, z_0: chex.Array, actions: chex.Array, horizon: chex.Array,
                      terminal_noise: chex.Array, discount: float) -> chex.Array:
  """sum_{t<h} gamma^t step_value(z_t, a_t) + gamma^h terminal_value(z_h, clip(pi(z_h) + noise)).

  z_0: (L,); actions: (H_max, A); horizon: () int, 1 <= h <= H_max; terminal_noise: (A,).
  The model is rolled over all H_max steps (fixed shapes); steps t >= h are masked with `where`.
  """
  chex.assert_rank([z_0, actions, horizon, terminal_noise], [1, 2, 0, 1])
  horizon_max = actions.shape[0]

  def step(carry, inputs):
    z_t, z_h = carry
    t, a_t = inputs
    z_h = jnp.where(t == horizon, z_t, z_h)
    return (nets.next(params, z_t, a_t), z_h), step_value(params, z_t, a_t)

  (z_last, z_h), values = lax.scan(step, (z_0, z_0), (jnp.arange(horizon_max), actions))
  z_h = jnp.where(horizon == horizon_max, z_last, z_h)
  a_h = jnp.clip(nets.pi_mean(params, z_h) + terminal_noise, -1.0, 1.0)
  t = jnp.arange(horizon_max)
  running = jnp.sum(jnp.where(t < horizon, discount ** t * values, 0.0))
  return running + discount ** horizon * terminal_value(params, z_h, a_h)


def ccem_score(nets: Networks, params: Params, z_0: chex.Array, actions: chex.Array,
               horizon: chex.Array, terminal_noise: chex.Array, discount: float) -> chex.Array:
  """Eq. 10: sum_{t<h} gamma^t minQ(z_t, a_t) + gamma^h minQ(z_h, a_h), a_h = pi(z_h) (+ noise).

  Q is trained with the intrinsic reward (Eq. 4), which makes this score curious.
  z_0: (L,); actions: (H_max, A); horizon: () int; terminal_noise: (A,). Returns () float.
  """
  min_q = lambda p, z, a: _min_q(nets, p, z, a)
  return _discounted_score(min_q, min_q, nets, params, z_0, actions, horizon, terminal_noise,
                           discount)


def values_score(nets: Networks, params: Params, z_0: chex.Array, actions: chex.Array,
                 horizon: chex.Array, terminal_noise: chex.Array, discount: float) -> chex.Array:
  """Sum of Q values (§III.B ablation): the formula of Eq. 10 with Q trained on r^e only.

  sum_{t<h} gamma^t minQ(z_t, a_t) + gamma^h minQ(z_h, a_h). Shapes as `ccem_score`.
  """
  min_q = lambda p, z, a: _min_q(nets, p, z, a)
  return _discounted_score(min_q, min_q, nets, params, z_0, actions, horizon, terminal_noise,
                           discount)


def tdmpc_score(nets: Networks, params: Params, z_0: chex.Array, actions: chex.Array,
                horizon: chex.Array, terminal_noise: chex.Array, discount: float) -> chex.Array:
  """TD-MPC's score (§III.B): sum_{t<h} gamma^t R(z_t, a_t) + gamma^h minQ(z_h, a_h).

  Shapes as `ccem_score`.
  """
  min_q = lambda p, z, a: _min_q(nets, p, z, a)
  return _discounted_score(nets.reward, min_q, nets, params, z_0, actions, horizon,
                           terminal_noise, discount)


def rewards_score(nets: Networks, params: Params, z_0: chex.Array, actions: chex.Array,
                  horizon: chex.Array, terminal_noise: chex.Array, discount: float) -> chex.Array:
  """Sum of rewards (§III.B ablation): sum_{t<h} gamma^t R(z_t, a_t) + gamma^h R(z_h, a_h).

  Shapes as `ccem_score`.
  """
  return _discounted_score(nets.reward, nets.reward, nets, params, z_0, actions, horizon,
                           terminal_noise, discount)


SCORES: dict[str, Callable[..., chex.Array]] = {
    'ccem': ccem_score,
    'values': values_score,
    'tdmpc': tdmpc_score,
    'rewards': rewards_score,
}


# ------------------------------------------------------------------------------------ planner
def _normal_per_step(key: chex.PRNGKey, horizon_max: int, shape: tuple[int, ...]) -> chex.Array:
  """N(0, 1) draws of shape (*shape[:1], H_max, *shape[1:]); step t's draw is the same for any H_max."""
  keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(horizon_max))
  return jax.vmap(lambda k: jax.random.normal(k, shape), out_axes=1)(keys)


def make_planner(config: Config, nets: Networks, *, train: bool) -> Planner:
  """Builds the planner of `config.planner` over `nets`; `train` adds exploration noise and seeding.

  Only the `Networks` interface is used (encode, next, reward, q, pi_mean), so any model with that
  interface can be planned over.
  """
  horizon_max, action_dim = config.horizon, nets.action_dim
  num_samples, num_pi = config.num_samples, config.num_pi_trajs
  score_fn = SCORES[config.planner]

  def score(params, z_0, actions, horizon):
    """config.planner's score of ONE sequence, noise-free terminal action. z_0: (L,); actions:
    (H_max, A); horizon: () int. Returns () float, differentiable in params, z_0 and actions."""
    chex.assert_shape(actions, (horizon_max, action_dim))
    return score_fn(nets, params, z_0, actions, horizon, jnp.zeros((action_dim,), actions.dtype),
                    config.discount)

  def init(step):
    """The state of an episode starting at agent step `step` (() int)."""
    return PlannerState(mean=jnp.zeros((horizon_max, action_dim)),
                        horizon=horizon_schedule(config, step),
                        std=config.max_std * jnp.ones((action_dim,)),
                        t0=jnp.ones((), bool))

  def reset(pstate, step):
    """Episode start at `step`: zero the warm-start mean, fix the horizon, re-arm t0."""
    return pstate.replace(mean=jnp.zeros_like(pstate.mean), horizon=horizon_schedule(config, step),
                          t0=jnp.ones((), bool))

  def policy_trajectories(params, z_0, key):
    """num_pi rollouts of pi(z, policy_noise_std) from z_0: (num_pi, H_max, A)."""
    keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(horizon_max))

    def step(z_t, key_t):
      a_t = policy_action(nets, params, z_t, config.policy_noise_std, config.policy_noise_clip,
                          key_t)
      return nets.next(params, z_t, a_t), a_t

    z = jnp.broadcast_to(z_0, (num_pi,) + z_0.shape)
    _, actions = lax.scan(step, z, keys)
    return jnp.swapaxes(actions, 0, 1)

  def optimize(params, pstate, z_0, key, step):
    """The CEM iterations from latent z_0 (L,), warm-started from `pstate`; step: () int32.

    Differentiable in params (through the elite weights and the policy trajectories) wherever the
    elite sets do not change. Returns a CEMResult.
    """
    chex.assert_rank([z_0, step], [1, 0])
    chex.assert_shape(pstate.mean, (horizon_max, action_dim))
    key_pi, key_iterations = jax.random.split(key)
    min_std = min_std_schedule(config, step)
    in_horizon = (jnp.arange(horizon_max) < pstate.horizon)[:, None]
    pi_actions = policy_trajectories(params, z_0, key_pi) if num_pi > 0 else None

    def iteration(carry, key_iteration):
      mean, std = carry.mean, carry.std
      key_samples, key_terminal = jax.random.split(key_iteration)
      eps = _normal_per_step(key_samples, horizon_max, (num_samples, action_dim))
      actions = jnp.clip(mean + std * eps, -1.0, 1.0)
      if pi_actions is not None:
        actions = jnp.concatenate([actions, pi_actions], axis=0)
      terminal_noise = jnp.clip(
          config.policy_noise_std * jax.random.normal(key_terminal, (actions.shape[0], action_dim)),
          -config.policy_noise_clip, config.policy_noise_clip)
      scores = jax.vmap(score_fn, in_axes=(None, None, None, 0, None, 0, None))(
          nets, params, z_0, actions, pstate.horizon, terminal_noise, config.discount)
      scores = jnp.nan_to_num(scores, nan=0.0)  # As TD-MPC: a diverged model must not win.
      elite_scores, elite_idx = lax.top_k(scores, config.num_elites)
      elite_actions = actions[elite_idx]
      weights = jax.nn.softmax(config.temperature * (elite_scores - elite_scores[0]))
      new_mean = jnp.einsum('k,kha->ha', weights, elite_actions)
      new_var = jnp.einsum('k,kha->ha', weights, (elite_actions - new_mean) ** 2)
      new_std = jnp.clip(jnp.sqrt(new_var), min_std, config.max_std)
      mean = config.momentum * mean + (1.0 - config.momentum) * new_mean
      result = CEMResult(mean=jnp.where(in_horizon, mean, 0.0),
                         std=jnp.where(in_horizon, new_std, config.max_std),
                         elite_actions=elite_actions, elite_scores=elite_scores,
                         elite_weights=weights)
      return result, None

    mean_0 = warm_start_mean(pstate)
    first = CEMResult(mean=mean_0, std=jnp.full_like(mean_0, config.max_std),
                      elite_actions=jnp.zeros((config.num_elites,) + mean_0.shape, mean_0.dtype),
                      elite_scores=jnp.zeros((config.num_elites,), mean_0.dtype),
                      elite_weights=jnp.zeros((config.num_elites,), mean_0.dtype))
    result, _ = lax.scan(iteration, first, jax.random.split(key_iterations, config.iterations))
    return result

  def plan(params, pstate, obs, key, step):
    """One action for ONE observation; the key is split into (key_cem, key_select, key_noise, key_seed).

    obs: (84, 84, 9) uint8 or (D,) float32; step: () int32 agent step. Returns (A,) in [-1, 1].
    """
    step = jnp.asarray(step, jnp.int32)
    chex.assert_rank([obs, step], [{1, 3}, 0])
    chex.assert_shape(pstate.mean, (horizon_max, action_dim))
    key_cem, key_select, key_noise, key_seed = jax.random.split(key, 4)

    def planned_action(_):
      z_0 = nets.encode(params['encoder'], obs)
      result = optimize(params, pstate, z_0, key_cem, step)
      choice = jax.random.categorical(key_select, jnp.log(result.elite_weights))
      action, std_0 = result.elite_actions[choice, 0], result.std[0]
      if train:
        action = action + std_0 * jax.random.normal(key_noise, action.shape)
      action = jnp.clip(action, -1.0, 1.0)
      return action, pstate.replace(mean=result.mean, std=std_0, t0=jnp.zeros((), bool))

    def seed_action(_):
      action = jax.random.uniform(key_seed, (action_dim,), pstate.mean.dtype, -1.0, 1.0)
      return action, pstate.replace(t0=jnp.zeros((), bool))

    if not train:
      return planned_action(None)
    # A cond on `step`: a real branch while `step` is unbatched (the seed phase skips the planner).
    return lax.cond(step < config.seed_steps, seed_action, planned_action, None)

  return Planner(init=init, reset=reset, plan=plan, optimize=optimize, score=score)
