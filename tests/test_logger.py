"""RunLogger's files: after a kill, rows past the last checkpoint and half-written last lines are dropped;
each call's software versions are recorded, and a resume under others is noted."""
import csv
import io
import json

import jax

from ccem_jax.logger import SOFTWARE, RunLogger, software_versions


def _eval(workdir):
  with open(workdir / 'eval.csv', newline='') as f:
    return [(int(r['env_step']), int(r['seed'])) for r in csv.DictReader(f)]


def _metrics(workdir):
  with open(workdir / 'metrics.jsonl') as f:
    return [json.loads(line)['env_step'] for line in f]


def _three_periods(workdir):
  logger = RunLogger(str(workdir))
  for step in (10, 20, 30):
    logger.eval_rows(step, [0, 1], [1.0, 2.0], wall_time=float(step))
    logger.metrics_rows([dict(env_step=step, seed=0, total=0.5)])
  return logger


def test_truncate_drops_rows_after_the_step(tmp_path):
  logger = _three_periods(tmp_path)
  logger.truncate_after(20)
  assert _eval(tmp_path) == [(10, 0), (10, 1), (20, 0), (20, 1)]
  assert _metrics(tmp_path) == [10, 20]
  logger.eval_rows(30, [0], [3.0], wall_time=30.0)  # appends after the header and the kept rows
  assert _eval(tmp_path)[-1] == (30, 0)
  logger.truncate_after(0)  # resumed before any checkpoint: the header alone
  assert _eval(tmp_path) == [] and _metrics(tmp_path) == []
  assert not list(tmp_path.glob('*.tmp'))


def test_truncate_drops_half_written_last_lines(tmp_path):
  logger = _three_periods(tmp_path)
  with open(tmp_path / 'eval.csv', 'a') as f:  # a kill in the middle of the 40th step's rows
    f.write('40,0,3.5')
  with open(tmp_path / 'metrics.jsonl', 'a') as f:
    f.write('{"env_step": 40, "seed": 0, "tot')
  logger.truncate_after(40)
  assert _eval(tmp_path) == [(s, seed) for s in (10, 20, 30) for seed in (0, 1)]
  assert _metrics(tmp_path) == [10, 20, 30]
  logger.metrics_rows([dict(env_step=40, seed=0, total=0.25)])  # the next row starts on its own line
  assert _metrics(tmp_path) == [10, 20, 30, 40]


def test_software_lines_note_a_resume_under_other_versions(tmp_path):
  logger = RunLogger(str(tmp_path), stream=io.StringIO())
  versions = dict(software_versions(), device='cpu: cpu')
  assert set(versions) == {'python', 'cpu', 'device', *SOFTWARE} and versions['jax'] == jax.__version__
  assert logger.software(0, versions, resume=False) is None  # a fresh run: nothing to compare with
  assert logger.software(640, versions, resume=True) is None  # resumed under the same software
  note = logger.software(960, dict(versions, mujoco='0.0.1'), resume=True)
  assert note == (f'note: resumed at env step 960 with other software than the previous call: '
                  f'mujoco {versions["mujoco"]} -> 0.0.1')
  with open(tmp_path / 'versions.jsonl') as f:
    rows = [json.loads(line) for line in f]
  assert [r['env_step'] for r in rows] == [0, 640, 960] and rows[2]['versions']['mujoco'] == '0.0.1'
  # A run started anew in the same folder keeps no line of the old one.
  assert logger.software(0, versions, resume=False) is None
  with open(tmp_path / 'versions.jsonl') as f:
    assert [json.loads(line)['env_step'] for line in f] == [0]
