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
  assert lines[1].startswith('  timeline: events span ')
  assert lines[2].startswith('  by kind: ') and ' x ' in lines[2]
  ops = lines[3:]
  assert any('dot_general' in line for line in ops), lines
  shares = [float(line.split('%')[0].split()[-1]) for line in ops]
  assert 99.0 <= sum(shares) <= 100.5  # every op of this small program is listed


def test_timeline_splits_wall_into_outside_busy_and_idle():
  # Two streams: [0, 10] and [5, 20] overlap (busy 20), then idle 20-30, [30, 35], idle 35-45, [45, 50].
  t = profile_ops.timeline([(45, 50), (0, 10), (30, 35), (5, 20)], wall_s=80e-9)
  assert t['gaps'] == 2
  for key, want in (('span_s', 50e-9), ('outside_s', 30e-9), ('busy_s', 30e-9), ('idle_s', 20e-9),
                    ('median_gap_s', 10e-9), ('max_gap_s', 10e-9)):
    assert abs(t[key] - want) < 1e-15, (key, t[key])
  # A kernel nested inside another leaves no gap.
  assert profile_ops.timeline([(0, 100), (10, 20)], wall_s=1e-7)['gaps'] == 0
  assert profile_ops.timeline([], wall_s=1.0)['outside_s'] == 1.0


def test_op_kind_keeps_a_fusions_kind():
  assert profile_ops.op_kind('fusion kLoop f32[4] | a/b') == 'fusion kLoop'
  assert profile_ops.op_kind('__cudnn$convBackwardFilter (f32[32,7,7,9], u8[8]) | Conv_0/c') == \
      '__cudnn$convBackwardFilter'
  assert profile_ops.op_kind('kernel sm90_xmma_gemm') == 'kernel'
