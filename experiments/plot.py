r"""Learning curves (mean +- std over seeds) from one or more run folders, to a PNG.

  python experiments/plot.py --runs=runs/ccem,runs/tdmpc --out=curves.png [--title=cartpole-swingup]

Each run folder holds the eval.csv written by experiments/train.py; its folder name and seed count label the
curve.
"""
import csv
import os
import sys
from collections import defaultdict

import numpy as np
from absl import app
from absl import flags


def define_flags():
  """The CLI's flags, defined only when run as a script: report.py imports this module beside others
  (experiments/paper.py) that define flags of the same names."""
  global _RUNS, _OUT, _TITLE  # pylint: disable=global-statement
  _RUNS = flags.DEFINE_list('runs', None, 'Run folders (each with an eval.csv).')
  _OUT = flags.DEFINE_string('out', 'curves.png', 'Output PNG.')
  _TITLE = flags.DEFINE_string('title', None, 'Plot title (default: the runs).')


def read_curve(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """(env_steps, mean, std) over seeds of the returns in `path` (an eval.csv)."""
  by_step = defaultdict(list)
  with open(path, newline='') as f:
    for row in csv.DictReader(f):
      by_step[int(row['env_step'])].append(float(row['return']))
  steps = np.array(sorted(by_step))
  mean = np.array([np.mean(by_step[s]) for s in steps])
  std = np.array([np.std(by_step[s]) for s in steps])
  return steps, mean, std


def num_seeds(path: str) -> int:
  """How many seeds `path` (an eval.csv) has rows of."""
  with open(path, newline='') as f:
    return len({row['seed'] for row in csv.DictReader(f)})


def plot_runs(runs: list[str], out: str, title: str | None = None, points=None) -> None:
  """Draws each run's curve; `points` = {label: (env_step, mean, std)} adds reference error bars."""
  import matplotlib
  matplotlib.use('Agg')
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
  for run in runs:
    steps, mean, std = read_curve(os.path.join(run, 'eval.csv'))
    seeds = num_seeds(os.path.join(run, 'eval.csv'))
    line, = ax.plot(steps, mean, label=f'{os.path.basename(os.path.normpath(run))} ({seeds} '
                    f'seed{"s" if seeds > 1 else ""})')
    ax.fill_between(steps, mean - std, mean + std, alpha=0.2, color=line.get_color())
  for label, (step, mean, std) in (points or {}).items():
    ax.errorbar([step], [mean], yerr=[std], fmt='o', capsize=3, label=label)
  ax.set_xlabel('environment steps')
  ax.set_ylabel('episode return')
  ax.set_title(title or ', '.join(os.path.basename(os.path.normpath(r)) for r in runs))
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(out)
  plt.close(fig)


def main(argv):
  del argv
  if not _RUNS.value:
    sys.exit('error: invalid runs=None: allowed a comma-separated list of run folders')
  missing = [r for r in _RUNS.value if not os.path.exists(os.path.join(r, 'eval.csv'))]
  if missing:
    sys.exit(f'error: invalid runs={missing}: allowed folders that hold an eval.csv')
  plot_runs(_RUNS.value, _OUT.value, _TITLE.value)


if __name__ == '__main__':
  define_flags()
  app.run(main)
