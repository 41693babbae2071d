"""Each loss of ccem_jax/losses.py on tiny cases worked by hand, jitted, unjitted and vmapped."""
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import parameterized

from ccem_jax import losses as L


class InverseLossTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(('sum', 4.25), ('mean', 2.125))
  def test_eq2(self, reduction, expected):
    # (0.5 - 0)^2 + (-1 - 1)^2 = 0.25 + 4.
    fn = self.variant(lambda ap, a: L.inverse_loss(ap, a, reduction))
    np.testing.assert_allclose(fn(jnp.array([0.5, -1.0]), jnp.array([0.0, 1.0])), expected)

  def test_eq2_vmapped_and_eq9(self):
    a_pred = jnp.array([[1.0, 0.0], [0.0, 0.0], [2.0, 2.0]])
    a = jnp.zeros((3, 2))
    per_step = jax.vmap(lambda ap, x: L.inverse_loss(ap, x, 'sum'))(a_pred, a)
    np.testing.assert_allclose(per_step, [1.0, 0.0, 8.0])
    np.testing.assert_allclose(L.inverse_objective(per_step), 9.0)  # Eq. 9: no temporal weight.


class IntrinsicRewardTest(chex.TestCase):
  # Three transitions with z_{t+1} = 0 and predictions [1, 0], [1, 2], [3, 4]: squared errors 1, 5,
  # 25 (L2 norms 1, sqrt 5, 5); extrinsic rewards 0.5, 2.0, 1.5.
  z_pred = jnp.array([[1.0, 0.0], [1.0, 2.0], [3.0, 4.0]])
  z_next = jnp.zeros((3, 2))
  r_e = jnp.array([0.5, 2.0, 1.5])

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(('squared', [1.0, 5.0, 25.0]), ('l2', [1.0, math.sqrt(5.0), 5.0]))
  def test_prediction_error(self, norm, expected):
    fn = self.variant(jax.vmap(lambda p, z: L.prediction_error(p, z, norm)))
    np.testing.assert_allclose(fn(self.z_pred, self.z_next), expected, rtol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq3_maxima_raised_before_normalising(self):
    error = jnp.array([1.0, 5.0, 25.0])
    max_e, max_i = self.variant(L.update_maxima)(jnp.float32(1.0), jnp.float32(1e-6), self.r_e,
                                                 error)
    np.testing.assert_allclose([max_e, max_i], [2.0, 25.0])
    # C = 0.2, E_t = 0: r_i = 0.2 * err * 2 / 25 = 0.016 * err.
    fn = self.variant(jax.vmap(
        lambda e: L.intrinsic_reward(e, max_e, max_i, jnp.int32(0), weight=0.2, decay=1e-5)))
    np.testing.assert_allclose(fn(error), [0.016, 0.08, 0.4], rtol=1e-6)
    # E_t = 1e5, alpha = 1e-5: one more factor e^-1; 0.2 * e^-1 * 2 / 25 = 0.005886071.
    r = L.intrinsic_reward(jnp.float32(1.0), max_e, max_i, jnp.int32(100_000), 0.2, 1e-5)
    np.testing.assert_allclose(r, 0.005886071, rtol=1e-6)

  def test_maxima_never_decrease(self):
    max_e, max_i = L.update_maxima(jnp.float32(3.0), jnp.float32(30.0), self.r_e,
                                   jnp.array([1.0, 5.0, 25.0]))
    np.testing.assert_allclose([max_e, max_i], [3.0, 30.0])


class TOLDLossesTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq4_target_with_and_without_intrinsic(self):
    fn = self.variant(lambda ri: L.td_target(jnp.float32(0.5), ri, jnp.float32(2.0),
                                             jnp.float32(4.0), discount=0.9))
    np.testing.assert_allclose(fn(jnp.float32(0.25)), 0.5 + 0.25 + 0.9 * 2.0)  # min(2, 4) = 2.
    np.testing.assert_allclose(fn(jnp.float32(0.0)), 0.5 + 0.9 * 2.0)

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq4_value_loss_and_priority(self):
    q1, q2, y = jnp.float32(1.0), jnp.float32(3.5), jnp.float32(2.0)
    np.testing.assert_allclose(self.variant(L.value_loss)(q1, q2, y), 1.0 + 2.25)
    np.testing.assert_allclose(self.variant(L.td_error)(q1, q2, y), 1.0 + 1.5)

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq5_eq6(self):
    np.testing.assert_allclose(self.variant(L.policy_loss)(jnp.float32(1.5), jnp.float32(-0.5)),
                               0.5)
    np.testing.assert_allclose(self.variant(L.reward_loss)(jnp.float32(0.3), jnp.float32(1.0)),
                               0.49, rtol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(('mean', 5.0), ('sum', 20.0))
  def test_eq7(self, reduction, expected):
    # Squares 0, 4, 0, 16.
    fn = self.variant(lambda z, zt: L.consistency_loss(z, zt, reduction))
    np.testing.assert_allclose(fn(jnp.array([1.0, 2.0, 3.0, 4.0]), jnp.array([1.0, 0.0, 3.0, 0.0])),
                               expected)

  def test_eq5_eq6_vmapped(self):
    np.testing.assert_allclose(jax.vmap(L.policy_loss)(jnp.array([1.0, -2.0]), jnp.array([0.0, 3.0])),
                               [0.0, 2.0])
    np.testing.assert_allclose(jax.vmap(L.reward_loss)(jnp.array([1.0, 0.0]), jnp.array([0.0, 2.0])),
                               [1.0, 4.0])

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq8(self):
    # H = 2, lambda = 0.5, c = (0.1, 0.5, 2): step 0 = 0.1 + 1 + 1 = 2.1, step 1 = 0.2 + 2 + 2 = 4.2;
    # model = 2.1 + 0.5 * 4.2 = 4.2; policy = 1 + 0.5 * 2 + 0.25 * 4 = 3.
    fn = self.variant(lambda v, r, c, p: L.told_objective(
        v, r, c, p, rho=0.5, value_coef=0.1, reward_coef=0.5, consistency_coef=2.0))
    model, policy = fn(jnp.array([1.0, 2.0]), jnp.array([2.0, 4.0]), jnp.array([0.5, 1.0]),
                       jnp.array([1.0, 2.0, 4.0]))
    np.testing.assert_allclose([model, policy], [4.2, 3.0], rtol=1e-6)

  def test_eq8_vmapped_over_batch(self):
    value = jnp.array([[1.0, 0.0], [2.0, 0.0]])  # (H=2, B=2)
    zeros = jnp.zeros((2, 2))
    model, policy = jax.vmap(
        lambda v, r, c, p: L.told_objective(v, r, c, p, rho=0.5, value_coef=1.0, reward_coef=1.0,
                                            consistency_coef=1.0),
        in_axes=1)(value, zeros, zeros, jnp.zeros((3, 2)))
    np.testing.assert_allclose(model, [2.0, 0.0])
    np.testing.assert_allclose(policy, [0.0, 0.0])


class InfoNCETest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq11_two_samples_by_hand(self):
    # L = F = 1. Queries c(z, u)^T W with W = [[1], [2]]: [1, 0] -> 1, [0, 1] -> 2. Keys 1, -1:
    # logits [[1, -1], [2, -2]]. Row 0: log(1 + e^-2) = 0.126928; row 1: log(1 + e^4) = 4.018150.
    z = jnp.array([[1.0], [0.0]])
    u = jnp.array([[0.0], [1.0]])
    w = jnp.array([[1.0], [2.0]])
    keys = jnp.array([[1.0], [-1.0]])
    loss = self.variant(L.temporal_infonce)(z, u, w, keys)
    np.testing.assert_allclose(loss, (0.1269280 + 4.0181499) / 2, rtol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_eq11_zero_w_is_log_batch(self):
    # W is zero at init: every logit is 0 and the loss is log B for B = 3.
    key_z, key_u, key_k = jax.random.split(jax.random.PRNGKey(0), 3)
    loss = self.variant(L.temporal_infonce)(jax.random.normal(key_z, (3, 4)),
                                            jax.random.normal(key_u, (3, 2)), jnp.zeros((6, 4)),
                                            jax.random.normal(key_k, (3, 4)))
    np.testing.assert_allclose(loss, math.log(3.0), rtol=1e-6)

  def test_eq11_positive_on_diagonal_is_lower(self):
    # Keys equal to the queries (W = [I; 0]) score the positive highest: loss < log B.
    z = jnp.eye(3)
    w = jnp.concatenate([jnp.eye(3), jnp.zeros((1, 3))], axis=0)
    loss = L.temporal_infonce(z, jnp.zeros((3, 1)), 5.0 * w, z)
    # Row i: logits 5 on the diagonal, 0 elsewhere: -log(e^5 / (e^5 + 2)).
    np.testing.assert_allclose(loss, math.log(1 + 2 * math.exp(-5.0)), rtol=1e-6)


if __name__ == '__main__':
  from absl.testing import absltest
  absltest.main()
