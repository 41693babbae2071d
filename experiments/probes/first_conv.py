r"""Probe: the encoder's first conv layer alone (7x7, stride 2, 84x84x9 -> 39x39x32), forward and weight
gradient, under formulations that give the same outputs, on one device.

  python experiments/probes/first_conv.py [--images=1536] [--repeats=10]

Why: on an H100 this layer is over half the update's kernel time, its cuDNN kernels at 4-8 % of the TF32 peak
(BUILD_NOTES.md "GPU, session 40"); the space-to-depth stem made the encoder faster and the update slower
("GPU, session 41"). Formulations (float32 throughout, the library's default):
  direct     lax.conv_general_dilated NHWC / HWIO, as ccem_jax/networks.py (encoder_stem=direct)
  pad16      the 9 input channels zero-padded to 16 (input and kernel), a width tensor-core kernels tile
  s2d        the library's encoder_stem=space_to_depth (stride-1 4x4 conv over 42x42x36)
  patches    im2col: lax.conv_general_dilated_patches (39x39x441 per image) then one matmul with the kernel
The conv has no bias (the library's nn.Conv adds one). Each is timed on `frames(obs)` = x / 255 - 0.5 of
uint8 frames (the library's encoder takes x / 255; either is one elementwise op XLA fuses into the conv's
input) for `forward` (sum of relu(conv)^2)
and `weight grad` (the gradient of that sum with respect to the kernel only: the update never needs the
input's gradient). Median of --repeats calls after a warm-up. Before timing, each formulation's outputs and
kernel gradient are checked against direct's (max |diff| printed, relative to max |direct|).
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

_IMAGES = flags.DEFINE_integer('images', 1536, 'Images per call (the inverse handle of one update: 6 x 256).')
_REPEATS = flags.DEFINE_integer('repeats', 10, 'Timed calls per measurement.')
_DN = ('NHWC', 'HWIO', 'NHWC')


def direct(x, w):
  return lax.conv_general_dilated(x, w, (2, 2), 'VALID', dimension_numbers=_DN)


def pad16(x, w):
  extra = 16 - x.shape[-1]
  x = jnp.pad(x, ((0, 0), (0, 0), (0, 0), (0, extra)))
  w = jnp.pad(w, ((0, 0), (0, 0), (0, extra), (0, 0)))
  return direct(x, w)


def s2d(x, w):
  return lax.conv_general_dilated(space_to_depth(x), stride2_kernel_to_depth(w), (1, 1), 'VALID',
                                  dimension_numbers=_DN)


def patches(x, w):
  """im2col; the patch feature order of conv_general_dilated_patches is (C, kh, kw), channel-major."""
  p = lax.conv_general_dilated_patches(x, w.shape[:2], (2, 2), 'VALID', dimension_numbers=_DN)
  kernel = jnp.transpose(w, (2, 0, 1, 3)).reshape(-1, w.shape[-1])  # (C * kh * kw, out)
  return p @ kernel


FORMULATIONS = {'direct': direct, 'pad16': pad16, 's2d': s2d, 'patches': patches}


def frames(obs):
  """uint8 frames (N, 84, 84, 9) -> float32 conv inputs."""
  return obs.astype(jnp.float32) / 255.0 - 0.5


def loss(conv, w, obs):
  return jnp.sum(jax.nn.relu(conv(frames(obs), w)) ** 2)


def main(argv):
  del argv
  key_w, key_obs = jax.random.split(jax.random.PRNGKey(0))
  w = 0.05 * jax.random.normal(key_w, (7, 7, 9, 32))
  obs = jax.random.randint(key_obs, (_IMAGES.value, 84, 84, 9), 0, 255).astype(jnp.uint8)
  x = frames(obs)
  reference = jax.jit(direct)(x, w)
  reference_grad = None
  print(f'# {jax.devices()[0].device_kind}; {_IMAGES.value} images, float32 (default matmul precision)')
  for name, conv in FORMULATIONS.items():
    forward = jax.jit(lambda w_, o, c=conv: loss(c, w_, o)).lower(w, obs).compile()
    weight_grad = jax.jit(jax.grad(lambda w_, o, c=conv: loss(c, w_, o))).lower(w, obs).compile()
    grad = weight_grad(w, obs)
    reference_grad = grad if reference_grad is None else reference_grad  # direct comes first
    out_diff = float(jnp.max(jnp.abs(jax.jit(conv)(x, w) - reference)) / jnp.max(jnp.abs(reference)))
    grad_diff = float(jnp.max(jnp.abs(grad - reference_grad)) / jnp.max(jnp.abs(reference_grad)))
    for what, fn in (('forward', forward), ('weight grad', weight_grad)):
      seconds = median_seconds(fn, w, obs, repeats=_REPEATS.value)
      print(f'{name:8s} {what:12s} {1e3 * seconds:8.3f} ms   (vs direct: outputs {out_diff:.1e}, '
            f'kernel grad {grad_diff:.1e} relative)', flush=True)


if __name__ == '__main__':
  app.run(main)
