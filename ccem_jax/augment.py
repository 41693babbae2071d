"""Random-shift augmentation of pixel observations (DrQ, as used by TD-MPC): +-pad pixels.

Each image is replicate-padded by `pad` pixels on every side and cropped back to its size at a random
integer offset in [0, 2 * pad] per axis. TD-MPC does the same shift with `grid_sample` at integer
offsets, which is an exact crop; the crop here keeps the uint8 dtype.
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


def random_shift(image: chex.Array, key: chex.PRNGKey, pad: int) -> chex.Array:
  """Shifts one image by a random integer offset in [-pad, pad] per axis, edges replicated.

  Args:
    image: (H, W, C) any dtype.
    key: key of the two offsets.
    pad: maximal shift in pixels (static).
  Returns:
    (H, W, C), same dtype.
  """
  chex.assert_rank(image, 3)
  if pad == 0:
    return image
  height, width, channels = image.shape
  padded = jnp.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode='edge')
  offsets = jax.random.randint(key, (2,), 0, 2 * pad + 1)
  return jax.lax.dynamic_slice(padded, (offsets[0], offsets[1], 0), (height, width, channels))


def augment(obs: chex.Array, key: chex.PRNGKey, pad: int) -> chex.Array:
  """Independent random shifts of every image of a batch of any leading shape.

  Args:
    obs: (..., H, W, C) pixels, e.g. (H+1, B, 84, 84, 9) uint8.
    key: key of all the shifts (one is split off per image).
    pad: maximal shift in pixels (static).
  Returns:
    obs of the same shape and dtype.
  """
  chex.assert_rank(obs, {3, 4, 5, 6})
  lead, image_shape = obs.shape[:-3], obs.shape[-3:]
  flat = obs.reshape((-1,) + image_shape)
  keys = jax.random.split(key, flat.shape[0])
  shifted = jax.vmap(random_shift, in_axes=(0, 0, None))(flat, keys, pad)
  return shifted.reshape(lead + image_shape)
