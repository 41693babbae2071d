"""The TD-MPC + CCEM learner: `make_agent(config, nets)` returns pure `init`, `update` and `losses`.

One update differentiates the weighted sum of every loss of the paper (Eqs. 8, 9 and 11) with one
`jax.grad` over the whole parameter tree, then steps one `optax.multi_transform` whose groups carry
the three learning rates of §V.B:

  model        encoder, dynamics, reward, q1, q2   lr (eta_m)           TOLD, Eq. 8
  policy       policy                              lr (eta_m)           Eq. 5 (own clip, as TD-MPC)
  inverse      [encoder_inverse], inverse          inverse_lr (eta_i)   Eq. 9
  contrastive  [encoder_contrastive], action_encoder, contrastive_w
                                                   contrastive_lr (eta_c)  Eq. 11

Each group clips its own gradient to a global norm of `grad_clip_norm`, as each of the authors'
optimisers does. The encoder is moved by Eqs. 8, 9 and 11. With `encoder_adam='per_loss'` (default) it is
in each loss's group, as in the authors' code, where the model, inverse and contrastive optimisers all hold
it: `jax.grad` differentiates a tree with two more handles on the encoder ('encoder_inverse' in the inverse
group, 'encoder_contrastive' in the contrastive group; `with_encoder_copies`), each loss reads its own
handle, and the three Adam steps on the encoder are summed. With 'shared' the encoder sits in the model
group only, and the gradients Eqs. 9 and 11 send into it are scaled by inverse_lr / lr and
contrastive_lr / lr (`_scale_grad`): exact for plain SGD, not for Adam, where the largest of the three
gradients sets the step of all.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from ccem_jax import losses as L
from ccem_jax.augment import augment
from ccem_jax.config import Config
from ccem_jax.networks import Networks
from ccem_jax.replay import Batch

Params = Any

_GROUPS = {'encoder': 'model', 'dynamics': 'model', 'reward': 'model', 'q1': 'model', 'q2': 'model',
           'policy': 'policy', 'inverse': 'inverse', 'action_encoder': 'contrastive',
           'contrastive_w': 'contrastive', 'encoder_inverse': 'inverse',
           'encoder_contrastive': 'contrastive'}
_TARGETS = ('encoder', 'q1', 'q2')
_ENCODER_COPIES = ('encoder_inverse', 'encoder_contrastive')  # Eq. 9's and Eq. 11's handles.


@flax.struct.dataclass
class TrainState:
  """Everything an update reads and writes.

  params:         the full params pytree of `make_networks` (the planner reads it).
  target_params:  {'encoder', 'q1', 'q2'}: EMA copies (h_target of Eqs. 7, 11; Q_target of Eq. 4).
  opt_state:      state of the multi-transform optimiser.
  max_extrinsic:  () float32 running max r_e^max of Eq. 3.
  max_intrinsic:  () float32 running max r_i^max of Eq. 3 (of the unnormalised error).
  env_step:       () int32 environment steps so far; set by the training loop (E_t of Eq. 3).
  update_step:    () int32 updates done so far.
  """
  params: Params
  target_params: Params
  opt_state: optax.OptState
  max_extrinsic: chex.Array
  max_intrinsic: chex.Array
  env_step: chex.Array
  update_step: chex.Array


class Latents(NamedTuple):
  """The encodings of one batch, one per consumer, so each loss's gradient reaches its own handle.

  z_obs:          (H+1, B, L) online h(aug o_0..H): the inputs of Eq. 9 (with gradient when it is on) and,
                  without gradient, of Eqs. 3 and 4.
  z_model:        (B, L) online h(aug o_0) that starts the latent rollout of Eq. 8.
  z_contrastive:  (B, L) online h(aug o_0), the query side of Eq. 11.
  z_target_tp1:   (H, B, L) target h(aug o_1..H), no gradient (Eqs. 7 and 11).
  """
  z_obs: chex.Array
  z_model: chex.Array
  z_contrastive: chex.Array
  z_target_tp1: chex.Array


def with_encoder_copies(params: Params) -> Params:
  """`params` plus the handles of Eqs. 9 and 11 on the encoder (`encoder_adam='per_loss'`)."""
  return {**params, **{name: params['encoder'] for name in _ENCODER_COPIES}}


class Agent(NamedTuple):
  """init(key) -> TrainState; update(state, batch, key) -> (state, metrics) (jitted);
  losses(params, state, batch, key) -> dict of every loss (pure, differentiable in params, with or without
  `with_encoder_copies`; without, the encoder's gradient is the sum over the losses);
  update_encoder_map(states, batches, keys, groups=1): `update` of seeds stacked on axis 0 with only
  the encoder run seed after seed (jitted)."""
  init: Callable[[chex.PRNGKey], TrainState]
  update: Callable[[TrainState, Batch, chex.PRNGKey], tuple[TrainState, dict]]
  losses: Callable[[Params, TrainState, Batch, chex.PRNGKey], dict]
  update_encoder_map: Callable[..., tuple[TrainState, dict]]


def _scale_grad(x: chex.Array, scale: float) -> chex.Array:
  """Identity in the forward pass; multiplies the gradient flowing back into x by `scale`."""
  return scale * x + jax.lax.stop_gradient((1.0 - scale) * x)


def _noisy_policy(nets: Networks, params: Params, z: chex.Array, key: chex.PRNGKey, std: float,
                  clip: float) -> chex.Array:
  """pi(z, std) of TD-MPC: tanh mean + clipped Gaussian noise, clamped to [-1, 1] with a
  straight-through gradient (TD-MPC's TruncatedNormal), so saturated actions still teach pi."""
  mu = nets.pi_mean(params, z)
  a = mu + jnp.clip(std * jax.random.normal(key, mu.shape), -clip, clip)
  return a + jax.lax.stop_gradient(jnp.clip(a, -1.0, 1.0) - a)


def map_in_groups(fn: Callable, args: Any, groups: int) -> Any:
  """fn over axis 0 of the pytree `args`, one element after another (`lax.map`) within each of `groups`
  equal groups, the groups vmapped (one per device, so a sharded axis is never gathered)."""
  grouped = jax.tree.map(lambda x: x.reshape((groups, -1) + x.shape[1:]), args)
  out = jax.vmap(lambda a: jax.lax.map(fn, a))(grouped)
  return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def _vmap2(fn: Callable) -> Callable:
  """fn of one (t, b) element mapped over leading (T, B) axes."""
  return jax.vmap(jax.vmap(fn))


def make_optimizer(config: Config) -> optax.GradientTransformation:
  """Adam per parameter group (see module docstring); disabled losses' groups are frozen.

  With `optimizer_layout='flat'` each group's clip and Adam run on the group's gradient raveled into one
  vector (`optax.flatten`): the same elementwise steps (the global norm summed in another order), in a few
  kernels per group instead of a few per parameter; its optimiser state is then one vector per moment.
  """
  def group(lr):
    tx = optax.chain(optax.clip_by_global_norm(config.grad_clip_norm), optax.adam(lr))
    return optax.flatten(tx) if config.optimizer_layout == 'flat' else tx
  transforms = {
      'model': group(config.lr),
      'policy': group(config.lr),
      'inverse': group(config.inverse_lr) if config.use_intrinsic else optax.set_to_zero(),
      'contrastive': group(config.contrastive_lr) if config.contrastive else optax.set_to_zero(),
  }
  def labels(params):
    return {name: jax.tree.map(lambda _, g=_GROUPS[name]: g, sub) for name, sub in params.items()}
  return optax.multi_transform(transforms, labels)


def make_agent(config: Config, nets: Networks) -> Agent:
  """Builds the pure learner of `config` over the networks `nets`.

  Variant switches: `config.contrastive` False drops Eq. 11 (action encoder and W never move);
  `config.use_intrinsic` False drops r^i from Eq. 4 *and* the inverse model (Eq. 9), whose only role
  is the curiosity signal, so the 'tdmpc' variant is plain TD-MPC.
  """
  optimizer = make_optimizer(config)
  per_loss = config.encoder_adam == 'per_loss'
  grad_params = with_encoder_copies if per_loss else (lambda params: params)  # what jax.grad sees
  horizon_scale = 1.0 / config.horizon
  inverse_ratio = config.inverse_lr / config.lr
  contrastive_ratio = config.contrastive_lr / config.lr
  c_intrinsic = config.c_intrinsic
  noise = dict(std=config.policy_noise_std, clip=config.policy_noise_clip)

  def init(key: chex.PRNGKey) -> TrainState:
    params = nets.init(key)
    return TrainState(
        params=params,
        target_params={name: params[name] for name in _TARGETS},
        opt_state=optimizer.init(grad_params(params)),
        max_extrinsic=jnp.asarray(config.max_extrinsic_init, jnp.float32),
        max_intrinsic=jnp.asarray(config.max_intrinsic_init, jnp.float32),
        env_step=jnp.zeros((), jnp.int32),
        update_step=jnp.zeros((), jnp.int32))

  def losses(params: Params, state: TrainState, batch: Batch, key: chex.PRNGKey) -> dict:
    """Every loss of one batch, for params `params` (targets, maxima and clocks from `state`).

    Args:
      params: the params pytree to differentiate, with or without `with_encoder_copies`.
      state: TrainState (its params are not used).
      batch: Batch, obs (H+1, B, *obs_shape), action (H, B, A), reward (H, B), weights (B,).
      key: key of the augmentation and of the policy noise.
    Returns:
      dict of () scalars: value_loss, reward_loss, consistency_loss, policy_loss (each the batch mean
      of the lambda-weighted sum over t), told_loss (Eq. 8, importance-weighted), inverse_loss
      (Eq. 9), contrastive_loss (Eq. 11; 0 when off), intrinsic_reward_mean/max (Eq. 3 as added to
      Eq. 4; 0 when off), max_extrinsic, max_intrinsic (the raised maxima), {extrinsic,intrinsic}_max_raised
      (1.0 where this batch raised that maximum, else 0.0; a period's mean is the fraction of its updates
      that did), total (the differentiated
      objective); and td_error (B,) the lambda-weighted L1 TD error for replay priorities.
    """
    obs, keys = prepare(batch, key)
    return latent_losses(params, state, batch, keys,
                         encodings(encoders(params), state.target_params['encoder'], obs))

  def encoders(params: Params) -> dict:
    """The encoder handles of `params`; a missing copy is the encoder itself."""
    return {name: params.get(name, params['encoder']) for name in ('encoder',) + _ENCODER_COPIES}

  def prepare(batch: Batch, key: chex.PRNGKey) -> tuple[chex.Array, tuple[chex.PRNGKey, ...]]:
    """The augmented observations (H+1, B, ...) of `batch` (pixels only) and the two policy-noise keys."""
    key_aug, key_target_pi, key_pi = jax.random.split(key, 3)
    obs = batch.obs
    if obs.ndim == 5:  # (H+1, B, height, width, channels) pixels; states are not augmented.
      obs = augment(obs, key_aug, config.shift_pad)
    return obs, (key_target_pi, key_pi)

  def encodings(encoders: dict, target_encoder: Params, obs: chex.Array) -> Latents:
    """The `Latents` of augmented observations `obs` (H+1, B, ...) under the handles `encoders`.

    One augmentation draw per observation is shared by every consumer of it. Encodings no loss
    differentiates are computed without gradient, which skips their backward pass."""
    sg = jax.lax.stop_gradient
    encode = nets.encode
    z_target_tp1 = sg(encode(target_encoder, obs[1:]))
    if per_loss:  # Each loss's gradient through its own handle: o_0 is encoded once per loss.
      z_model = encode(encoders['encoder'], obs[0])
      if config.use_intrinsic:  # Eq. 9 moves its handle through every h(o_t).
        z_obs = encode(encoders['encoder_inverse'], obs)
      else:
        z_obs = sg(jnp.concatenate([z_model[None], encode(encoders['encoder'], obs[1:])]))
      z_contrastive = (encode(encoders['encoder_contrastive'], obs[0]) if config.contrastive
                       else sg(z_model))
      return Latents(z_obs, z_model, z_contrastive, z_target_tp1)
    encoder = encoders['encoder']
    if config.use_intrinsic:
      z_obs = encode(encoder, obs)
    else:
      z_obs = jnp.concatenate([encode(encoder, obs[:1]), sg(encode(encoder, obs[1:]))])
    return Latents(z_obs=_scale_grad(z_obs, inverse_ratio), z_model=z_obs[0],
                   z_contrastive=_scale_grad(z_obs[0], contrastive_ratio), z_target_tp1=z_target_tp1)

  def latent_losses(params: Params, state: TrainState, batch: Batch, keys: tuple[chex.PRNGKey, ...],
                    latents: Latents) -> dict:
    """`losses` from the encodings on: everything after the encoder (see `losses`)."""
    z_obs, z_target_tp1 = latents.z_obs, latents.z_target_tp1
    horizon, batch_size = batch.action.shape[:2]
    chex.assert_shape(batch.reward, (horizon, batch_size))
    chex.assert_shape(batch.weights, (batch_size,))
    chex.assert_axis_dimension(batch.obs, 0, horizon + 1)
    chex.assert_axis_dimension(z_obs, 0, horizon + 1)
    key_target_pi, key_pi = keys
    sg = jax.lax.stop_gradient

    # Eq. 3: curiosity of the forward model on online latents of real observations, no gradient.
    z_pred_tp1 = nets.next(sg(params), sg(z_obs[:-1]), batch.action)
    error = _vmap2(lambda p, z: L.prediction_error(p, z, config.intrinsic_norm))(
        z_pred_tp1, sg(z_obs[1:]))
    max_extrinsic, max_intrinsic = L.update_maxima(state.max_extrinsic, state.max_intrinsic,
                                                   batch.reward, error)
    clock = state.env_step if config.intrinsic_decay_clock == 'env_step' else state.update_step
    r_i = _vmap2(lambda e: L.intrinsic_reward(e, max_extrinsic, max_intrinsic, clock, c_intrinsic,
                                              config.intrinsic_decay))(error)
    if not config.use_intrinsic:
      r_i = jnp.zeros_like(r_i)

    # Eq. 4 target: online encoder (no grad), online pi with TD-MPC's noise, target Q.
    z_tp1 = sg(z_obs[1:])
    a_tp1 = _noisy_policy(nets, sg(params), z_tp1, key_target_pi, **noise)
    q1_tp1, q2_tp1 = nets.q(state.target_params, z_tp1, a_tp1)
    target = sg(_vmap2(lambda re, ri, q1, q2: L.td_target(re, ri, q1, q2, config.discount))(
        batch.reward, r_i, q1_tp1, q2_tp1))

    # Latent rollout z_{t+1} = d(z_t, a_t) from z_0 = h(aug o_0).
    def rollout_step(z, a):
      q1, q2 = nets.q(params, z, a)
      return nets.next(params, z, a), (z, q1, q2, nets.reward(params, z, a))
    z_last, (z_roll, q1, q2, r_pred) = jax.lax.scan(rollout_step, latents.z_model, batch.action)
    z_rollout_tp1 = jnp.concatenate([z_roll[1:], z_last[None]], axis=0)  # (H, B, L)

    value = _vmap2(L.value_loss)(q1, q2, target)
    reward = _vmap2(L.reward_loss)(r_pred, batch.reward)
    def consistency_of(z, z_target):  # (H, B, L) each -> (H, B) Eq. 7 per entry
      return _vmap2(lambda a, b: L.consistency_loss(a, b, config.consistency_reduction))(z, z_target)
    consistency = consistency_of(z_rollout_tp1, z_target_tp1)
    td_error = jax.vmap(L.rho_weighted_sum, in_axes=(1, None))(
        _vmap2(L.td_error)(q1, q2, target), config.rho)

    # Eq. 5 on every detached latent z_0..z_H, Q frozen: only pi moves.
    z_pi = sg(jnp.concatenate([z_roll, z_last[None]], axis=0))  # (H+1, B, L)
    frozen = sg(params)
    a_pi = _noisy_policy(nets, {'policy': params['policy']}, z_pi, key_pi, **noise)
    q1_pi, q2_pi = nets.q(frozen, z_pi, a_pi)
    policy = _vmap2(L.policy_loss)(q1_pi, q2_pi)

    told_model, told_policy = jax.vmap(
        lambda v, r, c, p: L.told_objective(
            v, r, c, p, rho=config.rho, value_coef=config.value_coef,
            reward_coef=config.reward_coef, consistency_coef=config.consistency_coef),
        in_axes=1)(value, reward, consistency, policy)
    weighted_model = jnp.mean(batch.weights * told_model)
    mean_policy = jnp.mean(told_policy)
    # TD-MPC scales the model gradient (not the policy's) by 1/H.
    total = horizon_scale * weighted_model + mean_policy

    def rho_mean(losses):  # (H, B) -> () batch mean of sum_t rho^t losses_t
      return jnp.mean(jax.vmap(L.rho_weighted_sum, in_axes=(1, None))(losses, config.rho))

    out = {}
    if config.use_intrinsic:  # Eqs. 2 and 9, online latents of both observations, with gradient.
      a_inv = nets.inverse(params, z_obs[:-1], z_obs[1:])
      inverse = _vmap2(lambda ap, a: L.inverse_loss(ap, a, config.inverse_reduction))(
          a_inv, batch.action)
      out['inverse_loss'] = jnp.mean(jax.vmap(L.inverse_objective, in_axes=1)(inverse))
      total = total + config.inverse_coef * out['inverse_loss']
    else:
      out['inverse_loss'] = jnp.zeros(())
    if config.contrastive:  # Eq. 11 at t = 0 only.
      u_0 = nets.action_features(params, batch.action[0])
      out['contrastive_loss'] = L.temporal_infonce(
          latents.z_contrastive, u_0, params['contrastive_w'], z_target_tp1[0])
      total = total + config.contrastive_coef * out['contrastive_loss']
    else:
      out['contrastive_loss'] = jnp.zeros(())

    out.update(
        value_loss=rho_mean(value),
        reward_loss=rho_mean(reward),
        consistency_loss=rho_mean(consistency),
        # Eq. 7's loss had every prediction been zero: the latent scale the consistency loss reads against.
        latent_scale=rho_mean(consistency_of(jnp.zeros_like(z_target_tp1), z_target_tp1)),
        # Eq. 7's loss of the online encoder's own h(o_{t+1}): how far the EMA target lags the encoder.
        target_gap=rho_mean(consistency_of(sg(z_obs[1:]), z_target_tp1)),
        policy_loss=mean_policy,
        told_loss=weighted_model + mean_policy,
        intrinsic_reward_mean=jnp.mean(r_i),
        intrinsic_reward_max=jnp.max(r_i),
        max_extrinsic=max_extrinsic,
        max_intrinsic=max_intrinsic,
        extrinsic_max_raised=(max_extrinsic > state.max_extrinsic).astype(jnp.float32),
        intrinsic_max_raised=(max_intrinsic > state.max_intrinsic).astype(jnp.float32),
        total=total,
        td_error=td_error)
    return out

  def update(state: TrainState, batch: Batch, key: chex.PRNGKey) -> tuple[TrainState, dict]:
    """One gradient step on every loss, then the EMA targets.

    Args:
      state: TrainState (env_step set by the loop).
      batch: Batch, time-major (see ccem_jax/replay.py).
      key: key of this update.
    Returns:
      (new state, metrics): metrics as `losses` plus grad_norm (before clipping) and, with per-loss encoder
      Adams, encoder_grad_norm_{model, inverse, contrastive} (each loss's gradient into the encoder).
    """
    def objective(params):
      out = losses(params, state, batch, key)
      return out['total'], out

    grads, metrics = jax.grad(objective, has_aux=True)(grad_params(state.params))
    return apply_gradients(state, grads, metrics)

  def apply_gradients(state: TrainState, grads: Params, metrics: dict) -> tuple[TrainState, dict]:
    """The optimiser step on `grads` (of `grad_params`), then the EMA targets and the raised maxima of
    `metrics`. With per-loss encoder Adams, the encoder moves by the sum of its three handles' steps."""
    updates, opt_state = optimizer.update(grads, state.opt_state, grad_params(state.params))
    if per_loss:
      updates = dict(updates)
      copies = [updates.pop(name) for name in _ENCODER_COPIES]
      updates['encoder'] = jax.tree.map(lambda *u: sum(u), updates['encoder'], *copies)
    params = optax.apply_updates(state.params, updates)

    def ema(name, every):
      do = state.update_step % every == 0
      new = optax.incremental_update(params[name], state.target_params[name], config.tau)
      return jax.tree.map(lambda n, o: jnp.where(do, n, o), new, state.target_params[name])
    target_params = {
        'encoder': ema('encoder', config.target_encoder_every),
        'q1': ema('q1', config.target_q_every),
        'q2': ema('q2', config.target_q_every),
    }
    metrics = dict(metrics, grad_norm=optax.global_norm(grads))
    if per_loss:  # Which loss drives the shared encoder, before each group's clip.
      metrics.update({f'encoder_grad_norm_{loss}': optax.global_norm(grads[name]) for loss, name in
                      (('model', 'encoder'), ('inverse', 'encoder_inverse'),
                       ('contrastive', 'encoder_contrastive'))})
    state = state.replace(
        params=params, target_params=target_params, opt_state=opt_state,
        max_extrinsic=metrics['max_extrinsic'], max_intrinsic=metrics['max_intrinsic'],
        update_step=state.update_step + 1)
    return state, metrics

  def update_encoder_map(states: TrainState, batches: Batch, keys: chex.PRNGKey,
                         groups: int = 1) -> tuple[TrainState, dict]:
    """`update` of a stack of seeds (axis 0 of every argument): the encoder of each seed runs seed after
    seed (`lax.map`), everything else, the optimiser included, is vmapped over the seeds.

    Vmapping a convolution over per-seed weights makes it one grouped convolution, slow on GPUs;
    mapping only the encoder keeps its convolutions per seed and batches the many small ops of the
    rest. The seeds' losses are independent, so the gradient of their sum is each seed's own. With
    `groups` > 1 (one per device), the seeds are split into that many groups, vmapped, and mapped
    within a group.
    """
    obs, noise_keys = jax.vmap(prepare)(batches, keys)

    def objective(params):
      latents = map_in_groups(
          lambda a: encodings(*a), (encoders(params), states.target_params['encoder'], obs), groups)
      out = jax.vmap(latent_losses)(params, states, batches, noise_keys, latents)
      return jnp.sum(out['total']), out

    grads, metrics = jax.grad(objective, has_aux=True)(grad_params(states.params))
    return jax.vmap(apply_gradients)(states, grads, metrics)

  return Agent(init=jax.jit(init), update=jax.jit(update), losses=losses,
               update_encoder_map=jax.jit(update_encoder_map, static_argnames='groups'))
