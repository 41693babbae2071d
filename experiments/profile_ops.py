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


def profile(compiled, *args, top: int = 15, kinds: int = 8):
  """Per-op device time of one call of `compiled` (a `jax.stages.Compiled`); returns printable lines.

  Lines: the call's wall time, its summed device-event time and event count (device time well below wall
  time means the device waits on launches or the host); the timeline (`timeline`: how much of the wall lies
  outside the events' span and how much of the span is idle between events); the `kinds` op kinds
  (`op_kind`) with most time, with their event counts; then the `top` ops by time with their share.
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
  events = []  # (op, start_ns, end_ns)
  for plane in data.planes:
    if on_device != plane.name.startswith('/device:'):
      continue
    for line in plane.lines:
      if on_device and not line.name.startswith('Stream'):
        continue  # Derived lines (XLA Ops / Modules) repeat the stream's kernels.
      for event in line.events:
        stats = dict(event.stats)
        if 'hlo_op' in stats:
          op = stats['hlo_op']
        elif on_device:  # A kernel without its HLO op (e.g. replayed from a CUDA graph).
          op = f'kernel {event.name[:60]}'
        else:
          continue
        events.append((labels.get(op, op), event.start_ns, event.end_ns))
  # Control-flow ops' events span the ops inside them (host traces): not counted.
  events = [e for e in events if e[0].split(' ')[0] not in _CONTROL_FLOW]
  by_label = collections.defaultdict(float)
  by_kind = collections.defaultdict(lambda: [0, 0.0])
  for label, start, end in events:
    by_label[label] += (end - start) * 1e-9
    kind = by_kind[op_kind(label)]
    kind[0] += 1
    kind[1] += (end - start) * 1e-9
  busy = sum(by_label.values())
  t = timeline([(start, end) for _, start, end in events], wall)
  lines = [f'  profile: wall {1e3 * wall:.2f} ms, device events {1e3 * busy:.2f} ms in {len(events)} events '
           f'({"device" if on_device else "host"} trace)',
           f'  timeline: events span {1e3 * t["span_s"]:.2f} ms ({1e3 * t["outside_s"]:.2f} ms of the wall '
           f'before the first or after the last); inside it nothing runs for {1e3 * t["idle_s"]:.2f} ms in '
           f'{t["gaps"]} gaps (median {1e6 * t["median_gap_s"]:.1f} us, largest {1e6 * t["max_gap_s"]:.1f} us)',
           '  by kind: ' + '; '.join(
               f'{n} x {kind} {1e3 * seconds:.2f} ms' for kind, (n, seconds) in
               sorted(by_kind.items(), key=lambda kv: -kv[1][1])[:kinds])]
  for label, seconds in sorted(by_label.items(), key=lambda kv: -kv[1])[:top]:
    lines.append(f'    {1e3 * seconds:9.3f} ms {100 * seconds / max(busy, 1e-12):5.1f}%  {label}')
  return lines


def op_kind(label: str) -> str:
  """The kind of an `hlo_labels` label: its opcode or custom-call target, with a fusion's kind."""
  words = label.split(' ')
  return ' '.join(words[:2]) if words[0] == 'fusion' and words[1:2] and words[1].startswith('k') \
      else words[0]


def timeline(intervals: list, wall_s: float) -> dict:
  """Where a call's wall time goes, from its events' (start_ns, end_ns) intervals (any order, overlapping
  across streams allowed).

  Returns span_s (first start to last end), outside_s (wall_s - span_s: launch before the first event and
  the sync after the last), busy_s (the union of the intervals), idle_s (span_s - busy_s: the device idle
  between events, e.g. waiting for kernel launches), gaps (how many idle stretches), median_gap_s and
  max_gap_s (0 without gaps).
  """
  if not intervals:
    return dict(span_s=0.0, outside_s=wall_s, busy_s=0.0, idle_s=0.0, gaps=0, median_gap_s=0.0,
                max_gap_s=0.0)
  intervals = sorted(intervals)
  gaps, busy = [], 0
  cur_start, cur_end = intervals[0]
  for start, end in intervals[1:]:
    if start > cur_end:
      busy += cur_end - cur_start
      gaps.append(start - cur_end)
      cur_start, cur_end = start, end
    else:
      cur_end = max(cur_end, end)
  busy += cur_end - cur_start
  span = cur_end - intervals[0][0]  # cur_end: the latest end of all
  return dict(span_s=span * 1e-9, outside_s=wall_s - span * 1e-9, busy_s=busy * 1e-9,
              idle_s=(span - busy) * 1e-9, gaps=len(gaps),
              median_gap_s=statistics.median(gaps) * 1e-9 if gaps else 0.0,
              max_gap_s=max(gaps) * 1e-9 if gaps else 0.0)
