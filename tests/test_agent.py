"""The learner of ccem_jax/agent.py: which parameters each loss moves, learning on a fixed batch,
no retracing, seeds as a vmap, EMA targets, variant switches; and the random-shift augmentation."""
import functools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ccem_jax.agent import make_agent, with_encoder_copies
from ccem_jax.augment import augment, random_shift
from ccem_jax.config import Config
from ccem_jax.networks import SpaceToDepthConv, make_networks, space_to_depth, stride2_kernel_to_depth
from ccem_jax.replay import Batch

H, B, OBS_DIM, ACTION_DIM = 3, 8, 5, 2
TINY = dict(obs='state', latent_dim=8, mlp_dim=32, enc_dim=32, num_channels=4, horizon=H,
            batch_size=B)


def _config(**overrides):
  return Config(**{**TINY, **overrides})


def _batch(key, obs_shape=(OBS_DIM,), horizon=H, batch_size=B):
  key_obs, key_action, key_reward = jax.random.split(key, 3)
  if len(obs_shape) == 3:
    obs = jax.random.randint(key_obs, (horizon + 1, batch_size) + obs_shape, 0, 256).astype(jnp.uint8)
  else:
    obs = jax.random.normal(key_obs, (horizon + 1, batch_size) + obs_shape)
  return Batch(obs=obs,
               action=jax.random.uniform(key_action, (horizon, batch_size, ACTION_DIM),
                                         minval=-1.0, maxval=1.0),
               reward=jax.random.uniform(key_reward, (horizon, batch_size)),
               weights=jnp.ones((batch_size,)),
               indices=jnp.arange(batch_size, dtype=jnp.int32))


TRACES = []  # Shapes seen by the encoder of every agent built by `_agent`, one entry per trace.


@functools.lru_cache(maxsize=None)
def _agent(config, obs_shape=(OBS_DIM,)):
  """One agent (hence one compilation of its update) per config for the whole file; its encoder
  records each trace in TRACES."""
  nets = make_networks(config, obs_shape, ACTION_DIM)
  def encode(p, obs):
    TRACES.append(obs.shape)
    return nets.encode(p, obs)
  return make_agent(config, nets._replace(encode=encode))


@functools.lru_cache(maxsize=None)
def _jitted_losses(config):
  return jax.jit(_agent(config).losses)


def _perturbed(params, key):
  """Params with every leaf (zero last layers and W included) moved off zero, so no gradient
  vanishes by initialisation alone."""
  leaves, treedef = jax.tree.flatten(params)
  keys = jax.random.split(key, len(leaves))
  return jax.tree.unflatten(
      treedef, [x + 0.1 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])


def _moved(grads):
  """Top-level parameter groups with any non-zero gradient."""
  return {name for name, sub in grads.items()
          if any(bool(jnp.any(leaf != 0)) for leaf in jax.tree.leaves(sub))}


ALL = {'encoder', 'dynamics', 'reward', 'q1', 'q2', 'policy', 'inverse', 'action_encoder',
       'contrastive_w'}


@pytest.fixture(scope='module')
def setup():
  config = _config()
  agent = _agent(config)
  state = agent.init(jax.random.PRNGKey(0))
  params = _perturbed(state.params, jax.random.PRNGKey(1))
  return config, agent, state, params, _batch(jax.random.PRNGKey(2))


COMPONENTS = ('policy_loss', 'inverse_loss', 'contrastive_loss', 'consistency_loss', 'reward_loss',
              'value_loss', 'intrinsic_reward_mean', 'total')


@pytest.fixture(scope='module')
def component_grads(setup):
  """{component: grads} of every component, jax.grad of each taken separately (rows of jacrev)."""
  _, agent, state, params, batch = setup
  def components(p):
    out = agent.losses(p, state, batch, jax.random.PRNGKey(3))
    return jnp.stack([out[name] for name in COMPONENTS])
  jacobian = jax.jit(jax.jacrev(components))(params)
  return {name: jax.tree.map(lambda g, i=i: g[i], jacobian) for i, name in enumerate(COMPONENTS)}


@pytest.mark.parametrize('loss, groups', [
    ('policy_loss', {'policy'}),
    ('inverse_loss', {'encoder', 'inverse'}),
    ('contrastive_loss', {'encoder', 'action_encoder', 'contrastive_w'}),
    ('consistency_loss', {'encoder', 'dynamics'}),
    ('reward_loss', {'encoder', 'dynamics', 'reward'}),
    ('value_loss', {'encoder', 'dynamics', 'q1', 'q2'}),
    ('intrinsic_reward_mean', set()),  # Eq. 3 has no gradient.
    ('total', ALL),
])
def test_each_loss_moves_exactly_its_parameters(component_grads, loss, groups):
  assert _moved(component_grads[loss]) == groups


def test_per_loss_encoder_handles_carry_only_their_losses_gradients(setup):
  # encoder_adam='per_loss' (default): Eq. 8's parts reach 'encoder', Eq. 9 'encoder_inverse', Eq. 11
  # 'encoder_contrastive'; without the copies the encoder's gradient is their sum.
  config, agent, state, params, batch = setup
  assert config.encoder_adam == 'per_loss'
  copies = with_encoder_copies(params)
  def components(p):
    out = agent.losses(p, state, batch, jax.random.PRNGKey(3))
    return jnp.stack([out[name] for name in COMPONENTS])
  jacobian = jax.jit(jax.jacrev(components))(copies)
  grads = {name: jax.tree.map(lambda g, i=i: g[i], jacobian) for i, name in enumerate(COMPONENTS)}
  handles = {'encoder', 'encoder_inverse', 'encoder_contrastive'}
  expected = {'consistency_loss': {'encoder'}, 'reward_loss': {'encoder'}, 'value_loss': {'encoder'},
              'inverse_loss': {'encoder_inverse'}, 'contrastive_loss': {'encoder_contrastive'},
              'policy_loss': set(), 'total': handles}
  for name, moved in expected.items():
    assert _moved({h: grads[name][h] for h in handles}) == moved, name
  plain = jax.jit(jax.grad(lambda p: agent.losses(p, state, batch, jax.random.PRNGKey(3))['total']))(
      params)
  summed = jax.tree.map(lambda *g: sum(g), *[grads['total'][h] for h in handles])
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7),
               plain['encoder'], summed)


def _first_adam_step(grads, lr):
  """optax's first Adam step after a global-norm-10 clip, by hand: -lr g / (|g| + 1e-8)."""
  scale = min(1.0, 10.0 / float(optax.global_norm(grads)))
  return jax.tree.map(lambda g: -lr * (scale * g) / (jnp.abs(scale * g) + 1e-8), grads)


@pytest.mark.parametrize('encoder_adam', ['per_loss', 'shared'])
def test_first_update_moves_the_encoder_by_each_losss_adam_step(setup, encoder_adam):
  # Adam's first step is -lr g / |g| per element. Per loss, the encoder moves by three such steps, of
  # 3e-4 (Eq. 8), 3e-4 (Eq. 9) and 1e-5 (Eq. 11): |delta| in {1e-5, 5.9e-4, 6.1e-4} where signs cancel
  # or add. Shared, by one step of 3e-4 on the summed (Eqs. 9, 11 lr-scaled) gradient.
  config, _, state, params, batch = setup
  agent = _agent(_config(encoder_adam=encoder_adam))
  state = agent.init(jax.random.PRNGKey(0)).replace(params=params)
  key = jax.random.PRNGKey(3)
  tree = with_encoder_copies(params) if encoder_adam == 'per_loss' else params
  grads = jax.jit(jax.grad(lambda p: agent.losses(p, state, batch, key)['total']))(tree)
  new_state, _ = agent.update(state, batch, key)
  delta = jax.tree.map(lambda a, b: a - b, new_state.params['encoder'], params['encoder'])
  model = {name: grads[name] for name in ('encoder', 'dynamics', 'reward', 'q1', 'q2')}
  expected = _first_adam_step(model, config.lr)['encoder']
  if encoder_adam == 'per_loss':
    inverse = _first_adam_step({n: grads[n] for n in ('encoder_inverse', 'inverse')}, config.inverse_lr)
    contrastive = _first_adam_step({n: grads[n] for n in ('encoder_contrastive', 'action_encoder',
                                                          'contrastive_w')}, config.contrastive_lr)
    expected = jax.tree.map(lambda *d: sum(d), expected, inverse['encoder_inverse'],
                            contrastive['encoder_contrastive'])
    magnitudes = {1e-5, 5.9e-4, 6.1e-4}
  else:
    magnitudes = {3e-4}
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-3, atol=2e-8), delta, expected)
  step = np.abs(np.concatenate([np.ravel(d) for d in jax.tree.leaves(delta)]))
  step = step[step > 0.5e-5]  # elements of tiny gradients step by less (g / (|g| + 1e-8))
  assert step.size > 0.9 * sum(x.size for x in jax.tree.leaves(delta))
  nearest = np.min([np.abs(step - m) for m in magnitudes], axis=0)
  assert np.quantile(nearest, 0.99) < 5e-7


def test_contrastive_gradient_into_encoder_is_scaled_by_lr_ratio(setup):
  # encoder_adam='shared': the encoder's share of Eq. 11 is scaled by contrastive_lr / lr = 1/30.
  config, _, state, params, batch = setup
  shared = _agent(_config(encoder_adam='shared'))
  same_lr = _agent(_config(encoder_adam='shared', contrastive_lr=config.lr))
  scaled = jax.jit(jax.grad(
      lambda p: shared.losses(p, state, batch, jax.random.PRNGKey(3))['contrastive_loss']))(params)
  unscaled = jax.jit(jax.grad(
      lambda p: same_lr.losses(p, state, batch, jax.random.PRNGKey(3))['contrastive_loss']))(params)
  for g_s, g_u in zip(jax.tree.leaves(scaled['encoder']), jax.tree.leaves(unscaled['encoder'])):
    np.testing.assert_allclose(g_s, g_u / 30.0, rtol=1e-5, atol=1e-10)
  for g_s, g_u in zip(jax.tree.leaves(scaled['contrastive_w']),
                      jax.tree.leaves(unscaled['contrastive_w'])):
    np.testing.assert_allclose(g_s, g_u, rtol=1e-5, atol=1e-8)


def test_intrinsic_reward_in_q_target_only_with_curiosity(setup):
  # Same params and batch; planner 'values' is the ccem score without r_i (Eq. 4 without r_i).
  config, _, state, params, batch = setup
  key = jax.random.PRNGKey(3)
  on = _jitted_losses(config)(params, state, batch, key)
  off = _jitted_losses(_config(planner='values'))(params, state, batch, key)
  assert float(on['intrinsic_reward_mean']) > 0.0
  assert float(off['intrinsic_reward_mean']) == 0.0
  assert float(on['value_loss']) != pytest.approx(float(off['value_loss']))
  np.testing.assert_allclose(on['reward_loss'], off['reward_loss'])
  np.testing.assert_allclose(on['consistency_loss'], off['consistency_loss'])


@pytest.mark.parametrize('reduction', ['mean', 'sum'])
def test_latent_scale_and_target_gap_are_rho_weighted_squares_by_hand(setup, reduction):
  # States are not augmented, so the targets of Eq. 7 are the target encoder of o_1 .. o_H. latent_scale is
  # sum_t rho^t of their squares (mean or sum over latent dims), target_gap the same of their difference
  # to the online encoder's latents of o_1 .. o_H; both averaged over the batch.
  _, _, state, params, batch = setup
  config = _config(consistency_reduction=reduction)
  out = _jitted_losses(config)(params, state, batch, jax.random.PRNGKey(3))
  nets = make_networks(config, (OBS_DIM,), ACTION_DIM)
  z_target = np.asarray(nets.encode(state.target_params['encoder'], batch.obs[1:]))
  z_online = np.asarray(nets.encode(params['encoder'], batch.obs[1:]))  # perturbed: differs from target
  def by_hand(x):  # (H, B, L) -> ()
    square = np.square(x).mean(-1) if reduction == 'mean' else np.square(x).sum(-1)
    return np.mean(np.sum(config.rho ** np.arange(H)[:, None] * square, axis=0))
  assert by_hand(z_target) > 0 and by_hand(z_online - z_target) > 0
  np.testing.assert_allclose(out['latent_scale'], by_hand(z_target), rtol=1e-5)
  np.testing.assert_allclose(out['target_gap'], by_hand(z_online - z_target), rtol=1e-5)


@pytest.mark.parametrize('clock, env_step, decay_factor', [
    ('env_step', 100_000, math.exp(-1.0)), ('env_step', 0, 1.0), ('update_step', 100_000, 1.0)])
def test_intrinsic_reward_max_is_c_decay_max_extrinsic(clock, env_step, decay_factor):
  # max_intrinsic starts at 1e-6, so the batch raises it to its own largest error: that sample's
  # normalised reward is C e^{-alpha E_t} * r_e^max exactly, with C = 0.2 (cartpole) and alpha = 1e-5.
  config = _config(intrinsic_decay_clock=clock)
  state = _agent(_config()).init(jax.random.PRNGKey(0)).replace(env_step=jnp.int32(env_step))
  batch = _batch(jax.random.PRNGKey(2))
  batch = batch.replace(reward=batch.reward.at[0, 0].set(1.5))
  out = _jitted_losses(config)(state.params, state, batch, jax.random.PRNGKey(3))
  np.testing.assert_allclose(out['max_extrinsic'], 1.5)
  np.testing.assert_allclose(out['intrinsic_reward_max'], 0.2 * decay_factor * 1.5, rtol=1e-5)
  assert float(out['extrinsic_max_raised']) == float(out['intrinsic_max_raised']) == 1.0
  # The same batch against the maxima it raised raises neither again.
  raised = state.replace(max_extrinsic=out['max_extrinsic'], max_intrinsic=out['max_intrinsic'])
  again = _jitted_losses(config)(state.params, raised, batch, jax.random.PRNGKey(3))
  assert float(again['extrinsic_max_raised']) == float(again['intrinsic_max_raised']) == 0.0
  np.testing.assert_allclose(again['intrinsic_reward_max'], out['intrinsic_reward_max'], rtol=1e-6)


def test_update_reduces_every_loss_on_a_fixed_batch():
  agent = _agent(_config())
  state0 = state = agent.init(jax.random.PRNGKey(0))
  batch = _batch(jax.random.PRNGKey(2))
  history = []
  for i in range(100):
    state, metrics = agent.update(state, batch, jax.random.PRNGKey(10 + i))
    history.append(metrics)
  first, last = history[0], history[-1]
  # The consistency target (EMA encoder) moves with the encoder, so it falls the least.
  for name, factor in (('value_loss', 0.5), ('reward_loss', 0.5), ('inverse_loss', 0.8),
                       ('consistency_loss', 0.85)):
    assert float(last[name]) < factor * float(first[name]), name
  np.testing.assert_allclose(first['contrastive_loss'], math.log(B), rtol=1e-6)  # W = 0 at init.
  # contrastive_lr = 1e-5 moves W and g_psi slowly: about 0.01 in 100 steps.
  assert float(last['contrastive_loss']) < math.log(B) - 0.005
  assert float(first['policy_loss']) == 0.0  # Q's last layer is zero at init.
  assert float(last['policy_loss']) < -0.1  # Q has learned positive rewards; pi climbs it.
  assert int(state.update_step) == 100
  for name in ALL:  # Every group moves when every loss is on.
    assert not all(bool(jnp.all(a == b)) for a, b in zip(jax.tree.leaves(state.params[name]),
                                                         jax.tree.leaves(state0.params[name]))), name
  assert all(np.isfinite(float(m['grad_norm'])) for m in history)


def test_second_update_does_not_retrace():
  agent = _agent(_config())
  state = agent.init(jax.random.PRNGKey(0))
  state, _ = agent.update(state, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
  after_first = len(TRACES)
  assert after_first > 0
  state = state.replace(env_step=jnp.asarray(1234, jnp.int32))  # As the loop sets it.
  state, _ = agent.update(state, _batch(jax.random.PRNGKey(3)), jax.random.PRNGKey(4))
  assert len(TRACES) == after_first


def test_vmap_over_seeds_equals_separate_updates():
  agent = _agent(_config())
  keys_init = jax.random.split(jax.random.PRNGKey(0), 3)
  keys_update = jax.random.split(jax.random.PRNGKey(1), 3)
  batches = jax.vmap(_batch)(jax.random.split(jax.random.PRNGKey(2), 3))
  # Seeds stacked from separate inits (the same as vmap(init), without its compilation).
  stacked = jax.tree.map(lambda *x: jnp.stack(x), *[agent.init(k) for k in keys_init])
  states, metrics = jax.vmap(agent.update)(stacked, batches, keys_update)
  for i in range(3):
    state_i, metrics_i = agent.update(agent.init(keys_init[i]),
                                      jax.tree.map(lambda x: x[i], batches), keys_update[i])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a[i], b, rtol=1e-4, atol=1e-6),
                 (states.params, states.target_params, metrics), (state_i.params,
                                                                  state_i.target_params, metrics_i))


@pytest.mark.parametrize('variant, groups', [('ccem', 1), ('ccem', 2), ('tdmpc', 1)])
def test_encoder_map_over_seeds_equals_separate_updates(variant, groups):
  # seed_update='encoder_map': the encoder seed by seed, the rest vmapped; on pixels, where it matters.
  config = Config.from_variant(variant, **dict(TINY, obs='pixels', horizon=2, batch_size=4))
  obs_shape = (40, 40, 9)
  agent = _agent(config, obs_shape)
  keys_init = jax.random.split(jax.random.PRNGKey(0), 4)
  keys_update = jax.random.split(jax.random.PRNGKey(1), 4)
  batches = jax.vmap(lambda k: _batch(k, obs_shape, 2, 4))(jax.random.split(jax.random.PRNGKey(2), 4))
  stacked = jax.tree.map(lambda *x: jnp.stack(x), *[agent.init(k) for k in keys_init])
  states, metrics = agent.update_encoder_map(stacked, batches, keys_update, groups)
  for i in range(4):
    state_i, metrics_i = agent.update(agent.init(keys_init[i]),
                                      jax.tree.map(lambda x: x[i], batches), keys_update[i])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a[i], b, rtol=1e-4, atol=1e-6),
                 (states.params, states.target_params, states.opt_state, metrics),
                 (state_i.params, state_i.target_params, state_i.opt_state, metrics_i))


@pytest.mark.parametrize('variant', ['ccem', 'tdmpc'])
def test_flat_optimizer_layout_takes_the_tree_layouts_steps(variant):
  # optimizer_layout='flat' ravels each group (optax.flatten): the same clip and Adam arithmetic, so three
  # jitted updates of two vmapped seeds end at the same params, targets and metrics; its state is one
  # vector per moment and group. In 'tdmpc' two groups are frozen (set_to_zero) under either layout.
  tree_agent = _agent(Config.from_variant(variant, **TINY))
  flat_agent = _agent(Config.from_variant(variant, **TINY, optimizer_layout='flat'))
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  init = jax.jit(jax.vmap(tree_agent.init))
  tree, flat = init(keys), jax.jit(jax.vmap(flat_agent.init))(keys)
  jax.tree.map(np.testing.assert_array_equal, tree.params, flat.params)
  assert len(jax.tree.leaves(flat.opt_state)) < len(jax.tree.leaves(tree.opt_state)) / 4
  assert all(x.ndim <= 2 for x in jax.tree.leaves(flat.opt_state))  # (seeds,) counts, (seeds, n) moments
  tree_update, flat_update = jax.jit(jax.vmap(tree_agent.update)), jax.jit(jax.vmap(flat_agent.update))
  for i in range(3):
    batches = jax.vmap(_batch)(jax.random.split(jax.random.PRNGKey(10 + i), 2))
    update_keys = jax.random.split(jax.random.PRNGKey(20 + i), 2)
    tree, tree_metrics = tree_update(tree, batches, update_keys)
    flat, flat_metrics = flat_update(flat, batches, update_keys)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
               (tree.params, tree.target_params, tree_metrics),
               (flat.params, flat.target_params, flat_metrics))
  moved = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), tree.params, init(keys).params)
  assert any(jax.tree.leaves(moved))


def test_ema_targets_follow_their_schedules():
  config = _config()
  agent = _agent(config)
  state0 = agent.init(jax.random.PRNGKey(0))
  state1, _ = agent.update(state0, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
  for name in ('encoder', 'q1', 'q2'):  # Step 0: both targets move by tau towards the new params.
    expected = optax.incremental_update(state1.params[name], state0.target_params[name], 0.01)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8),
                 state1.target_params[name], expected)
  state2, _ = agent.update(state1, _batch(jax.random.PRNGKey(3)), jax.random.PRNGKey(4))
  # Step 1: the encoder target moves every step, the Q targets every 2 steps.
  jax.tree.map(np.testing.assert_array_equal, state2.target_params['q1'], state1.target_params['q1'])
  expected = optax.incremental_update(state2.params['encoder'], state1.target_params['encoder'], 0.01)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8),
               state2.target_params['encoder'], expected)


def test_disabled_losses_leave_their_parameters_alone():
  # 'tdmpc': no Eq. 11 (contrastive=False) and no intrinsic reward, hence no inverse model.
  # test_update_reduces_every_loss_on_a_fixed_batch shows these parameters move when enabled.
  frozen = ('action_encoder', 'contrastive_w', 'inverse')
  config = Config.from_variant('tdmpc', **TINY)
  agent = _agent(config)
  state0 = agent.init(jax.random.PRNGKey(0))
  state = state0
  for i in range(3):
    state, metrics = agent.update(state, _batch(jax.random.PRNGKey(i)), jax.random.PRNGKey(10 + i))
  for name in frozen:
    jax.tree.map(np.testing.assert_array_equal, state.params[name], state0.params[name])
  moving = {'encoder', 'dynamics', 'policy'}
  for name in moving:
    assert not all(bool(jnp.all(a == b)) for a, b in zip(jax.tree.leaves(state.params[name]),
                                                         jax.tree.leaves(state0.params[name])))
  assert float(metrics['contrastive_loss']) == 0.0
  assert float(metrics['inverse_loss']) == 0.0 and float(metrics['intrinsic_reward_mean']) == 0.0


def test_pixel_update_runs():
  # 39x39 is the smallest image the 4-conv encoder maps to a non-empty feature map; use 40.
  config = _config(obs='pixels', horizon=2, batch_size=4)
  obs_shape = (40, 40, 9)
  agent = _agent(config, obs_shape)
  state0 = agent.init(jax.random.PRNGKey(0))
  state, metrics = agent.update(state0, _batch(jax.random.PRNGKey(1), obs_shape, 2, 4),
                                jax.random.PRNGKey(2))
  assert metrics['td_error'].shape == (4,)
  assert all(np.all(np.isfinite(v)) for v in metrics.values())
  assert not all(bool(jnp.all(a == b)) for a, b in zip(jax.tree.leaves(state.params['encoder']),
                                                       jax.tree.leaves(state0.params['encoder'])))


def test_td_error_is_lambda_weighted_l1(setup):
  # Q is zero at init, so |Q1 - y| + |Q2 - y| = 2|y|, and y = r_e + r_i + gamma * 0.
  config, agent, state, _, batch = setup
  out = _jitted_losses(config)(state.params, state, batch, jax.random.PRNGKey(3))
  no_intrinsic = _jitted_losses(_config(planner='values'))(state.params, state, batch,
                                                                   jax.random.PRNGKey(3))
  rho = 0.5 ** jnp.arange(H)
  np.testing.assert_allclose(no_intrinsic['td_error'], 2 * jnp.sum(rho[:, None] * batch.reward, 0),
                             rtol=1e-6)
  assert bool(jnp.all(out['td_error'] > no_intrinsic['td_error']))


def test_random_shift_is_a_window_of_the_edge_padded_image():
  image = jnp.arange(6 * 6 * 2, dtype=jnp.int32).reshape(6, 6, 2).astype(jnp.uint8)
  padded = np.pad(np.asarray(image), ((1, 1), (1, 1), (0, 0)), mode='edge')
  seen = set()
  for i in range(40):
    shifted = np.asarray(random_shift(image, jax.random.PRNGKey(i), 1))
    assert shifted.dtype == np.uint8
    matches = [(dy, dx) for dy in range(3) for dx in range(3)
               if np.array_equal(shifted, padded[dy:dy + 6, dx:dx + 6])]
    assert len(matches) == 1
    seen.add(matches[0])
  assert len(seen) == 9  # Every offset in [-1, 1]^2 occurs.
  np.testing.assert_array_equal(random_shift(image, jax.random.PRNGKey(0), 0), image)


def test_augment_shifts_each_image_independently():
  images = jnp.broadcast_to(jnp.arange(8 * 8, dtype=jnp.uint8).reshape(8, 8, 1), (3, 16, 8, 8, 1))
  out = jax.jit(augment, static_argnums=2)(images, jax.random.PRNGKey(0), 2)
  assert out.shape == images.shape and out.dtype == jnp.uint8
  distinct = {np.asarray(x).tobytes() for x in out.reshape((-1, 8, 8, 1))}
  assert len(distinct) > 10  # 48 images, 25 possible offsets.


def test_bfloat16_encoder_keeps_float32_params_and_matches_float32_latents():
  obs_shape = (40, 40, 9)
  obs = jax.random.randint(jax.random.PRNGKey(3), (4,) + obs_shape, 0, 256).astype(jnp.uint8)
  latents = {}
  for dtype in ('float32', 'bfloat16'):
    config = _config(obs='pixels', horizon=2, batch_size=4, encoder_dtype=dtype)
    nets = make_networks(config, obs_shape, 2)
    params = nets.init(jax.random.PRNGKey(0))
    assert {leaf.dtype for leaf in jax.tree.leaves(params)} == {jnp.dtype(jnp.float32)}
    latents[dtype] = jax.jit(nets.encode)(params['encoder'], obs)
    assert latents[dtype].dtype == jnp.float32
  # Same params (same init key); bfloat16 keeps 8 mantissa bits, so ~1% relative error per layer.
  scale = float(jnp.max(jnp.abs(latents['float32'])))
  np.testing.assert_allclose(latents['bfloat16'], latents['float32'], atol=0.05 * scale)
  assert not np.array_equal(latents['bfloat16'], latents['float32'])
  agent = _agent(_config(obs='pixels', horizon=2, batch_size=4, encoder_dtype='bfloat16'), obs_shape)
  _, metrics = agent.update(agent.init(jax.random.PRNGKey(0)),
                            _batch(jax.random.PRNGKey(1), obs_shape, 2, 4), jax.random.PRNGKey(2))
  assert all(np.all(np.isfinite(v)) for v in metrics.values())


@pytest.mark.parametrize('size,kernel', [((8, 8), 3), ((9, 7), 3), ((12, 11), 7), ((7, 7), 7)])
def test_space_to_depth_conv_equals_the_stride2_conv(size, kernel):
  # Tiny case by hand: a 4x4 single-channel image, 3x3 kernel, stride 2 -> one output, the dot product of
  # the top-left 3x3 block with the kernel.
  x = jnp.arange(16.0).reshape(1, 4, 4, 1)
  k = jnp.arange(9.0).reshape(3, 3, 1, 1)
  y = jax.lax.conv_general_dilated(space_to_depth(x), stride2_kernel_to_depth(k), (1, 1), 'VALID',
                                   dimension_numbers=('NHWC', 'HWIO', 'NHWC'))
  assert y.shape == (1, 1, 1, 1)
  assert float(y[0, 0, 0, 0]) == float(jnp.sum(x[0, :3, :3, 0] * k[:, :, 0, 0]))  # 0*0+1*1+2*2+4*3+...
  # Odd and even sizes and kernels: the same outputs as the stride-2 conv.
  x = jax.random.normal(jax.random.PRNGKey(0), (2,) + size + (3,))
  k = jax.random.normal(jax.random.PRNGKey(1), (kernel, kernel, 3, 5))
  dims = ('NHWC', 'HWIO', 'NHWC')
  direct = jax.lax.conv_general_dilated(x, k, (2, 2), 'VALID', dimension_numbers=dims)
  module = SpaceToDepthConv(5, kernel)
  params = {'params': {'kernel': k, 'bias': jnp.zeros(5)}}
  via_depth = jax.jit(module.apply)(params, x)
  assert via_depth.shape == direct.shape
  np.testing.assert_allclose(via_depth, direct, atol=1e-5)


def test_space_to_depth_stem_has_the_same_params_latents_and_gradients():
  obs_shape = (84, 84, 9)
  obs = jax.random.randint(jax.random.PRNGKey(3), (3, 2) + obs_shape, 0, 256).astype(jnp.uint8)
  params, latents, grads = {}, {}, {}
  for stem in ('direct', 'space_to_depth'):
    config = _config(obs='pixels', horizon=2, batch_size=4, encoder_stem=stem)
    nets = make_networks(config, obs_shape, 2)
    params[stem] = nets.init(jax.random.PRNGKey(0))['encoder']
    encode = jax.jit(jax.vmap(nets.encode, in_axes=(None, 0)))  # mapped over a leading axis, as per seed
    latents[stem] = encode(params[stem], obs)
    grads[stem] = jax.jit(jax.grad(lambda p: jnp.sum(jnp.sin(encode(p, obs)))))(params[stem])
  chex.assert_trees_all_equal(params['direct'], params['space_to_depth'])  # checkpoints are interchangeable
  chex.assert_shape(latents['space_to_depth'], (3, 2, config.latent_dim))
  scale = float(jnp.max(jnp.abs(latents['direct'])))
  np.testing.assert_allclose(latents['space_to_depth'], latents['direct'], atol=1e-5 * scale)
  for a, b in zip(jax.tree.leaves(grads['direct']), jax.tree.leaves(grads['space_to_depth'])):
    np.testing.assert_allclose(b, a, atol=1e-4 * float(jnp.max(jnp.abs(a))))


def test_encoding_without_gradient_past_z0_changes_no_gradient():
  # Without intrinsic reward only z_0 carries a gradient, so the update encodes o_1..o_H without one.
  # Against the full-gradient path (intrinsic on, but C = 0 and no inverse loss, so the same loss):
  # every gradient but the inverse model's must be the same.
  split = _config(planner='tdmpc')
  full = _config(planner='tdmpc', intrinsic=True, intrinsic_weight=0.0, inverse_coef=0.0)
  assert not split.use_intrinsic and full.use_intrinsic
  batch = _batch(jax.random.PRNGKey(2))
  grads = {}
  for name, config in (('split', split), ('full', full)):
    agent = _agent(config)
    state = agent.init(jax.random.PRNGKey(0))
    params = _perturbed(state.params, jax.random.PRNGKey(1))
    grads[name] = jax.jit(jax.grad(
        lambda p: agent.losses(p, state, batch, jax.random.PRNGKey(3))['total']))(params)
  for group in ALL - {'inverse'}:
    for a, b in zip(jax.tree.leaves(grads['split'][group]), jax.tree.leaves(grads['full'][group])):
      np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
  assert _moved({'encoder': grads['split']['encoder']}) == {'encoder'}


@pytest.mark.parametrize('encoder_adam', ['per_loss', 'shared'])
def test_weight_of_eq9_cancels_in_its_own_adam_group(setup, encoder_adam):
  # Per loss, Eq. 9 is the only loss of the inverse group (the inverse model and its encoder handle), so
  # its weight scales every gradient Adam sees there by one constant, which Adam divides out (up to its
  # eps, and wherever the group's clip would act: off here). Shared, Eq. 9's gradient is added to Eq. 8's
  # in the model group's Adam, so the weight changes the encoder's steps.
  _, _, _, params, _ = setup
  moved = {}
  for coef in (1.0, 4.0):
    agent = _agent(_config(encoder_adam=encoder_adam, inverse_coef=coef, grad_clip_norm=1e9))
    state = agent.init(jax.random.PRNGKey(0)).replace(params=params)
    update = jax.jit(agent.update)
    for i in range(3):
      state, _ = update(state, _batch(jax.random.PRNGKey(20 + i)), jax.random.PRNGKey(30 + i))
    moved[coef] = {name: state.params[name] for name in ('encoder', 'inverse')}
  gap = {name: max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(
      jax.tree.leaves(moved[1.0][name]), jax.tree.leaves(moved[4.0][name]))) for name in moved[1.0]}
  lr = _config().lr  # every step is about lr per element
  if encoder_adam == 'per_loss':
    assert max(gap.values()) < 1e-2 * lr, gap
  else:
    assert gap['encoder'] > 0.1 * lr, gap
