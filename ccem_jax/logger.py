"""Host-side run outputs: eval.csv, metrics.jsonl, versions.jsonl and a terminal progress line."""
from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
import time
from typing import Iterable, Mapping, TextIO

EVAL_COLUMNS = ('env_step', 'seed', 'return', 'wall_time')
# The distributions a run's numbers depend on, recorded per call in versions.jsonl (pip names).
SOFTWARE = ('jax', 'jaxlib', 'flax', 'optax', 'chex', 'orbax-checkpoint', 'mujoco', 'mujoco-mjx', 'dm-control',
            'numpy')


def software_versions() -> dict[str, str]:
  """Python's version, the CPU and each SOFTWARE distribution's version, as installed ('not installed' where
  absent). Read from the installed metadata, first match on sys.path (so a PYTHONPATH folder of wheels wins,
  as it does for imports). The CPU is there because XLA compiles for the host's vector ISA, which moves CPU
  runs' numbers (BUILD_NOTES.md "Session 29: a new machine is a new draw of every seed")."""
  from importlib import metadata
  versions = {'python': platform.python_version(), 'cpu': _cpu()}
  for name in SOFTWARE:
    try:
      versions[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      versions[name] = 'not installed'
  return versions


def _cpu() -> str:
  """'<model name>, <n> cores, <widest of avx512f/avx2/avx>' from /proc/cpuinfo (Linux), else what the
  platform module says."""
  model, flags = platform.processor() or platform.machine(), set()
  if os.path.exists('/proc/cpuinfo'):
    with open('/proc/cpuinfo') as f:
      for line in f:
        key, _, value = line.partition(':')
        if key.strip() == 'model name':
          model = value.strip()
        elif key.strip() == 'flags':
          flags = set(value.split())
          break
  isa = next((f for f in ('avx512f', 'avx2', 'avx') if f in flags), 'no avx')
  return f'{model}, {os.cpu_count()} cores, {isa}'


class RunLogger:
  """Appends rows to `<workdir>/eval.csv` and `<workdir>/metrics.jsonl`; flushes after every write."""

  def __init__(self, workdir: str, *, stream: TextIO = sys.stderr):
    self.workdir = workdir
    self.eval_path = os.path.join(workdir, 'eval.csv')
    self.metrics_path = os.path.join(workdir, 'metrics.jsonl')
    self.versions_path = versions_path(workdir)
    self._stream = stream
    self._start = time.time()

  def truncate_after(self, env_step: int) -> None:
    """Drops rows written after `env_step` (by a run killed after its last checkpoint, or before its first:
    `env_step` 0), and a last line left half-written by a kill. Each file is replaced whole (written to a
    temporary file, then renamed), so a kill during this leaves it as it was."""
    if os.path.exists(self.eval_path):
      with open(self.eval_path, newline='') as f:
        rows = [r for r in csv.DictReader(f) if _complete_eval_row(r) and int(r['env_step']) <= env_step]
      self._write_eval(rows, path=self.eval_path + '.tmp', mode='w')
      os.replace(self.eval_path + '.tmp', self.eval_path)
    if os.path.exists(self.metrics_path):
      with open(self.metrics_path) as f:
        lines = [l for l in f if (row := _json_row(l)) is not None and row['env_step'] <= env_step]
      with open(self.metrics_path + '.tmp', 'w') as f:
        f.writelines(lines)
      os.replace(self.metrics_path + '.tmp', self.metrics_path)

  def _write_eval(self, rows: Iterable[Mapping], path: str | None = None, mode: str = 'a') -> None:
    path = path or self.eval_path
    new = mode == 'w' or not os.path.exists(path)
    with open(path, mode, newline='') as f:
      writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
      if new:
        writer.writeheader()
      writer.writerows(rows)

  def eval_rows(self, env_step: int, seeds: Iterable[int], returns: Iterable[float],
                wall_time: float) -> None:
    self._write_eval([dict(env_step=env_step, seed=s, **{'return': f'{r:.4f}'},
                           wall_time=f'{wall_time:.2f}') for s, r in zip(seeds, returns)])

  def metrics_rows(self, rows: Iterable[Mapping]) -> None:
    with open(self.metrics_path, 'a') as f:
      for row in rows:
        f.write(json.dumps({k: _jsonable(v) for k, v in row.items()}) + '\n')

  def software(self, env_step: int, versions: Mapping[str, str], *, resume: bool) -> str | None:
    """Appends one line {env_step, versions} to `<workdir>/versions.jsonl` for a call that trains from
    `env_step` on (a call that does not resume starts the file anew). Returns a one-line note naming what
    changed since the previous call's line (a resume under other software or on another device), else
    None."""
    if not resume and os.path.exists(self.versions_path):
      os.remove(self.versions_path)
    rows = read_versions(self.workdir)
    previous = rows[-1]['versions'] if rows else None
    with open(self.versions_path, 'a') as f:
      f.write(json.dumps(dict(env_step=env_step, versions=dict(versions))) + '\n')
    if previous is None:
      return None
    changed = [f'{k} {previous.get(k, "not recorded")} -> {v}' for k, v in versions.items()
               if previous.get(k) != v]
    return (f'note: resumed at env step {env_step} with other software than the previous call: '
            + ', '.join(changed)) if changed else None

  def progress(self, env_step: int, total: int, steps_per_s: float, message: str = '') -> None:
    """One progress line; redrawn in place on a terminal, one line per call otherwise."""
    frac = env_step / max(total, 1)
    eta = (total - env_step) / steps_per_s if steps_per_s > 0 else float('inf')
    bar = '#' * int(30 * frac) + '-' * (30 - int(30 * frac))
    eta_s = f'{int(eta // 60)}m{int(eta % 60):02d}s' if math.isfinite(eta) else '?'
    line = (f'[{bar}] {env_step}/{total} env steps | {steps_per_s:,.0f} env steps/s | ETA {eta_s}'
            f'{" | " + message if message else ""}')
    if self._stream.isatty():
      self._stream.write('\r' + line + ('\n' if env_step >= total else ''))
    else:
      self._stream.write(line + '\n')
    self._stream.flush()

  def message(self, text: str) -> None:
    """One line of text on its own line."""
    self._stream.write(('\n' if self._stream.isatty() else '') + text + '\n')
    self._stream.flush()


def versions_path(workdir: str) -> str:
  """Where a run's versions.jsonl lives."""
  return os.path.join(workdir, 'versions.jsonl')


def read_versions(workdir: str) -> list[dict]:
  """The rows of `<workdir>/versions.jsonl` (one per call: the env step it trained from, its software and
  device), without a half-written last line; [] when there is none."""
  path = versions_path(workdir)
  if not os.path.exists(path):
    return []
  with open(path) as f:
    return [row for line in f if (row := _json_row(line)) is not None]


def _complete_eval_row(row: Mapping) -> bool:
  """Whether a row of eval.csv was written whole (a kill mid-write leaves a short last line)."""
  try:
    int(row['env_step']), int(row['seed']), float(row['return']), float(row['wall_time'])
  except (TypeError, ValueError, KeyError):
    return False
  return True


def _json_row(line: str) -> dict | None:
  """A line of metrics.jsonl as a dict; None for a blank or half-written line."""
  try:
    row = json.loads(line)
  except json.JSONDecodeError:
    return None
  return row if isinstance(row, dict) and 'env_step' in row and line.endswith('\n') else None


def _jsonable(v):
  if isinstance(v, float):
    return v if math.isfinite(v) else str(v)
  return v
