"""experiments/probes/walker_states_table.py: Welch's t test and the per-run rows of BUILD_NOTES.md."""
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments', 'probes'))
import walker_states_table  # pylint: disable=wrong-import-position


def test_welch_matches_a_hand_computed_case():
  # Means 11 and 1, variances 1 and 1, n = 3 each: se = sqrt(2 / 3), t = 10 / se,
  # df = (2 / 3)^2 / (2 (1 / 3)^2 / 2) = 4.
  t, p, df = walker_states_table.welch([10., 12., 11.], [0., 1., 2.])
  assert t == pytest.approx(10 / (2 / 3)**0.5)
  assert df == pytest.approx(4.0)
  assert p == pytest.approx(2.552167e-4, rel=1e-4)  # scipy.stats.ttest_ind(equal_var=False)
  t, p, df = walker_states_table.welch([1., 2., 3., 4.], [2., 4., 6., 8., 10.])
  assert (t, p, df) == pytest.approx((-2.251436, 0.0691336, 5.520788), rel=1e-5)


def test_rows_read_the_stored_run_files(tmp_path):
  steps = range(5_000, 100_001, 5_000)
  with open(tmp_path / 'ccem_s3_100k_eval.csv', 'w') as f:
    f.write('env_step,seed,return,wall_time\n')
    f.writelines(f'{s},3,{s / 100},{s / 10}\n' for s in steps)  # 800 first reached at 80k
  with open(tmp_path / 'ccem_s3_100k_metrics.jsonl', 'w') as f:
    for s in steps:
      f.write(json.dumps({'env_step': s, 'latent_scale': 2.0, 'consistency_loss': 0.5,
                          'planner_std': 0.25}) + '\n')
  (tmp_path / 'ccem_s3_eval.csv').write_text('env_step,seed,return,wall_time\n40000,3,1.0,1.0\n')  # 40k run
  returns, metrics = walker_states_table.load(str(tmp_path))
  assert list(returns) == ['ccem'] and list(returns['ccem']) == [3]
  row = walker_states_table.run_row('ccem', 3, returns['ccem'][3], metrics['ccem', 3])
  assert row == '| ccem | 3 | 400 | 600 | 800 | 1000 | 950 | 2.0 | 0.50 | 0.250 | 80k | 10000 |'
  # A 50k run's row: 20k / 30k / 40k / 50k and the mean of 45k-50k, its last metrics row at 50k.
  evals = {s: returns['ccem'][3][s] for s in range(5_000, 50_001, 5_000)} | {'wall': 5000.0}
  row = walker_states_table.run_row('ccem', 3, evals, metrics['ccem', 3][:10], run_steps=50_000)
  assert row == '| ccem | 3 | 200 | 300 | 400 | 500 | 475 | 2.0 | 0.50 | 0.250 | not by 50k | 5000 |'


def test_load_reads_only_the_runs_of_the_given_length(tmp_path):
  header = 'env_step,seed,return,wall_time\n'
  (tmp_path / 'tdmpc_s5_20k_eval.csv').write_text(header + '5000,5,10.0,1.0\n20000,5,900.0,4.0\n')
  (tmp_path / 'tdmpc_s5_100k_eval.csv').write_text(header + '100000,5,1.0,9.0\n')
  for run in ('20k', '100k'):
    (tmp_path / f'tdmpc_s5_{run}_metrics.jsonl').write_text('{"env_step": 5000}\n')
  returns, _ = walker_states_table.load(str(tmp_path), run_steps=20_000)
  assert {k: v for k, v in returns['tdmpc'][5].items() if k != 'wall'} == {5_000: 10.0, 20_000: 900.0}
  returns, _ = walker_states_table.load(str(tmp_path))
  assert 20_000 not in returns['tdmpc'][5] and returns['tdmpc'][5][100_000] == 1.0


def test_load_joins_folders_and_rejects_a_seed_stored_twice(tmp_path):
  header = 'env_step,seed,return,wall_time\n'
  for folder, seed in (('a', 0), ('b', 5), ('c', 5)):
    (tmp_path / folder).mkdir()
    (tmp_path / folder / f'ccem_s{seed}_100k_eval.csv').write_text(header + f'100000,{seed},{seed}.0,1.0\n')
    (tmp_path / folder / f'ccem_s{seed}_100k_metrics.jsonl').write_text('{"env_step": 100000}\n')
  returns, metrics = walker_states_table.load([str(tmp_path / 'a'), str(tmp_path / 'b')])
  assert sorted(returns['ccem']) == [0, 5] and returns['ccem'][5][100_000] == 5.0
  assert sorted(metrics) == [('ccem', 0), ('ccem', 5)]
  with pytest.raises(ValueError, match='ccem seed 5 is stored twice'):
    walker_states_table.load([str(tmp_path / d) for d in 'abc'])


def test_mean_from_averages_the_evaluations_from_a_step_on():
  evals = {80_000: 100.0, 85_000: 200.0, 90_000: 600.0, 75_000: 5000.0, 'wall': 9.0}
  assert walker_states_table.mean_from(evals, 80_000) == pytest.approx(300.0)
  assert walker_states_table.mean_from(evals, 90_000) == pytest.approx(600.0)
  with pytest.raises(ValueError, match='mean_from=95000'):
    walker_states_table.mean_from(evals, 95_000)
  assert walker_states_table.mean_from(evals, 80_000, 85_000) == pytest.approx(150.0)
  with pytest.raises(ValueError, match='mean_from=81000 with mean_to=84000'):
    walker_states_table.mean_from(evals, 81_000, 84_000)


def test_fisher_exact_matches_hand_computed_cases():
  # 0 of 5 against 2 of 5: the tables with 2 successes in all have 0, 1, 2 in the first row with probabilities
  # 10 / 45, 25 / 45, 10 / 45; those no more likely than the observed one sum to 20 / 45.
  assert walker_states_table.fisher_exact(0, 5, 2, 5) == pytest.approx(20 / 45)
  assert walker_states_table.fisher_exact(2, 5, 0, 5) == pytest.approx(20 / 45)
  assert walker_states_table.fisher_exact(5, 5, 0, 5) == pytest.approx(2 / 252)  # 2 / C(10, 5)
  assert walker_states_table.fisher_exact(2, 7, 2, 7) == pytest.approx(1.0)
  assert walker_states_table.fisher_exact(0, 5, 4, 10) == pytest.approx(0.2307692, rel=1e-6)  # scipy.stats


def test_keep_seeds_bounds_both_ends_and_drops_empty_variants():
  returns = {'values': {5: 'a', 10: 'b', 16: 'c', 17: 'd'}, 'values_temp': {5: 'e'}, 'tdmpc': {20: 'f'}}
  assert walker_states_table.keep_seeds(returns) == returns
  assert walker_states_table.keep_seeds(returns, max_seed=16) == {'values': {5: 'a', 10: 'b', 16: 'c'},
                                                                  'values_temp': {5: 'e'}}
  assert walker_states_table.keep_seeds(returns, 10, 16) == {'values': {10: 'b', 16: 'c'}}
