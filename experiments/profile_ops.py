"""How long a compiled JAX call takes (`median_seconds`) and where it spends its device time (`profile`).

`profile(compiled, *args)` runs `compiled` once under `jax.profiler.trace`, reads the trace back with
`jax.profiler.ProfileData`, and attributes every device event that names its HLO op (`hlo_op` stat) to
that op of the compiled program. Each op is labelled from the program's HLO text: its opcode (or the
cuDNN / cuBLAS custom-call target) and the JAX operation it came from (`op_name` metadata). Used by
`benchmark.py --profile`; nothing here asserts anything. `update_batch` is the random replay batch the update
benchmarks (benchmark.py, probes/) time the update on.
"""
import collections
import glob
import re
import statistics
import tempfile
import time

_INSTRUCTION = re.compile(r'^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*?)\s([a-z][a-z0-9\-]*)\(')
_LAYOUT = re.compile(r'\{[^{}]*\}')
_TARGET = re.compile(r'custom_call_target="([^"]+)"')
_OP_NAME = re.compile(r'op_name="([^"]+)"')
_KIND = re.compile(r'kind=(k\w+)')
_CONTROL_FLOW = ('while', 'conditional', 'call')


def median_seconds(compiled, *args, repeats: int) -> float:
  """Median wall seconds of `repeats` calls of `compiled` after one warm-up call, each call blocked on."""
  import jax
  jax.block_until_ready(compiled(*args))
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    times.append(time.perf_counter() - t0)
  return statistics.median(times)


def update_batch(config, obs_shape: tuple, action_dim: int, key):
  """A random replay `Batch` of `config`'s (H+1, B) slices: uint8 pixels (or normal states), uniform
  actions in [-1, 1] and rewards in [0, 1], unit importance weights."""
  import jax
  import jax.numpy as jnp
  from ccem_jax.replay import Batch
  H, B = config.horizon, config.batch_size
  if config.obs == 'pixels':
    obs = jax.random.randint(key, (H + 1, B) + obs_shape, 0, 255).astype(jnp.uint8)
  else:
    obs = jax.random.normal(key, (H + 1, B) + obs_shape)
  return Batch(obs=obs, action=jax.random.uniform(key, (H, B, action_dim), minval=-1, maxval=1),
               reward=jax.random.uniform(key, (H, B)), weights=jnp.ones(B),
               indices=jnp.arange(B, dtype=jnp.int32))


def hlo_labels(hlo_text: str) -> dict:
  """{instruction name: 'opcode-or-target output-shape | jax op'} for every instruction of an HLO text."""
  labels = {}
  for line in hlo_text.splitlines():
    match = _INSTRUCTION.match(line)
    if not match:
      continue
    name, shape, opcode = match.groups()
    shape = _LAYOUT.sub('', shape)
    target = _TARGET.search(line)
    kind = _KIND.search(line)
    op = target.group(1) if target else opcode + (f' {kind.group(1)}' if kind and opcode == 'fusion'
                                                   else '')
    op_name = _OP_NAME.search(line)
    # The last two path components of the JAX op name: e.g. 'transpose(jvp(conv_general_dilated))'.
    source = '/'.join(op_name.group(1).split('/')[-2:]) if op_name else ''
    labels[name] = f'{op} {shape[:48]} | {source}'
  return labels


def profile(compiled, *args, top: int = 15):
  """Per-op device time of one call of `compiled` (a `jax.stages.Compiled`); returns printable lines.

  Lines: the call's wall time, its summed device-event time and event count (device time well below wall
  time means the device waits on launches or the host), then the `top` ops by time with their share.
  """
  import jax
  from jax.profiler import ProfileData
  jax.block_until_ready(compiled(*args))
  labels = hlo_labels(compiled.as_text())
  logdir = tempfile.mkdtemp(prefix='ccem_profile_')
  with jax.profiler.trace(logdir):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    wall = time.perf_counter() - t0
  paths = glob.glob(f'{logdir}/**/*.xplane.pb', recursive=True)
  if not paths:
    return [f'  profile: no trace written under {logdir}']
  data = ProfileData.from_file(paths[0])
  on_device = any(plane.name.startswith('/device:') for plane in data.planes)
  per_op = collections.defaultdict(float)
  count = 0
  for plane in data.planes:
    if on_device != plane.name.startswith('/device:'):
      continue
    for line in plane.lines:
      if on_device and not line.name.startswith('Stream'):
        continue  # Derived lines (XLA Ops / Modules) repeat the stream's kernels.
      for event in line.events:
        stats = dict(event.stats)
        if 'hlo_op' in stats:
          per_op[stats['hlo_op']] += event.duration_ns * 1e-9
        elif on_device:  # A kernel without its HLO op (e.g. replayed from a CUDA graph).
          per_op[f'kernel {event.name[:60]}'] += event.duration_ns * 1e-9
        else:
          continue
        count += 1
  by_label = collections.defaultdict(float)
  for op, seconds in per_op.items():
    label = labels.get(op, op)
    if label.split(' ')[0] not in _CONTROL_FLOW:  # Their events span the ops inside them (host traces).
      by_label[label] += seconds
  busy = sum(by_label.values())
  lines = [f'  profile: wall {1e3 * wall:.2f} ms, device events {1e3 * busy:.2f} ms in {count} events '
           f'({"device" if on_device else "host"} trace)']
  for label, seconds in sorted(by_label.items(), key=lambda kv: -kv[1])[:top]:
    lines.append(f'    {1e3 * seconds:9.3f} ms {100 * seconds / max(busy, 1e-12):5.1f}%  {label}')
  return lines
