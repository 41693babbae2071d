"""Every loss of the paper (Eqs. 2-9 and 11), one pure function per equation.

Each function is written for one sample (one time step of one slice, or one slice for the sums over
time) and is vmapped by the caller; the InfoNCE loss of Eq. 11 is batch-level by definition and takes
the whole batch. Which parameters a loss may move is the caller's business (stop-gradients live in
ccem_jax/agent.py); these functions are plain arithmetic on arrays.
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


def _squared_error(x: chex.Array, y: chex.Array, reduction: str) -> chex.Array:
  """sum or mean over the last axis of (x - y)^2, for two vectors of the same shape."""
  chex.assert_rank([x, y], 1)
  chex.assert_equal_shape([x, y])
  sq = jnp.square(x - y)
  return jnp.sum(sq) if reduction == 'sum' else jnp.mean(sq)


def inverse_loss(a_pred: chex.Array, a: chex.Array, reduction: str) -> chex.Array:
  """Eq. 2, the ICM inverse-model loss ||a~_t - a_t||^2.

  Args:
    a_pred: (A,) a~_t = I_phi(h(o_t), h(o_{t+1})).
    a: (A,) the action taken.
    reduction: 'sum' over action dimensions (Eq. 2) or 'mean' (the authors' code).
  Returns:
    () loss.
  """
  return _squared_error(a_pred, a, reduction)


def prediction_error(z_pred_tp1: chex.Array, z_tp1: chex.Array, norm: str) -> chex.Array:
  """The unnormalised curiosity of Eq. 3, ||z^_{t+1} - z_{t+1}||^2 with z^_{t+1} = d(z_t, a_t).

  Args:
    z_pred_tp1: (L,) forward-model prediction d_theta(h(o_t), a_t).
    z_tp1: (L,) encoding h(o_{t+1}) of the observation reached.
    norm: 'squared' (Eq. 3) or 'l2' (the authors' code, ||.||_2).
  Returns:
    () error >= 0.
  """
  chex.assert_rank([z_pred_tp1, z_tp1], 1)
  chex.assert_equal_shape([z_pred_tp1, z_tp1])
  sq = jnp.sum(jnp.square(z_pred_tp1 - z_tp1))
  return sq if norm == 'squared' else jnp.sqrt(sq)


def update_maxima(max_extrinsic: chex.Array, max_intrinsic: chex.Array, r_e: chex.Array,
                  error: chex.Array) -> tuple[chex.Array, chex.Array]:
  """The running maxima r_e^max, r_i^max of Eq. 3, raised by the rewards and errors of one batch.

  Batch-level. As in the authors' code, the maxima are raised *before* the batch is normalised, so
  the normalised intrinsic reward never exceeds r_e^max times C e^{-alpha E_t}.

  Args:
    max_extrinsic: () running max of the extrinsic reward.
    max_intrinsic: () running max of the unnormalised error of `prediction_error`.
    r_e: (...) extrinsic rewards of the batch.
    error: (...) prediction errors of the batch.
  Returns:
    (max_extrinsic, max_intrinsic), each ().
  """
  chex.assert_rank([max_extrinsic, max_intrinsic], 0)
  return (jnp.maximum(max_extrinsic, jnp.max(r_e)), jnp.maximum(max_intrinsic, jnp.max(error)))


def intrinsic_reward(error: chex.Array, max_extrinsic: chex.Array, max_intrinsic: chex.Array,
                     clock: chex.Array, weight: float, decay: float) -> chex.Array:
  """Eq. 3, r^i_t = C e^{-alpha E_t} ||z^_{t+1} - z_{t+1}||^2 (r_e^max / r_i^max).

  Args:
    error: () the norm of `prediction_error`.
    max_extrinsic: () r_e^max.
    max_intrinsic: () r_i^max (> 0).
    clock: () E_t, environment steps (Eq. 3) or update steps (the authors' code).
    weight: C of Table 1.
    decay: alpha.
  Returns:
    () r^i_t. The caller stops its gradient.
  """
  chex.assert_rank([error, max_extrinsic, max_intrinsic, clock], 0)
  scale = weight * jnp.exp(-decay * jnp.asarray(clock, jnp.float32))
  return scale * error * max_extrinsic / max_intrinsic


def td_target(r_e: chex.Array, r_i: chex.Array, q1_tp1: chex.Array, q2_tp1: chex.Array,
              discount: float) -> chex.Array:
  """The target of Eq. 4, r^e_t + r^i_t + gamma min(Q1, Q2)_target(z_{t+1}, pi(z_{t+1})).

  Args:
    r_e: () extrinsic reward.
    r_i: () intrinsic reward of Eq. 3 (0 when the variant has none).
    q1_tp1, q2_tp1: () the two target-Q heads at (z_{t+1}, pi(z_{t+1})); TD-MPC uses their min.
    discount: gamma.
  Returns:
    () target. The caller stops its gradient.
  """
  chex.assert_rank([r_e, r_i, q1_tp1, q2_tp1], 0)
  return r_e + r_i + discount * jnp.minimum(q1_tp1, q2_tp1)


def value_loss(q1: chex.Array, q2: chex.Array, target: chex.Array) -> chex.Array:
  """Eq. 4, ||Q(z_t, a_t) - y_t||^2 summed over both Q heads as in TD-MPC.

  Args:
    q1, q2: () the two online heads at (z_t, a_t).
    target: () y_t of `td_target`.
  Returns:
    () loss.
  """
  chex.assert_rank([q1, q2, target], 0)
  return jnp.square(q1 - target) + jnp.square(q2 - target)


def td_error(q1: chex.Array, q2: chex.Array, target: chex.Array) -> chex.Array:
  """The L1 TD error |Q1 - y| + |Q2 - y| that TD-MPC uses as replay priority.

  Args:
    q1, q2: () the two online heads at (z_t, a_t).
    target: () y_t.
  Returns:
    () error.
  """
  chex.assert_rank([q1, q2, target], 0)
  return jnp.abs(q1 - target) + jnp.abs(q2 - target)


def policy_loss(q1: chex.Array, q2: chex.Array) -> chex.Array:
  """Eq. 5, -Q(z_t, pi(z_t)), with the min of the two heads as TD-MPC.

  The caller passes Q of a detached z_t with frozen Q parameters, so only pi moves.

  Args:
    q1, q2: () the two online heads at (sg z_t, pi(sg z_t)).
  Returns:
    () loss.
  """
  chex.assert_rank([q1, q2], 0)
  return -jnp.minimum(q1, q2)


def reward_loss(r_pred: chex.Array, r_e: chex.Array) -> chex.Array:
  """Eq. 6, ||R(z_t, a_t) - r^e_t||^2.

  Args:
    r_pred: () predicted extrinsic reward.
    r_e: () extrinsic reward.
  Returns:
    () loss.
  """
  chex.assert_rank([r_pred, r_e], 0)
  return jnp.square(r_pred - r_e)


def consistency_loss(z_pred_tp1: chex.Array, z_target_tp1: chex.Array, reduction: str) -> chex.Array:
  """Eq. 7, ||d(z_t, a_t) - h_target(aug o_{t+1})||^2.

  Args:
    z_pred_tp1: (L,) latent of the model rollout.
    z_target_tp1: (L,) target-encoder latent of the augmented next observation.
    reduction: 'mean' over latent dimensions (TD-MPC's code, for which c3 = 2 was tuned) or 'sum'.
  Returns:
    () loss.
  """
  return _squared_error(z_pred_tp1, z_target_tp1, reduction)


def rho_weighted_sum(losses: chex.Array, rho: float) -> chex.Array:
  """sum_t lambda^t losses_t, the temporal weighting of Eq. 8.

  Args:
    losses: (T,) per-step values.
    rho: lambda.
  Returns:
    () weighted sum.
  """
  chex.assert_rank(losses, 1)
  return jnp.sum(rho ** jnp.arange(losses.shape[0]) * losses)


def told_objective(value: chex.Array, reward: chex.Array, consistency: chex.Array,
                   policy: chex.Array, *, rho: float, value_coef: float, reward_coef: float,
                   consistency_coef: float) -> tuple[chex.Array, chex.Array]:
  """Eq. 8, sum_t lambda^t (c1 L^Q_t + c2 L^R_t + c3 L^C_t + L^pi_t) of one slice, in two parts.

  The policy part is returned apart because TD-MPC neither weights it by the replay importance weight
  nor scales it by 1/H, as it does the model part; the caller adds them.

  Args:
    value, reward, consistency: (H,) single-step losses of Eqs. 4, 6, 7 at t = 0..H-1.
    policy: (H+1,) Eq. 5 at every latent z_0..z_H of the rollout (TD-MPC).
    rho: lambda, the temporal weight.
    value_coef, reward_coef, consistency_coef: c1, c2, c3.
  Returns:
    (model, policy): () sum_t lambda^t (c1 L^Q + c2 L^R + c3 L^C) and () sum_t lambda^t L^pi.
  """
  chex.assert_rank([value, reward, consistency, policy], 1)
  chex.assert_equal_shape([value, reward, consistency])
  chex.assert_axis_dimension(policy, 0, value.shape[0] + 1)
  per_step = value_coef * value + reward_coef * reward + consistency_coef * consistency
  return rho_weighted_sum(per_step, rho), rho_weighted_sum(policy, rho)


def inverse_objective(inverse: chex.Array) -> chex.Array:
  """Eq. 9, sum_t L^I_t of one slice (no temporal weight).

  Args:
    inverse: (H,) Eq. 2 at t = 0..H-1.
  Returns:
    () loss.
  """
  chex.assert_rank(inverse, 1)
  return jnp.sum(inverse)


def temporal_infonce(z_t: chex.Array, u_t: chex.Array, w: chex.Array,
                     z_target_tp1: chex.Array) -> chex.Array:
  """Eq. 11, the temporal InfoNCE loss, averaged over a batch.

  The query of sample i is c(z_t, u_t)_i^T W, its positive key the target latent of its own next
  observation and its negatives the keys of the other samples: logits_ij = c_i^T W zbar_j and the
  label of row i is i.

  Args:
    z_t: (B, L) online latents h(aug o_t).
    u_t: (B, F) action features g_psi(a_t).
    w: (L + F, L) the contrastive matrix W.
    z_target_tp1: (B, L) target latents h_target(aug o_{t+1}), the keys.
  Returns:
    () mean over the batch of -log softmax(logits_i)_i.
  """
  chex.assert_rank([z_t, u_t, w, z_target_tp1], 2)
  chex.assert_equal_shape([z_t, z_target_tp1])
  chex.assert_shape(w, (z_t.shape[1] + u_t.shape[1], z_t.shape[1]))
  query = jnp.concatenate([z_t, u_t], axis=-1) @ w
  logits = query @ z_target_tp1.T
  return -jnp.mean(jnp.diagonal(jax.nn.log_softmax(logits, axis=-1)))
