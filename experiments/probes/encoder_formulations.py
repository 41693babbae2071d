r"""Probe: the TD-MPC pixel encoder's forward and forward+backward under four formulations, on one device.

  python experiments/probes/encoder_formulations.py [--images=1536]

float32 or bfloat16 convs, and the first conv (7x7 stride 2 on 84x84x9) either direct or as space-to-depth
(the image folded into 42x42x36, the kernel zero-padded to 8x8 and folded into 4x4x36: the same outputs, a
stride-1 conv with 4x the input channels). Random weights; median of 10 calls. Numbers in BUILD_NOTES.md
("GPU, session 3"); nothing here is used by the library, whose `encoder_stem=space_to_depth` computes
the first conv the same way.
"""
import os
import sys

from absl import app
from absl import flags
import jax
import jax.numpy as jnp
from jax import lax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import median_seconds  # pylint: disable=wrong-import-position

from ccem_jax.networks import space_to_depth, stride2_kernel_to_depth  # pylint: disable=wrong-import-position

_IMAGES = flags.DEFINE_integer('images', 1536, 'Images per call ((H+1) x B of one update: 6 x 256).')
_DN = ('NHWC', 'HWIO', 'NHWC')


def space_to_depth_conv(x, w):
  """VALID stride-2 conv of x (N, H, W, C) as a stride-1 conv on the 2x2-folded image (the library's
  `encoder_stem=space_to_depth`, ccem_jax/networks.py)."""
  return lax.conv_general_dilated(space_to_depth(x), stride2_kernel_to_depth(w), (1, 1), 'VALID',
                                  dimension_numbers=_DN)


def encoder(params, obs, dtype, s2d):
  x = (obs.astype(jnp.float32) / 255.0 - 0.5).astype(dtype)
  for i, w in enumerate(params[:4]):
    w = w.astype(dtype)
    if i == 0 and s2d:
      x = space_to_depth_conv(x, w)
    else:
      x = lax.conv_general_dilated(x, w, (2, 2), 'VALID', dimension_numbers=_DN)
    x = jax.nn.relu(x)
  return x.reshape(x.shape[0], -1).astype(jnp.float32) @ params[4]


def main(argv):
  del argv
  keys = jax.random.split(jax.random.PRNGKey(0), 6)
  shapes = [(7, 7, 9, 32), (5, 5, 32, 32), (3, 3, 32, 32), (3, 3, 32, 32), (288, 50)]
  params = [0.05 * jax.random.normal(k, s) for k, s in zip(keys, shapes)]
  obs = jax.random.randint(keys[5], (_IMAGES.value, 84, 84, 9), 0, 255).astype(jnp.uint8)
  direct = jax.jit(lambda p, o: encoder(p, o, jnp.float32, False))(params, obs)
  folded = jax.jit(lambda p, o: encoder(p, o, jnp.float32, True))(params, obs)
  print(f'# {jax.devices()[0].device_kind}; space-to-depth vs direct, max |diff| '
        f'{float(jnp.max(jnp.abs(direct - folded))):.2e} (max |z| {float(jnp.max(jnp.abs(direct))):.2f})')
  for dtype in (jnp.float32, jnp.bfloat16):
    for s2d in (False, True):
      for what in ('forward', 'forward+backward'):
        loss = lambda p, o, d=dtype, f=s2d: jnp.sum(encoder(p, o, d, f) ** 2)
        fn = jax.jit(loss if what == 'forward' else jax.grad(loss))
        seconds = median_seconds(fn.lower(params, obs).compile(), params, obs, repeats=10)
        print(f'{jnp.dtype(dtype).name:8s} {"space-to-depth" if s2d else "direct":14s} {what:16s} '
              f'{_IMAGES.value} images {1e3 * seconds:8.3f} ms', flush=True)


if __name__ == '__main__':
  app.run(main)
