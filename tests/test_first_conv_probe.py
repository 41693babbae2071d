"""experiments/probes/first_conv.py: every formulation of the first conv layer is the direct conv."""
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments', 'probes'))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'experiments'))
import first_conv  # pylint: disable=wrong-import-position


@pytest.mark.parametrize('name', ['pad16', 's2d', 'patches'])
def test_formulation_gives_the_direct_outputs_and_kernel_gradient(name):
  key_w, key_obs = jax.random.split(jax.random.PRNGKey(3))
  w = 0.05 * jax.random.normal(key_w, (7, 7, 9, 32))
  obs = jax.random.randint(key_obs, (2, 84, 84, 9), 0, 255).astype(jnp.uint8)
  x = first_conv.frames(obs)
  conv = first_conv.FORMULATIONS[name]
  out, reference = jax.jit(conv)(x, w), jax.jit(first_conv.direct)(x, w)
  assert out.shape == reference.shape == (2, 39, 39, 32)
  np.testing.assert_allclose(out, reference, atol=1e-5)
  grad = jax.grad(lambda w_: first_conv.loss(conv, w_, obs))(w)
  reference_grad = jax.grad(lambda w_: first_conv.loss(first_conv.direct, w_, obs))(w)
  scale = float(jnp.max(jnp.abs(reference_grad)))
  np.testing.assert_allclose(grad, reference_grad, rtol=1e-4, atol=1e-4 * scale)
