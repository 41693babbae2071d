"""experiments/paper.py: run names, and collecting runs that split a task's seeds over several calls."""
import csv
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments'))
import paper  # pylint: disable=wrong-import-position


def _eval(path, rows):
  with open(path, 'w', newline='') as f:
    writer = csv.writer(f)
    writer.writerow(['env_step', 'seed', 'return', 'wall_time'])
    writer.writerows(rows)


def _read(path):
  with open(path, newline='') as f:
    return [(int(r['env_step']), int(r['seed']), float(r['return'])) for r in csv.DictReader(f)]


def test_run_name_names_backend_and_seeds():
  assert paper.run_name('cartpole-swingup', 'ccem', 'mjx', 0, 5) == 'cartpole-swingup__ccem__s0-4'
  assert paper.run_name('cheetah-run', 'tdmpc', 'dmc', 3, 2) == 'cheetah-run__tdmpc-dmc__s3-4'


def test_collect_merges_the_seeds_of_split_runs_and_replaces_a_seed_collected_again(tmp_path):
  src, results = tmp_path / 'src', tmp_path / 'results'
  src.mkdir()
  _eval(src / 'cartpole-swingup__ccem__s0-1__eval.csv',
        [(10000, 0, 1.0, 5.0), (10000, 1, 2.0, 5.0), (20000, 0, 3.0, 9.0), (20000, 1, 4.0, 9.0)])
  (src / 'cartpole-swingup__ccem__s0-1__metrics.jsonl').write_text('{"env_step": 10000}\n')
  paper.collect(str(src), str(results))
  for f in src.iterdir():
    f.unlink()
  _eval(src / 'cartpole-swingup__ccem__s2-2__eval.csv', [(10000, 2, 5.0, 6.0), (20000, 2, 6.0, 8.0)])
  _eval(src / 'cartpole-swingup__ccem__s1-1__eval.csv', [(10000, 1, 7.0, 4.0)])  # seed 1 again
  paper.collect(str(src), str(results))

  run = results / 'cartpole-swingup' / 'ccem'
  assert _read(run / 'eval.csv') == [(10000, 0, 1.0), (10000, 1, 7.0), (10000, 2, 5.0), (20000, 0, 3.0),
                                     (20000, 2, 6.0)]
  assert (run / 'metrics_s0-1.jsonl').read_text() == '{"env_step": 10000}\n'
  assert sorted(os.listdir(run)) == ['eval.csv', 'metrics_s0-1.jsonl']  # no temporary file left


def test_collect_of_a_folder_without_run_files_exits_naming_it(tmp_path):
  with pytest.raises(SystemExit, match='invalid src'):
    paper.collect(str(tmp_path), str(tmp_path / 'results'))
