r"""Probe: does the agent learn each of the paper's six tasks from states on a CPU (`--preset=cpu_state`)?

  python experiments/probes/tasks_from_states.py --workroot=/tmp/tasks_from_states [--tasks=...]
  python experiments/probes/tasks_from_states.py --workroot=/tmp/tasks_from_states --table_only

Why: the pixel runs of Table 2 need the GPU, which has been scarce; five of the six tasks have never been
trained. A task-specific fault (reward, action repeat, termination, the MJX task) would show as no learning
from states too, found here before it costs GPU time. Each task trains `--preset=cpu_state` (seed 0) for
`--env_steps` and is compared with a uniform random policy's mean return over 20 episodes (actions held for
the task's action repeat, as tests/test_learning.py measures it). Runs resume, so a killed probe goes on.
Result: BUILD_NOTES.md ("Every task learns from states"). Nothing here is used by the library.
"""
import csv
import os
import sys
import time

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), 'tests'))
from test_learning import random_policy_return  # pylint: disable=wrong-import-position

from ccem_jax import train  # pylint: disable=wrong-import-position
from ccem_jax.config import PRESETS, TASKS, Config  # pylint: disable=wrong-import-position

_WORKROOT = flags.DEFINE_string('workroot', '/tmp/tasks_from_states', 'Run folders: <workroot>/<task>.')
_TASKS = flags.DEFINE_list('tasks', list(TASKS), 'Tasks.')
_ENV_STEPS = flags.DEFINE_integer('env_steps', 20_000, 'Env steps of each run.')
_TABLE_ONLY = flags.DEFINE_bool('table_only', False, 'Print the table of finished runs, train nothing.')


def main(argv):
  del argv
  rows = []
  for task in _TASKS.value:
    workdir = os.path.join(_WORKROOT.value, task)
    seconds = float('nan')
    if not _TABLE_ONLY.value:
      start = time.time()
      train.train_and_evaluate(Config(**{**PRESETS['cpu_state'], 'task': task,
                                         'env_steps': _ENV_STEPS.value}), workdir, resume=True)
      seconds = time.time() - start
    with open(os.path.join(workdir, 'eval.csv'), newline='') as f:
      returns = [(int(r['env_step']), float(r['return'])) for r in csv.DictReader(f)]
    rows.append((task, random_policy_return(task), returns, seconds))
    print(f'{task}: random {rows[-1][1]:.1f}; ' + ', '.join(f'{s}: {r:.1f}' for s, r in returns) +
          f'; {seconds:.0f} s', flush=True)
  steps = sorted({s for row in rows for s, _ in row[2]})
  print('| task | random policy | ' + ' | '.join(f'{s // 1000}k' for s in steps) + ' | wall (s) |')
  print('|---|---|' + '---|' * len(steps) + '---|')
  for task, random_return, returns, seconds in rows:
    by_step = dict(returns)
    print(f'| {task} | {random_return:.1f} | ' +
          ' | '.join(f'{by_step[s]:.1f}' if s in by_step else '-' for s in steps) + f' | {seconds:.0f} |')


if __name__ == '__main__':
  app.run(main)
