r"""Builds results/table2.md (ours at 100k env steps beside the paper's CCEM and TD-MPC columns, each gap to the
paper in the paper's stds, our variants against each other by Welch's t-test, then what the learner logged at
100k: latent scale, losses, planner std, intrinsic reward) and one learning-curve PNG per task (ours vs the
paper's 100k point).

  python experiments/report.py            # reads results/<task>/<variant>/eval.csv

The paper's numbers are results/paper_table2.csv (a copy of Table 2). A run that has not reached 100k env
steps is reported at its last evaluation, with that step named; a missing run is written "not run".
"""
import csv
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from plot import plot_runs, read_curve  # pylint: disable=wrong-import-position

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, 'results')
TASKS = ('finger-spin', 'cartpole-swingup', 'reacher-easy', 'cheetah-run', 'walker-walk',
         'ball_in_cup-catch')
VARIANTS = ('ccem', 'non_contrastive', 'non_ccem', 'tdmpc', 'ccem-dmc')
# Period means of metrics.jsonl (train.py) that say how a run learned, for the shortfalls #6 asks about.
DIAGNOSTICS = ('latent_scale', 'value_loss', 'consistency_loss', 'planner_std', 'intrinsic_reward_mean',
               'max_intrinsic')


def paper_scores(steps: str = '100k', results: str = RESULTS) -> dict:
  scores = {}
  with open(os.path.join(results, 'paper_table2.csv')) as f:
    rows = csv.reader(line for line in f if not line.startswith('#'))
    for step, task, method, mean, std in rows:
      if step == steps:
        scores[task, method] = (float(mean), float(std))
  return scores


def ours_at(run: str, step: int = 100_000):
  """(step reported, mean, std over seeds, number of seeds) of the run's eval at `step` or its last."""
  steps, mean, std = read_curve(os.path.join(run, 'eval.csv'))
  i = int(np.searchsorted(steps, step)) if step in steps else len(steps) - 1
  with open(os.path.join(run, 'eval.csv')) as f:
    seeds = {r['seed'] for r in csv.DictReader(f) if int(r['env_step']) == int(steps[i])}
  return int(steps[i]), float(mean[i]), float(std[i]), len(seeds)


def cell(run: str) -> str:
  step, mean, std, n = ours_at(run)
  note = '' if step == 100_000 else f' (at {step // 1000}k)'
  if n == 1:  # one seed has no spread over seeds: a "± 0" would read as a measured std
    return f'{mean:.0f}, 1 seed{note}'
  return f'{mean:.0f} ± {std:.0f}, {n} seeds{note}'


# Our variant beside the paper's column it reproduces (the ablations have no number in the paper).
PAPER_OF = {'ccem': 'CCEM', 'tdmpc': 'TD-MPC', 'ccem-dmc': 'CCEM'}


def gap(run: str, paper_mean: float, paper_std: float) -> str:
  """Our 100k mean minus the paper's, also in the paper's stds; "short" where it is more than one std below
  (the shortfalls #6 asks to investigate). Runs that have not reached 100k are not compared."""
  step, mean, _, n = ours_at(run)
  if step != 100_000:
    return f'not at 100k yet ({step // 1000}k)'
  z = (mean - paper_mean) / paper_std
  verdict = ': short by more than one std' if z < -1 else ''
  return f'{mean - paper_mean:+.0f} ({z:+.1f} std), {n} seed{"s" if n > 1 else ""}{verdict}'


def returns_at(run: str, step: int = 100_000) -> list[float]:
  """Each seed's evaluation return (its mean over episodes) at `step`, in seed order."""
  with open(os.path.join(run, 'eval.csv')) as f:
    rows = [r for r in csv.DictReader(f) if int(r['env_step']) == step]
  return [float(r['return']) for r in sorted(rows, key=lambda r: int(r['seed']))]


def welch(a: list[float], b: list[float]) -> tuple[float, float, float]:
  """Welch's t-test of mean(a) - mean(b): (t, degrees of freedom, two-sided p), sample stds (ddof 1).

  p = I_{df / (df + t^2)}(df / 2, 1 / 2), the Student-t tail by the regularized incomplete beta function
  (jax.scipy, in float64), so no scipy is needed; it matches scipy.stats.ttest_ind(equal_var=False)."""
  import jax  # pylint: disable=import-outside-toplevel
  from jax.scipy.special import betainc  # pylint: disable=import-outside-toplevel
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
  if va + vb == 0:  # every seed of both arms alike: no spread to test against
    return float('nan'), float('nan'), float('nan')
  t = (a.mean() - b.mean()) / np.sqrt(va + vb)
  df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
  with jax.enable_x64(True):
    p = float(betainc(df / 2, 0.5, df / (df + t ** 2)))
  return float(t), float(df), p


# Pairs of our variants compared at 100k (first minus second): CCEM against its baseline, its ablations and
# the dm_control backend (whether the renderer changes the result), and each ablation against TD-MPC.
COMPARISONS = (('ccem', 'tdmpc'), ('ccem', 'non_contrastive'), ('ccem', 'non_ccem'), ('ccem', 'ccem-dmc'),
               ('non_contrastive', 'tdmpc'), ('non_ccem', 'tdmpc'))


def comparison_rows(results: str = RESULTS) -> list[str]:
  """One table row per COMPARISONS pair of a task where both variants have at least 2 seeds at 100k."""
  rows = []
  for task in TASKS:
    for first, second in COMPARISONS:
      runs = [os.path.join(results, task, v) for v in (first, second)]
      if not all(os.path.exists(os.path.join(r, 'eval.csv')) for r in runs):
        continue
      a, b = map(returns_at, runs)
      if min(len(a), len(b)) < 2:
        continue
      t, df, p = welch(a, b)
      rows.append(f'| {task} | {first} - {second} | {np.mean(a) - np.mean(b):+.0f} | {len(a)}, {len(b)} | '
                  f'{t:.2f} | {df:.1f} | {p:.3f} |')
  return rows


def logged_at(run: str, step: int = 100_000) -> dict[str, list[float]]:
  """Each DIAGNOSTICS metric's values at `step`, one per seed that logged it, from the run's
  metrics_s<a>-<b>.jsonl files (`paper.py collect`)."""
  values = {name: [] for name in DIAGNOSTICS}
  for path in sorted(glob.glob(os.path.join(run, 'metrics_s*.jsonl'))):
    with open(path) as f:
      for row in map(json.loads, f):
        if row['env_step'] == step:
          for name in DIAGNOSTICS:
            if name in row:
              values[name].append(float(row[name]))
  return values


def spread(values: list[float]) -> str:
  """min-max over seeds and how many, or '-' when no seed logged it."""
  if not values:
    return '-'
  low, high = f'{min(values):.3g}', f'{max(values):.3g}'
  return f'{low} ({len(values)})' if low == high else f'{low}-{high} ({len(values)})'


def other_runs(task: str, results: str = RESULTS) -> list[str]:
  """Run folders of `task` besides the paper's variants (e.g. `ccem.bf16` from `paper.py --label`)."""
  folder = os.path.join(results, task)
  if not os.path.isdir(folder):
    return []
  return [os.path.join(folder, d) for d in sorted(os.listdir(folder))
          if d not in VARIANTS and os.path.exists(os.path.join(folder, d, 'eval.csv'))]


def main(results: str = RESULTS):
  paper = paper_scores(results=results)
  lines = ['# Table 2 at 100k environment steps: ours beside the paper', '',
           'Mean ± std over seeds of the evaluation return (10 episodes per seed). Paper columns from '
           'Table 2 of the paper (5 seeds). Std is over seeds (numpy, ddof=0); a cell names how many seeds '
           'it has. How each run was made (command, machine, wall time): [RUNS.md](RUNS.md). Built by '
           '`python experiments/report.py`.', '',
           '| task | paper CCEM | paper TD-MPC | ' + ' | '.join(f'ours {v}' for v in VARIANTS) + ' |',
           '|---|---|---|' + '---|' * len(VARIANTS)]
  for task in TASKS:
    cells = [task] + [f'{paper[task, m][0]:.0f} ± {paper[task, m][1]:.0f}' for m in ('CCEM', 'TD-MPC')]
    runs = []
    for variant in VARIANTS:
      run = os.path.join(results, task, variant)
      if not os.path.exists(os.path.join(run, 'eval.csv')):
        cells.append('not run')
        continue
      runs.append(run)
      cells.append(cell(run))
    lines.append('| ' + ' | '.join(cells) + ' |')
    runs += other_runs(task, results)
    if runs:
      points = {f'paper {m} @100k': (100_000,) + paper[task, m] for m in ('CCEM', 'TD-MPC')}
      plot_runs(runs, os.path.join(results, f'{task}.png'), title=task, points=points)
  gaps = []
  for task in TASKS:
    cells = []
    for variant, method in PAPER_OF.items():
      run = os.path.join(results, task, variant)
      cells.append(gap(run, *paper[task, method]) if os.path.exists(os.path.join(run, 'eval.csv'))
                   else 'not run')
    if any(c != 'not run' for c in cells):
      gaps.append(f'| {task} | ' + ' | '.join(cells) + ' |')
  if gaps:
    lines += ['', 'Ours minus the paper at 100k, and in the paper\'s stds (its std over 5 seeds; ours has the '
              'seeds named, so with fewer seeds a gap is less certain):', '',
              '| task | ' + ' | '.join(f'ours {v} - paper {m}' for v, m in PAPER_OF.items()) + ' |',
              '|---|' + '---|' * len(PAPER_OF)] + gaps
  compared = comparison_rows(results)
  if compared:
    lines += ['', 'Our variants against each other at 100k (Welch\'s t-test on the seeds\' returns, two-sided; '
              'exploratory: the pairs were chosen after the runs and p is not corrected for their number):', '',
              '| task | ours | difference of means | seeds | t | df | p |', '|---|---|---|---|---|---|---|']
    lines += compared
  others = [(task, run) for task in TASKS for run in other_runs(task, results)]
  if others:
    lines += ['', 'Other runs (settings outside the paper\'s, named by `paper.py --label`; see RUNS.md):', '',
              '| task | run | ours |', '|---|---|---|']
    lines += [f'| {task} | {os.path.basename(run)} | {cell(run)} |' for task, run in others]
  logged = [(task, variant, logged_at(os.path.join(results, task, variant))) for task in TASKS
            for variant in VARIANTS]
  logged = [(t, v, d) for t, v, d in logged if any(d.values())]  # runs with no metrics at 100k drop out
  if logged:
    lines += ['', 'What the learner logged at 100k (period means; min-max over seeds, how many seeds logged '
              'it; BUILD_NOTES.md "Losses and update" defines latent_scale):', '',
              '| task | variant | ' + ' | '.join(DIAGNOSTICS) + ' |', '|---|---|' + '---|' * len(DIAGNOSTICS)]
    lines += [f'| {t} | {v} | ' + ' | '.join(spread(d[n]) for n in DIAGNOSTICS) + ' |' for t, v, d in logged]
  lines += ['', 'Learning curves: ' + ', '.join(
      f'[{t}]({t}.png)' for t in TASKS if os.path.exists(os.path.join(results, f'{t}.png')))]
  with open(os.path.join(results, 'table2.md'), 'w') as f:
    f.write('\n'.join(lines) + '\n')
  print('\n'.join(lines))


if __name__ == '__main__':
  main()
