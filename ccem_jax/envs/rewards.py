"""dm_control's `rewards.tolerance` soft indicator, in jnp (jittable, any shape).

Port of dm_control/utils/rewards.py: 1 inside `bounds`, decaying with the distance to the nearest
bound, scaled so that the value at distance `margin` is `value_at_margin`.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

SIGMOIDS = ('gaussian', 'hyperbolic', 'long_tail', 'reciprocal', 'cosine', 'linear', 'quadratic',
            'tanh_squared')
_DEFAULT_VALUE_AT_MARGIN = 0.1


def _sigmoid(x, value_at_1: float, sigmoid: str):
  """1 at x == 0, `value_at_1` at |x| == 1; x: any shape, >= 0."""
  if sigmoid in ('cosine', 'linear', 'quadratic'):
    if not 0 <= value_at_1 < 1:
      raise ValueError(f'invalid value_at_margin={value_at_1!r}: allowed [0, 1) for {sigmoid}')
  elif not 0 < value_at_1 < 1:
    raise ValueError(f'invalid value_at_margin={value_at_1!r}: allowed (0, 1) for {sigmoid}')
  if sigmoid == 'gaussian':
    scale = math.sqrt(-2 * math.log(value_at_1))
    return jnp.exp(-0.5 * (x * scale)**2)
  if sigmoid == 'hyperbolic':
    scale = math.acosh(1 / value_at_1)
    return 1 / jnp.cosh(x * scale)
  if sigmoid == 'long_tail':
    scale = math.sqrt(1 / value_at_1 - 1)
    return 1 / ((x * scale)**2 + 1)
  if sigmoid == 'reciprocal':
    scale = 1 / value_at_1 - 1
    return 1 / (jnp.abs(x) * scale + 1)
  if sigmoid == 'cosine':
    scaled_x = x * (math.acos(2 * value_at_1 - 1) / math.pi)
    return jnp.where(jnp.abs(scaled_x) < 1, (1 + jnp.cos(jnp.pi * scaled_x)) / 2, 0.0)
  if sigmoid == 'linear':
    scaled_x = x * (1 - value_at_1)
    return jnp.where(jnp.abs(scaled_x) < 1, 1 - scaled_x, 0.0)
  if sigmoid == 'quadratic':
    scaled_x = x * math.sqrt(1 - value_at_1)
    return jnp.where(jnp.abs(scaled_x) < 1, 1 - scaled_x**2, 0.0)
  if sigmoid == 'tanh_squared':
    scale = math.atanh(math.sqrt(1 - value_at_1))
    return 1 - jnp.tanh(x * scale)**2
  raise ValueError(f'invalid sigmoid={sigmoid!r}: allowed {", ".join(SIGMOIDS)}')


def tolerance(x, bounds=(0.0, 0.0), margin: float = 0.0, sigmoid: str = 'gaussian',
              value_at_margin: float = _DEFAULT_VALUE_AT_MARGIN):
  """dm_control's `rewards.tolerance(x, bounds, margin, sigmoid, value_at_margin)`.

  Args:
    x: any shape, float.
    bounds: static (lower, upper), inclusive; may be infinite.
    margin: static >= 0; 0 gives the hard indicator of `bounds`.
    sigmoid: one of SIGMOIDS.
    value_at_margin: value at distance `margin` from the nearest bound.
  Returns:
    float32 array of x's shape, in [0, 1].
  """
  lower, upper = bounds
  if lower > upper:
    raise ValueError(f'invalid bounds={bounds!r}: allowed lower <= upper')
  if margin < 0:
    raise ValueError(f'invalid margin={margin!r}: allowed >= 0')
  x = jnp.asarray(x, jnp.float32)
  in_bounds = (lower <= x) & (x <= upper)
  if margin == 0:
    return jnp.where(in_bounds, 1.0, 0.0).astype(jnp.float32)
  distance = jnp.where(x < lower, lower - x, x - upper) / margin
  # Outside the bounds the distance is finite and > 0; inside it may be -inf (unbounded side).
  distance = jnp.where(in_bounds, 0.0, distance)
  return jnp.where(in_bounds, 1.0, _sigmoid(distance, value_at_margin, sigmoid)).astype(jnp.float32)
