"""experiments/report.py: results/table2.md from stored runs, beside the paper's numbers."""
import os
import shutil
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments'))
import report  # pylint: disable=wrong-import-position


def _eval(path, rows):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with open(path, 'w') as f:
    f.write('env_step,seed,return,wall_time\n')
    f.writelines(f'{s},{seed},{r},1.0\n' for s, seed, r in rows)


def test_table_reports_mean_std_and_seeds_at_100k_and_lists_labelled_runs_apart(tmp_path):
  shutil.copy(os.path.join(report.RESULTS, 'paper_table2.csv'), tmp_path / 'paper_table2.csv')
  # Two seeds at 100k (700, 600); a third seed only reached 50k, so it is not counted at 100k.
  _eval(str(tmp_path / 'cartpole-swingup' / 'ccem' / 'eval.csv'),
        [(50_000, 0, 300), (50_000, 1, 200), (50_000, 2, 100), (100_000, 0, 700), (100_000, 1, 600)])
  _eval(str(tmp_path / 'cartpole-swingup' / 'ccem.bf16' / 'eval.csv'), [(50_000, 0, 250)])
  report.main(str(tmp_path))
  table = (tmp_path / 'table2.md').read_text()
  row = next(l for l in table.splitlines() if l.startswith('| cartpole-swingup |'))
  assert row.split(' | ')[1:4] == ['753 ± 60', '747 ± 78', '650 ± 50, 2 seeds']
  assert '| cheetah-run | 362 ± 37 | 274 ± 69 | not run |' in table
  assert '| cartpole-swingup | ccem.bf16 | 250, 1 seed (at 50k) |' in table
  assert (tmp_path / 'cartpole-swingup.png').exists() and not (tmp_path / 'cheetah-run.png').exists()


def test_curve_mean_std_and_seed_count_from_an_eval_csv(tmp_path):
  from plot import num_seeds, read_curve  # pylint: disable=import-outside-toplevel
  path = str(tmp_path / 'eval.csv')
  _eval(path, [(10_000, 0, 100), (10_000, 1, 300), (20_000, 0, 500), (20_000, 2, 700)])
  steps, mean, std = read_curve(path)
  assert steps.tolist() == [10_000, 20_000] and mean.tolist() == [200, 600] and std.tolist() == [100, 100]
  assert num_seeds(path) == 3


def test_logged_diagnostics_at_100k_give_the_range_over_the_seeds_that_logged_them(tmp_path):
  import json  # pylint: disable=import-outside-toplevel
  shutil.copy(os.path.join(report.RESULTS, 'paper_table2.csv'), tmp_path / 'paper_table2.csv')
  run = tmp_path / 'cheetah-run' / 'ccem'
  _eval(str(run / 'eval.csv'), [(100_000, 0, 270), (100_000, 1, 150)])
  # Seed 0 ran before latent_scale was logged; rows at other steps are not read.
  (run / 'metrics_s0-0.jsonl').write_text('\n'.join(json.dumps(r) for r in [
      {'env_step': 90_000, 'seed': 0, 'value_loss': 99.0},
      {'env_step': 100_000, 'seed': 0, 'value_loss': 3.84, 'planner_std': 0.087}]) + '\n')
  (run / 'metrics_s1-1.jsonl').write_text(json.dumps(
      {'env_step': 100_000, 'seed': 1, 'value_loss': 8.72, 'planner_std': 0.11, 'latent_scale': 111.5}) + '\n')
  assert report.logged_at(str(run))['value_loss'] == [3.84, 8.72]
  report.main(str(tmp_path))
  table = (tmp_path / 'table2.md').read_text().splitlines()
  row = next(l for l in table if l.startswith('| cheetah-run | ccem |'))
  assert row == '| cheetah-run | ccem | 112 (1) | 3.84-8.72 (2) | - | 0.087-0.11 (2) | - | - |'


def test_gap_to_the_paper_in_its_stds_flags_a_shortfall_of_more_than_one_std(tmp_path):
  shutil.copy(os.path.join(report.RESULTS, 'paper_table2.csv'), tmp_path / 'paper_table2.csv')
  # cartpole: paper CCEM 753 ± 60, TD-MPC 747 ± 78. Ours CCEM 650 (-103, -1.7 std); TD-MPC 700 (-47, -0.6 std).
  _eval(str(tmp_path / 'cartpole-swingup' / 'ccem' / 'eval.csv'), [(100_000, 0, 700), (100_000, 1, 600)])
  _eval(str(tmp_path / 'cartpole-swingup' / 'tdmpc' / 'eval.csv'), [(100_000, 0, 700)])
  _eval(str(tmp_path / 'cheetah-run' / 'ccem' / 'eval.csv'), [(90_000, 0, 280)])  # stopped short of 100k
  report.main(str(tmp_path))
  table = (tmp_path / 'table2.md').read_text().splitlines()
  assert ('| cartpole-swingup | -103 (-1.7 std), 2 seeds: short by more than one std | -47 (-0.6 std), 1 seed '
          '| not run |') in table
  assert '| cheetah-run | not at 100k yet (90k) | not run | not run |' in table
  assert not any(l.startswith('| finger-spin | not run | not run | not run |') for l in table)


def test_welch_p_is_the_student_t_tail_with_welchs_degrees_of_freedom():
  # Two seeds each with sample variance 1: t = (1 - 5) / sqrt(1/2 + 1/2) = -2 sqrt(2), df = 1 / (1/4 + 1/4) = 2,
  # and for df = 2 the two-sided tail is 1 - |t| / sqrt(2 + t^2) = 1 - sqrt(8 / 10).
  t, df, p = report.welch([0, 2], [4, 6])
  assert abs(t + 8 ** 0.5) < 1e-12 and abs(df - 2) < 1e-12 and abs(p - (1 - 0.8 ** 0.5)) < 1e-12
  assert report.welch([4, 6], [0, 2])[2] == p  # two-sided: the order of the arms does not change p


def test_variants_are_compared_only_where_both_have_two_seeds_at_100k(tmp_path):
  shutil.copy(os.path.join(report.RESULTS, 'paper_table2.csv'), tmp_path / 'paper_table2.csv')
  _eval(str(tmp_path / 'cartpole-swingup' / 'ccem' / 'eval.csv'), [(100_000, 0, 0), (100_000, 1, 2)])
  _eval(str(tmp_path / 'cartpole-swingup' / 'tdmpc' / 'eval.csv'), [(100_000, 1, 6), (100_000, 0, 4)])
  # One seed at 100k (the other stopped at 90k): no comparison with it.
  _eval(str(tmp_path / 'cartpole-swingup' / 'non_ccem' / 'eval.csv'), [(90_000, 1, 9), (100_000, 0, 5)])
  report.main(str(tmp_path))
  table = (tmp_path / 'table2.md').read_text().splitlines()
  assert '| cartpole-swingup | ccem - tdmpc | -4 | 2, 2 | -2.83 | 2.0 | 0.106 |' in table
  assert not any('non_ccem -' in l or '- non_ccem' in l for l in table)


def test_welch_without_any_spread_gives_nan_not_a_division_error():
  assert all(x != x for x in report.welch([3, 3], [3, 3]))
