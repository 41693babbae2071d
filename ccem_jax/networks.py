"""The TOLD model of TD-MPC plus the ICM inverse model and the contrastive heads, as pure functions.

`make_networks(config, obs_shape, action_dim)` returns a `Networks` of pure functions over one params
pytree with the keys

  encoder         h_theta: observation -> z                (conv stack for pixels, MLP for states)
  dynamics        d_theta: (z, a) -> z'
  reward          R_theta: (z, a) -> r^e
  q1, q2          Q_theta: (z, a) -> q (two heads, the min is used)
  policy          pi_theta: z -> a (tanh)
  inverse         I_phi: (z_t, z_{t+1}) -> a_t (ICM, Eq. 2)
  action_encoder  g_psi: a -> u (LayerNorm, `action_feature_dim` features)
  contrastive_w   W of Eq. 11, shape (latent_dim + action_feature_dim, latent_dim), zero at init

Every function takes arbitrary leading batch dimensions. Initialisation follows TD-MPC: orthogonal
weights (gain sqrt(2) for convs), zero biases, zero last layer of the reward and Q heads.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from ccem_jax.config import Config

Params = Any

_dense_init = nn.initializers.orthogonal(1.0)
_conv_init = nn.initializers.orthogonal(jnp.sqrt(2.0))
_LAYER_NORM_EPS = 1e-5  # PyTorch's default, which TD-MPC's and the authors' LayerNorms use (flax: 1e-6).


class MLP(nn.Module):
  """Dense layers with ELU between them; optional zero-initialised last layer."""
  features: Sequence[int]
  zero_last: bool = False

  @nn.compact
  def __call__(self, x):
    for i, width in enumerate(self.features):
      last = i == len(self.features) - 1
      init = nn.initializers.zeros if (last and self.zero_last) else _dense_init
      x = nn.Dense(width, kernel_init=init, bias_init=nn.initializers.zeros)(x)
      if not last:
        x = nn.elu(x)
    return x


def space_to_depth(x: chex.Array) -> chex.Array:
  """(N, H, W, C) -> (N, ceil(H/2), ceil(W/2), 4C): each 2x2 block of pixels as channels, in (row, column,
  channel) order; an odd H or W gets a zero row or column at the end."""
  chex.assert_rank(x, 4)
  n, h, w, c = x.shape
  x = jnp.pad(x, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
  h, w = x.shape[1] // 2, x.shape[2] // 2
  x = x.reshape(n, h, 2, w, 2, c).transpose(0, 1, 3, 2, 4, 5)
  return x.reshape(n, h, w, 4 * c)


def stride2_kernel_to_depth(kernel: chex.Array) -> chex.Array:
  """A (k, k, C, F) kernel of a stride-2 conv -> the (ceil(k/2), ceil(k/2), 4C, F) kernel of the stride-1
  conv over `space_to_depth` inputs that computes the same outputs (an odd k gets a zero last row/column)."""
  chex.assert_rank(kernel, 4)
  chex.assert_equal(kernel.shape[0], kernel.shape[1])
  k, _, c, f = kernel.shape
  kernel = jnp.pad(kernel, ((0, k % 2), (0, k % 2), (0, 0), (0, 0)))
  h = kernel.shape[0] // 2
  kernel = kernel.reshape(h, 2, h, 2, c, f).transpose(0, 2, 1, 3, 4, 5)
  return kernel.reshape(h, h, 4 * c, f)


class SpaceToDepthConv(nn.Module):
  """A k x k, stride-2, VALID conv with `nn.Conv`'s parameters ('kernel' (k, k, C, F), 'bias') and outputs,
  computed as a stride-1 conv over the 2x2 space-to-depth of its input: 4C input channels in place of C,
  for GPU convolution kernels that are narrow at C = 9 (BUILD_NOTES.md "GPU, session 40"). Equal to
  `nn.Conv` up to float rounding (tests/test_agent.py)."""
  features: int
  kernel_size: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    k = self.kernel_size
    kernel = self.param('kernel', _conv_init, (k, k, x.shape[-1], self.features), jnp.float32)
    bias = self.param('bias', nn.initializers.zeros, (self.features,), jnp.float32)
    x, kernel, bias = x.astype(self.dtype), kernel.astype(self.dtype), bias.astype(self.dtype)
    out_h, out_w = (x.shape[1] - k) // 2 + 1, (x.shape[2] - k) // 2 + 1
    y = jax.lax.conv_general_dilated(space_to_depth(x), stride2_kernel_to_depth(kernel), (1, 1), 'VALID',
                                     dimension_numbers=('NHWC', 'HWIO', 'NHWC'))
    return y[:, :out_h, :out_w] + bias


class PixelEncoder(nn.Module):
  """x/255 -> 4 convs (k7 s2, k5 s2, k3 s2, k3 s2; ReLU) -> flatten -> linear latent_dim.

  Inputs in [0, 1] as TD-MPC's and the authors' `NormalizeImg` (REFERENCE.md's x/255 - 0.5 is TD-MPC2's).

  `dtype` is the arithmetic of the convs (float32, or bfloat16 as an opt-in for speed); parameters and
  the linear head stay float32, so z is float32 either way. `stem` is how the first conv is computed:
  'direct' (`nn.Conv`) or 'space_to_depth' (`SpaceToDepthConv`); the parameters are the same either way.
  """
  num_channels: int
  latent_dim: int
  dtype: Any = jnp.float32
  stem: str = 'direct'

  @nn.compact
  def __call__(self, obs):
    batch_shape = obs.shape[:-3]
    x = obs.reshape((-1,) + obs.shape[-3:]).astype(jnp.float32) / 255.0
    for i, kernel in enumerate((7, 5, 3, 3)):
      if i == 0 and self.stem == 'space_to_depth':
        x = nn.relu(SpaceToDepthConv(self.num_channels, kernel, self.dtype, name='Conv_0')(x))
        continue
      x = nn.Conv(self.num_channels, (kernel, kernel), strides=(2, 2), padding='VALID',
                  kernel_init=_conv_init, bias_init=nn.initializers.zeros, dtype=self.dtype,
                  param_dtype=jnp.float32, name=f'Conv_{i}')(x)
      x = nn.relu(x)
    x = x.reshape((x.shape[0], -1)).astype(jnp.float32)
    x = nn.Dense(self.latent_dim, kernel_init=_dense_init, bias_init=nn.initializers.zeros)(x)
    return x.reshape(batch_shape + (self.latent_dim,))


class QHead(nn.Module):
  """linear mlp_dim -> LayerNorm -> tanh -> mlp_dim ELU -> 1 (last layer zero)."""
  mlp_dim: int

  @nn.compact
  def __call__(self, x):
    x = nn.Dense(self.mlp_dim, kernel_init=_dense_init, bias_init=nn.initializers.zeros)(x)
    x = jnp.tanh(nn.LayerNorm(epsilon=_LAYER_NORM_EPS)(x))
    x = nn.elu(nn.Dense(self.mlp_dim, kernel_init=_dense_init, bias_init=nn.initializers.zeros)(x))
    return nn.Dense(1, kernel_init=nn.initializers.zeros, bias_init=nn.initializers.zeros)(x)[..., 0]


class ActionEncoder(nn.Module):
  """g_psi: 1 hidden layer of mlp_dim (ELU) -> features -> LayerNorm (paper §V.B)."""
  mlp_dim: int
  features: int

  @nn.compact
  def __call__(self, a):
    u = MLP((self.mlp_dim, self.features))(a)
    return nn.LayerNorm(epsilon=_LAYER_NORM_EPS)(u)


class Networks(NamedTuple):
  """Pure functions of the params pytree. Shapes: z (..., L), a (..., A), obs (..., *obs_shape)."""
  init: Callable[[chex.PRNGKey], Params]
  encode: Callable[[Params, chex.Array], chex.Array]  # (encoder params, obs) -> z
  next: Callable[[Params, chex.Array, chex.Array], chex.Array]  # (params, z, a) -> z'
  reward: Callable[[Params, chex.Array, chex.Array], chex.Array]  # (params, z, a) -> (...)
  q: Callable[[Params, chex.Array, chex.Array], tuple[chex.Array, chex.Array]]  # -> (q1, q2)
  pi_mean: Callable[[Params, chex.Array], chex.Array]  # (params, z) -> tanh mean action
  inverse: Callable[[Params, chex.Array, chex.Array], chex.Array]  # (params, z_t, z_tp1) -> a
  action_features: Callable[[Params, chex.Array], chex.Array]  # (params, a) -> u
  latent_dim: int
  action_dim: int


def make_networks(config: Config, obs_shape: Sequence[int], action_dim: int) -> Networks:
  """Builds the networks for observations of `obs_shape` (84x84x9 pixels or (D,) states)."""
  obs_shape = tuple(obs_shape)
  latent, mlp = config.latent_dim, config.mlp_dim
  if len(obs_shape) == 3:
    encoder = PixelEncoder(config.num_channels, latent, jnp.dtype(config.encoder_dtype), config.encoder_stem)
  elif len(obs_shape) == 1:
    encoder = MLP((config.enc_dim, latent))
  else:
    raise ValueError(f'invalid obs_shape={obs_shape!r}: allowed (H, W, C) pixels or (D,) states')
  dynamics = MLP((mlp, mlp, latent))
  reward = MLP((mlp, mlp, 1), zero_last=True)
  q_head = QHead(mlp)
  policy = MLP((mlp, mlp, action_dim))
  inverse = MLP((mlp, mlp, action_dim))
  action_encoder = ActionEncoder(mlp, config.action_feature_dim)
  query_dim = latent + config.action_feature_dim

  def init(key):
    keys = jax.random.split(key, 8)
    z = jnp.zeros((1, latent))
    a = jnp.zeros((1, action_dim))
    za = jnp.zeros((1, latent + action_dim))
    obs = jnp.zeros((1,) + obs_shape, jnp.uint8 if len(obs_shape) == 3 else jnp.float32)
    return {
        'encoder': encoder.init(keys[0], obs)['params'],
        'dynamics': dynamics.init(keys[1], za)['params'],
        'reward': reward.init(keys[2], za)['params'],
        'q1': q_head.init(keys[3], za)['params'],
        'q2': q_head.init(keys[4], za)['params'],
        'policy': policy.init(keys[5], z)['params'],
        'inverse': inverse.init(keys[6], jnp.zeros((1, 2 * latent)))['params'],
        'action_encoder': action_encoder.init(keys[7], a)['params'],
        'contrastive_w': jnp.zeros((query_dim, latent)),
    }

  def encode(encoder_params, obs):
    return encoder.apply({'params': encoder_params}, obs)

  def next_(params, z, a):
    return dynamics.apply({'params': params['dynamics']}, jnp.concatenate([z, a], -1))

  def reward_(params, z, a):
    return reward.apply({'params': params['reward']}, jnp.concatenate([z, a], -1))[..., 0]

  def q(params, z, a):
    za = jnp.concatenate([z, a], -1)
    return (q_head.apply({'params': params['q1']}, za), q_head.apply({'params': params['q2']}, za))

  def pi_mean(params, z):
    return jnp.tanh(policy.apply({'params': params['policy']}, z))

  def inverse_(params, z_t, z_tp1):
    out = inverse.apply({'params': params['inverse']}, jnp.concatenate([z_t, z_tp1], -1))
    return jnp.tanh(out)

  def action_features(params, a):
    return action_encoder.apply({'params': params['action_encoder']}, a)

  return Networks(init=init, encode=encode, next=next_, reward=reward_, q=q, pi_mean=pi_mean,
                  inverse=inverse_, action_features=action_features, latent_dim=latent,
                  action_dim=action_dim)


def policy_action(nets: Networks, params: Params, z: chex.Array, std: chex.Numeric,
                  clip: float, key: chex.PRNGKey) -> chex.Array:
  """pi(z) plus clipped Gaussian noise of scale `std`, clamped to [-1, 1] (TD-MPC's pi(z, std))."""
  mu = nets.pi_mean(params, z)
  noise = jnp.clip(std * jax.random.normal(key, mu.shape), -clip, clip)
  return jnp.clip(mu + noise, -1.0, 1.0)
