"""experiments/profile_ops.py: HLO labels and the per-op profile of one compiled call (CPU)."""
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments'))
import profile_ops  # pylint: disable=wrong-import-position


def test_hlo_labels_parse_opcode_shape_target_and_jax_op():
  text = '\n'.join([
      '  %fusion.3 = f32[256,39,39,32]{3,2,1,0} fusion(%p0, %p1), kind=kLoop, calls=%f, '
      'metadata={op_name="jit(update)/jvp(PixelEncoder)/Conv_0/conv_general_dilated" source_file="x"}',
      '  ROOT %cc = (f32[8,8]{1,0}, s8[0]{0}) custom-call(%a), custom_call_target="__cublas$gemm"',
      '  %w = (s32[], f32[4]{0}) while(%t), condition=%c, body=%b',
  ])
  labels = profile_ops.hlo_labels(text)
  assert labels['fusion.3'] == 'fusion kLoop f32[256,39,39,32] | Conv_0/conv_general_dilated'
  assert labels['cc'] == '__cublas$gemm (f32[8,8], s8[0]) | '
  assert labels['w'].startswith('while ')


def test_profile_attributes_device_time_to_the_jitted_ops():
  f = jax.jit(lambda x: jnp.sin(x @ x).sum())
  x = jnp.ones((256, 256))
  lines = profile_ops.profile(f.lower(x).compile(), x, top=5)
  assert lines[0].startswith('  profile: wall ')
  assert any('dot_general' in line for line in lines[1:]), lines
  shares = [float(line.split('%')[0].split()[-1]) for line in lines[1:]]
  assert 99.0 <= sum(shares) <= 100.5  # every op of this small program is listed
