"""experiments/paper.py: run names, and collecting runs that split a task's seeds over several calls."""
import csv
import json
import os
import sys
import types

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


class _FakeTraining:
  """Stands in for train.train_and_evaluate: each call runs `periods` periods of the run (or what is left)
  and writes their eval rows; `finished` reads the periods done."""

  def __init__(self, periods):
    self.periods, self.done, self.calls = periods, {}, []

  def train(self, config, workdir, *, resume, time_limit_s, update_s):
    assert resume
    self.calls.append((os.path.basename(workdir), time_limit_s, update_s))
    os.makedirs(workdir, exist_ok=True)
    chunks = config.env_steps // config.eval_every
    start = self.done.get(workdir, 0)
    self.done[workdir] = min(chunks, start + self.periods)
    _eval(os.path.join(workdir, 'eval.csv'),
          [(config.eval_every * (c + 1), config.seed, 1.0, 1.0) for c in range(self.done[workdir])])
    return []

  def finished(self, workdir, chunks):
    return self.done.get(workdir, 0) == chunks


def _split_configs(seeds):
  from ccem_jax.config import Config
  out = []
  for s in seeds:
    config = Config(task='cartpole-swingup', seed=s, num_seeds=1, env_steps=30_000)
    out.append((config, paper.run_name(config.task, 'ccem', 'mjx', s, 1)))
  return out


def test_split_seed_runs_go_one_after_another_resume_and_skip_finished(tmp_path, monkeypatch):
  from ccem_jax import train
  fake = _FakeTraining(periods=2)  # a call gets through 2 of a run's 3 periods
  monkeypatch.setattr(train, 'train_and_evaluate', fake.train)
  monkeypatch.setattr(paper, 'finished', fake.finished)
  configs, root, out = _split_configs([0, 1]), str(tmp_path / 'runs'), str(tmp_path / 'out')
  paper.run(configs, out, root, time_limit_s=500, min_start_s=100, update_s=0.02)
  # Seed 0 stopped at the limit, so seed 1 waits; its files come back all the same.
  assert [c[0] for c in fake.calls] == ['cartpole-swingup__ccem__s0-0']
  assert fake.calls[0][2] == 0.02
  assert len(_read(os.path.join(out, 'cartpole-swingup__ccem__s0-0__eval.csv'))) == 2
  paper.run(configs, out, root, time_limit_s=500, min_start_s=100, update_s=None)
  # The next call finishes seed 0 and goes on to seed 1 with the time that is left.
  assert [c[0] for c in fake.calls[1:]] == ['cartpole-swingup__ccem__s0-0', 'cartpole-swingup__ccem__s1-1']
  assert 0 < fake.calls[2][1] <= 500
  paper.run(configs, out, root, time_limit_s=500, min_start_s=100, update_s=None)
  # Seed 0 is finished and skipped; seed 1 resumes.
  assert [c[0] for c in fake.calls[3:]] == ['cartpole-swingup__ccem__s1-1']
  assert [len(_read(os.path.join(out, f'cartpole-swingup__ccem__s{s}-{s}__eval.csv'))) for s in (0, 1)] == [3, 3]
  with open(os.path.join(out, 'cartpole-swingup__ccem__s1-1__config.json')) as f:  # how it was made
    made = json.load(f)
  assert (made['seed'], made['num_seeds'], made['env_steps']) == (1, 1, 30_000) and made['device']
  # A call after both finished trains nothing and copies nothing again (the tool returns 8 files a command).
  again = str(tmp_path / 'out_again')
  paper.run(configs, again, root, time_limit_s=500, min_start_s=100, update_s=None)
  assert len(fake.calls) == 4 and not os.path.exists(again)


def test_finished_runs_do_not_count_as_the_first_run_of_a_call(tmp_path, monkeypatch):
  from ccem_jax import train
  fake = _FakeTraining(periods=3)
  monkeypatch.setattr(train, 'train_and_evaluate', fake.train)
  monkeypatch.setattr(paper, 'finished', fake.finished)
  configs, root = _split_configs([0, 1]), str(tmp_path / 'runs')
  paper.run(configs[:1], str(tmp_path / 'out'), root, time_limit_s=500, min_start_s=100, update_s=None)
  # Less than min_start_s of limit: seed 1 still starts, as the call's first run (seed 0 is skipped).
  paper.run(configs, str(tmp_path / 'out2'), root, time_limit_s=50, min_start_s=100, update_s=None)
  assert [c[0] for c in fake.calls] == ['cartpole-swingup__ccem__s0-0', 'cartpole-swingup__ccem__s1-1']
  assert sorted(os.listdir(tmp_path / 'out2')) == [f'cartpole-swingup__ccem__s1-1__{p}'
                                                  for p in ('config.json', 'eval.csv')]


def test_a_later_seed_is_not_started_without_min_start_s_left(tmp_path, monkeypatch, capsys):
  from ccem_jax import train
  fake = _FakeTraining(periods=3)
  monkeypatch.setattr(train, 'train_and_evaluate', fake.train)
  monkeypatch.setattr(paper, 'finished', fake.finished)
  paper.run(_split_configs([0, 1]), str(tmp_path / 'out'), str(tmp_path / 'runs'), time_limit_s=50,
            min_start_s=100, update_s=None)
  assert [c[0] for c in fake.calls] == ['cartpole-swingup__ccem__s0-0']  # the first run always starts
  assert 'cartpole-swingup__ccem__s1-1: not started' in capsys.readouterr().out


@pytest.mark.parametrize('fit_runs', [False, True])
def test_fit_runs_starts_no_run_with_less_time_left_than_a_whole_run_took(tmp_path, monkeypatch, capsys,
                                                                          fit_runs):
  # A fake clock: each period of a run takes 100 s, so a whole 3-period run 300 s. With 700 s, seeds 0 and 1
  # finish at 600 s; seed 2 (100 s left, = min_start_s) would start and be cut after a period, unless fit_runs.
  from ccem_jax import train
  fake, clock = _FakeTraining(periods=3), [0.0]
  def timed_train(config, workdir, **kwargs):
    before = fake.done.get(workdir, 0)
    fake.train(config, workdir, **kwargs)
    clock[0] += 100.0 * (fake.done[workdir] - before)
  monkeypatch.setattr(train, 'train_and_evaluate', timed_train)
  monkeypatch.setattr(paper, 'finished', fake.finished)
  monkeypatch.setattr(paper, 'time', types.SimpleNamespace(time=lambda: clock[0]))
  paper.run(_split_configs([0, 1, 2]), str(tmp_path / 'out'), str(tmp_path / 'runs'), time_limit_s=700,
            min_start_s=100, update_s=None, fit_runs=fit_runs)
  started = [c[0][-4:] for c in fake.calls]
  if fit_runs:
    assert started == ['s0-0', 's1-1']
    assert 'cartpole-swingup__ccem__s2-2: not started, 100 s of the time limit left (min_start_s=100, a whole ' \
           'run of this call took 300 s)' in capsys.readouterr().out
  else:
    assert started == ['s0-0', 's1-1', 's2-2']


def test_queue_lists_the_planned_seeds_not_yet_stored_in_plan_order(tmp_path):
  results = tmp_path / 'results'
  (results / 'cartpole-swingup' / 'ccem').mkdir(parents=True)
  # Seeds 0 and 1 reached 100k; seed 2 stopped at 20k (a run cut short), so it is still to run.
  _eval(results / 'cartpole-swingup' / 'ccem' / 'eval.csv',
        [(100_000, 0, 700.0, 1.0), (100_000, 1, 600.0, 1.0), (20_000, 2, 90.0, 1.0)])
  plan = [('cartpole-swingup', 'ccem', 'mjx'), ('cheetah-run', 'ccem', 'mjx'),
          ('cartpole-swingup', 'ccem', 'dmc')]
  todo = paper.queue(str(results), 100_000, plan=plan, num_seeds=3)
  assert todo == [('cartpole-swingup', 'ccem', 'mjx', 2)] + [('cheetah-run', 'ccem', 'mjx', s) for s in range(3)] + [
      ('cartpole-swingup', 'ccem', 'dmc', s) for s in range(3)]


def test_queue_tasks_and_variants_keep_the_queue_to_those_in_plan_order(tmp_path):
  plan = [('cheetah-run', 'ccem', 'mjx'), ('cartpole-swingup', 'tdmpc', 'mjx'),
          ('cheetah-run', 'tdmpc', 'mjx'), ('cartpole-swingup', 'ccem', 'dmc')]
  todo = paper.queue(str(tmp_path), 100_000, plan=plan, num_seeds=2, tasks=['cartpole-swingup'])
  assert todo == [('cartpole-swingup', 'tdmpc', 'mjx', 0), ('cartpole-swingup', 'tdmpc', 'mjx', 1),
                  ('cartpole-swingup', 'ccem', 'dmc', 0), ('cartpole-swingup', 'ccem', 'dmc', 1)]
  assert len(paper.queue(str(tmp_path), 100_000, plan=plan, num_seeds=2)) == 8  # empty: every task
  with pytest.raises(ValueError,
                     match="invalid queue_tasks entry 'cartpole': allowed finger-spin, cartpole-swingup, "):
    paper.queue(str(tmp_path), 100_000, plan=plan, tasks=['cartpole'])
  todo = paper.queue(str(tmp_path), 100_000, plan=plan, num_seeds=1, variants=['tdmpc'])
  assert todo == [('cartpole-swingup', 'tdmpc', 'mjx', 0), ('cheetah-run', 'tdmpc', 'mjx', 0)]
  assert paper.queue(str(tmp_path), 100_000, plan=plan, num_seeds=1, tasks=['cheetah-run'],
                     variants=['tdmpc']) == [('cheetah-run', 'tdmpc', 'mjx', 0)]
  with pytest.raises(ValueError, match="invalid queue_variants entry 'td-mpc': allowed ccem, "):
    paper.queue(str(tmp_path), 100_000, plan=plan, variants=['td-mpc'])


def test_queue_configs_are_one_seed_runs_named_as_collect_reads_them(tmp_path):
  configs = paper.queue_configs({}, 100_000, results=str(tmp_path))  # physics=host unless --set says
  assert paper.queue_configs({'physics': 'mjx'}, 100_000, results=str(tmp_path))[0][0].physics == 'mjx'
  assert len(configs) == len(paper.PLAN) * paper.PLAN_SEEDS
  config, name = configs[0]
  assert (config.task, config.seed, config.num_seeds, config.physics) == ('cartpole-swingup', 0, 1, 'host')
  assert name == 'cartpole-swingup__ccem__s0-0'
  config, name = configs[-1]  # the dm_control run: physics is the mjx backend's option, not applied
  assert (config.backend, config.physics, name) == ('dmc', 'mjx', 'cartpole-swingup__ccem-dmc__s4-4')
  # Variants map onto the config as the CLI's flags do.
  by_name = {n: c for c, n in configs}
  assert by_name['cheetah-run__tdmpc__s0-0'].planner == 'tdmpc'
  assert not by_name['cheetah-run__tdmpc__s0-0'].contrastive
  assert not by_name['cheetah-run__non_contrastive__s0-0'].contrastive


def test_a_set_that_changes_results_needs_a_label_which_names_the_run():
  paper.check_label({'physics': 'host', 'seed_update': 'map'}, '')  # the paper's numbers either way
  with pytest.raises(ValueError, match='invalid set=encoder_dtype without --label'):
    paper.check_label({'physics': 'host', 'encoder_dtype': 'bfloat16'}, '')
  paper.check_label({'encoder_dtype': 'bfloat16'}, 'bf16')
  with pytest.raises(ValueError, match="invalid label='bf/16'"):
    paper.check_label({}, 'bf/16')
  assert paper.run_name('cartpole-swingup', 'ccem', 'mjx', 0, 2, 'bf16') == 'cartpole-swingup__ccem.bf16__s0-1'
  assert paper.run_name('cartpole-swingup', 'ccem', 'dmc', 0, 1, 'x') == 'cartpole-swingup__ccem-dmc.x__s0-0'


def test_paper_cli_rejects_an_unlabelled_result_changing_set_before_any_work(tmp_path):
  import subprocess
  out = tmp_path / 'out'
  proc = subprocess.run([sys.executable, os.path.join(os.path.dirname(paper.__file__), 'paper.py'), 'run',
                         f'--out={out}', f'--workroot={tmp_path}', '--set=encoder_dtype=bfloat16'],
                        capture_output=True, text=True, timeout=120)
  assert proc.returncode != 0
  assert proc.stderr.strip().splitlines()[-1].startswith('error: invalid set=encoder_dtype without --label')
  assert os.listdir(tmp_path) == []


def test_queue_workers_split_the_runs_between_them(tmp_path):
  every = [n for _, n in paper.queue_configs({}, 100_000, results=str(tmp_path))]
  parts = [[n for _, n in paper.queue_configs({}, 100_000, results=str(tmp_path), worker=w, workers=3)]
           for w in range(3)]
  assert sorted(sum(parts, [])) == sorted(every)
  assert parts[0][:2] == every[0:4:3]


def test_a_diverged_run_is_reported_and_skipped_and_the_queue_goes_on(tmp_path, monkeypatch):
  from ccem_jax import train
  fake = _FakeTraining(periods=3)

  def train_or_diverge(config, workdir, **kw):
    if config.seed == 0:
      os.makedirs(workdir, exist_ok=True)
      raise train.DivergenceError('non-finite loss for seed(s) [0] before env step 20000')
    return fake.train(config, workdir, **kw)

  monkeypatch.setattr(train, 'train_and_evaluate', train_or_diverge)
  monkeypatch.setattr(paper, 'finished', fake.finished)
  out, root = str(tmp_path / 'out'), str(tmp_path / 'runs')
  paper.run(_split_configs([0, 1]), out, root, time_limit_s=500, min_start_s=100, update_s=None)
  with open(os.path.join(out, 'cartpole-swingup__ccem__s0-0__diverged.txt')) as f:
    assert 'non-finite loss' in f.read()
  assert [c[0] for c in fake.calls] == ['cartpole-swingup__ccem__s1-1']  # seed 1 still ran
  monkeypatch.setattr(train, 'train_and_evaluate', lambda *a, **k: pytest.fail('retrained'))
  paper.run(_split_configs([0, 1]), out, root, time_limit_s=500, min_start_s=100, update_s=None)


def test_config_json_carries_each_calls_software_but_not_a_half_written_line(tmp_path):
  with open(tmp_path / 'versions.jsonl', 'w') as f:
    f.write(json.dumps(dict(env_step=0, versions=dict(jax='0.10.2'))) + '\n')
    f.write(json.dumps(dict(env_step=320, versions=dict(jax='0.11.2'))) + '\n')
    f.write('{"env_step": 640, "vers')  # a kill mid-write
  assert paper._software(str(tmp_path)) == [dict(env_step=0, versions=dict(jax='0.10.2')),
                                            dict(env_step=320, versions=dict(jax='0.11.2'))]
  assert paper._software(str(tmp_path / 'no_run')) == []
