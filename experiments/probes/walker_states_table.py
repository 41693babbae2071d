r"""Probe: the walker-walk-from-states tables of BUILD_NOTES.md, recomputed from the stored runs.

  python experiments/probes/walker_states_table.py [--steps=40000,100000] [--rows]

Why: BUILD_NOTES.md "walker-walk from states" quotes per-seed returns, means +- sd and Welch t tests of
six planner variants over sessions 19-31; this recomputes them from the files in
results/bench/walker_states_2026-12-18 so that a reader can check every number. A run is a file pair
`<variant>_s<seed>_100k_{eval.csv,metrics.jsonl}` (`--env_steps=100000`; the 40k-only runs of sessions
19-23 are left out). Per variant and step: each seed's 5-episode evaluation return, mean +- sd (ddof 1) and
Welch's t test against `--reference` (two-sided p from the Welch-Satterthwaite degrees of freedom).
`--rows` prints each run's row of the BUILD_NOTES per-run tables (walker's columns). `--dir` takes any folder
of such file pairs, e.g. results/bench/cheetah_states_2026-12-20 (cheetah-run, session 33) with
`--steps=50000,100000`. `--mean_from=80000` adds the same table for each seed's mean over its evaluations from
that step on (reacher-easy's measure, written down before the runs of
results/bench/reacher_states_confirm_2026-12-20). `--run_steps=20000` reads 20k-env-step runs
(`<variant>_s<seed>_20k_*`, results/bench/ball_in_cup_states_early_2026-12-22). `--mean_to=20000` ends the
mean's span there; `--dir` takes several folders (a task's seeds stored over two sessions). `--below=500` counts
per variant the seeds whose return at `--run_steps` is below 500, with Fisher's exact test against `--reference`
(the stall count of results/bench/finger_states_stall_16_2026-12-24); `--min_seed=10` keeps seeds 10 and up,
`--max_seed=16` seeds up to 16 (results/bench/finger_states_stall_temp_2026-12-25).
Nothing here is used by the library.
"""
import csv
import glob
import json
import math
import os
import re

from absl import app
from absl import flags
import jax
import numpy as np

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       'results', 'bench', 'walker_states_2026-12-18')
VARIANTS = {  # file prefix -> the flags of experiments/train.py beside --preset=cpu_state
    'ccem': '--planner=ccem (the paper)',
    'tdmpc': '--planner=tdmpc (contrastive loss on: the paper\'s Non-CCEM)',
    'values': '--planner=values',
    'ccem_noinv': '--set=inverse_coef=0',
    'noinv': '--set=inverse_coef=0 (20k runs, results/bench/walker_states_noinverse_2026-12-22)',
    'tdmpc_int': '--planner=tdmpc --intrinsic',
    'ccem_c033': '--set=intrinsic_weight=0.0333 (C / (H + 1))',
    'ccem_l2': '--set=intrinsic_norm=l2 (the authors\' Eq. 3 distance; walker_states_l2_2026-12-23)',
    'temp': '--set=temperature=0.0833 (0.5 / (H + 1); cheetah_states_temp_2026-12-23, _temp_confirm_2026-12-23)',
    'floor': '--set=min_std_end=0.08 (the planner std floor raised; cheetah_states_floor_2026-12-24)',
    'values_temp': '--planner=values --set=temperature=0.0833 (finger_states_stall_temp_2026-12-25)',
    'authors': ('--set=intrinsic_norm=l2 --set=intrinsic_decay_clock=update_step (Eq. 3 as the authors\' code '
                'has it; cheetah_states_authors_2026-12-25)'),
}

_DIR = flags.DEFINE_list('dir', [RESULTS], 'Folder(s) of the stored runs (comma-separated; a seed of a variant '
                         'in two folders is an error).')
_STEPS = flags.DEFINE_list('steps', ['40000', '100000'], 'Env steps to tabulate.')
_REFERENCE = flags.DEFINE_enum('reference', 'tdmpc', list(VARIANTS), 'Variant the others are tested against.')
_ROWS = flags.DEFINE_bool('rows', False, 'Also print every run\'s row of the per-run tables.')
_RUN_STEPS = flags.DEFINE_integer('run_steps', 100_000, 'Length of the stored runs: files '
                                  '`<variant>_s<seed>_<run_steps // 1000>k_*` (20000 for '
                                  'results/bench/ball_in_cup_states_early_2026-12-22).')
_MEAN_FROM = flags.DEFINE_integer('mean_from', None, 'Also tabulate each seed\'s mean return over its '
                                  'evaluations at this env step and later.')
_MEAN_TO = flags.DEFINE_integer('mean_to', None, 'With --mean_from: only the evaluations up to this env step '
                                '(included).')
_BELOW = flags.DEFINE_float('below', None, 'Also count per variant the seeds whose return at --run_steps is '
                            'below this, with Fisher\'s exact test against --reference.')
_MIN_SEED = flags.DEFINE_integer('min_seed', None, 'Keep only the seeds from this one up.')
_MAX_SEED = flags.DEFINE_integer('max_seed', None, 'Keep only the seeds up to this one.')


def fisher_exact(a, n, b, m):
  """Two-sided p of Fisher's exact test for a of n against b of m: the hypergeometric probability of every
  table with the same margins that is no more likely than the observed one."""
  k, total = a + b, n + m
  def prob(x):
    return math.comb(n, x) * math.comb(m, k - x) / math.comb(total, k)
  observed = prob(a)
  probs = [prob(x) for x in range(max(0, k - m), min(n, k) + 1)]
  return min(1.0, sum(q for q in probs if q <= observed * (1 + 1e-9)))


def welch(x, y):
  """Welch's unequal-variance t test: (t, two-sided p, df) of mean(x) - mean(y)."""
  x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
  vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
  t = (x.mean() - y.mean()) / np.sqrt(vx + vy)
  df = (vx + vy)**2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
  # P(|T| > |t|) for Student's t with df degrees of freedom: I_{df / (df + t^2)}(df / 2, 1 / 2).
  with jax.default_device(jax.devices('cpu')[0]):
    p = float(jax.scipy.special.betainc(df / 2, 0.5, df / (df + t**2)))
  return float(t), p, float(df)


def load(folders, run_steps=100_000):
  """{variant: {seed: {env_step: return}}} and {(variant, seed): metrics rows} of the runs of `run_steps` in
  `folders` (one folder or a list)."""
  returns, metrics = {}, {}
  tag = f'{run_steps // 1000}k'
  folders = [folders] if isinstance(folders, str) else folders
  paths = sorted(p for folder in folders for p in glob.glob(os.path.join(folder, f'*_s*_{tag}_eval.csv')))
  for path in paths:
    match = re.fullmatch(rf'(.+)_s(\d+)_{tag}_eval\.csv', os.path.basename(path))
    variant, seed = match.group(1), int(match.group(2))
    if seed in returns.get(variant, {}):
      raise ValueError(f'invalid dir: {variant} seed {seed} is stored twice (second: {path})')
    with open(path) as f:
      rows = list(csv.DictReader(f))
    returns.setdefault(variant, {})[seed] = {int(r['env_step']): float(r['return']) for r in rows}
    returns[variant][seed]['wall'] = float(rows[-1]['wall_time'])
    with open(path.replace('_eval.csv', '_metrics.jsonl')) as f:
      metrics[variant, seed] = [json.loads(line) for line in f]
  return returns, metrics


def keep_seeds(returns, min_seed=None, max_seed=None):
  """`returns` of `load` with only the seeds in [min_seed, max_seed] (None: no bound); empty variants dropped."""
  lo = -np.inf if min_seed is None else min_seed
  hi = np.inf if max_seed is None else max_seed
  kept = {v: {s: e for s, e in seeds.items() if lo <= s <= hi} for v, seeds in returns.items()}
  return {v: seeds for v, seeds in kept.items() if seeds}


def mean_from(evals, start, stop=None):
  """Mean return of the evaluations at env step `start` and later, up to `stop` (included) if given
  (`evals`: {env_step: return, 'wall': s})."""
  steps = [s for s in evals if s != 'wall' and s >= start and (stop is None or s <= stop)]
  if not steps:
    raise ValueError(f'invalid mean_from={start}' + ('' if stop is None else f' with mean_to={stop}')
                     + f': no evaluation in it (last {max(evals.keys() - {"wall"})})')
  return float(np.mean([evals[s] for s in steps]))


def run_row(variant, seed, evals, metrics, run_steps=100_000):
  """One row: returns at 40 / 60 / 80 / 100 % of `run_steps` ('-' where not evaluated), mean of the last 10 %,
  last period's metrics, first eval >= 800, wall."""
  last = [m for m in metrics if m['env_step'] == run_steps][-1]
  first = next((s for s in sorted(k for k in evals if k != 'wall') if evals[s] >= 800), None)
  cells = [f'{evals[s]:.0f}' if s in evals else '-' for s in (run_steps * k // 10 for k in (4, 6, 8, 10))]
  cells += [f'{mean_from(evals, run_steps * 9 // 10):.0f}', f'{last["latent_scale"]:.1f}',
            f'{last["consistency_loss"]:.2f}', f'{last["planner_std"]:.3f}',
            f'{first // 1000}k' if first else f'not by {run_steps // 1000}k', f'{evals["wall"]:.0f}']
  return f'| {variant} | {seed} | ' + ' | '.join(cells) + ' |'


def main(argv):
  del argv
  if _MEAN_TO.value is not None and _MEAN_FROM.value is None:
    raise app.UsageError(f'invalid mean_to={_MEAN_TO.value} without --mean_from')
  try:
    returns, metrics = load(_DIR.value, _RUN_STEPS.value)
  except ValueError as e:
    raise app.UsageError(str(e)) from None
  returns = keep_seeds(returns, _MIN_SEED.value, _MAX_SEED.value)
  missing = [v for v in VARIANTS if v not in returns]
  if _REFERENCE.value in missing:
    raise app.UsageError(f'no {_RUN_STEPS.value // 1000}k runs of the reference {_REFERENCE.value!r} in {_DIR.value}')
  # VARIANTS' order, then any variant not listed there.
  variants = [v for v in VARIANTS if v in returns] + sorted(set(returns) - set(VARIANTS))
  tables = [(f'{step // 1000}k env steps', lambda e, step=step: e[step]) for step in map(int, _STEPS.value)]
  if _MEAN_FROM.value is not None:
    try:  # every run has an evaluation at or after the step, before anything is printed
      for seeds in returns.values():
        for evals in seeds.values():
          mean_from(evals, _MEAN_FROM.value, _MEAN_TO.value)
    except ValueError as e:
      raise app.UsageError(str(e)) from None
    span = 'on' if _MEAN_TO.value is None else f'to {_MEAN_TO.value // 1000}k'
    tables.append((f'mean of the evaluations from {_MEAN_FROM.value // 1000}k env steps {span}',
                   lambda e: mean_from(e, _MEAN_FROM.value, _MEAN_TO.value)))
  for title, measure in tables:
    print(f'\n{title} (reference {_REFERENCE.value})')
    ref = [measure(e) for e in returns[_REFERENCE.value].values()]
    for variant in variants:
      flags_ = VARIANTS.get(variant, '(flags not listed in VARIANTS)')
      seeds = dict(sorted(returns[variant].items()))  # by seed number, not by file name
      x = [measure(e) for e in seeds.values()]
      cells = ' / '.join(f'{s}: {v:.0f}' for s, v in zip(seeds, x))
      test = '' if variant == _REFERENCE.value else 'Welch t %.2f, p %.3f, df %.1f' % welch(x, ref)
      print(f'  {variant:10s} {len(x)} seeds  {np.mean(x):4.0f} +- {np.std(x, ddof=1):3.0f}  {test:31s} '
            f'[{cells}]  {flags_}')
  if _BELOW.value is not None:
    print(f'\nseeds below {_BELOW.value:g} at {_RUN_STEPS.value // 1000}k (reference {_REFERENCE.value})')
    def count(variant):
      x = [e[_RUN_STEPS.value] for e in returns[variant].values()]
      return sum(v < _BELOW.value for v in x), len(x)
    ref = count(_REFERENCE.value)
    for variant in variants:
      a, n = count(variant)
      test = '' if variant == _REFERENCE.value else f'Fisher p {fisher_exact(a, n, *ref):.3f}'
      print(f'  {variant:10s} {a} of {n}  {test}')
  if _ROWS.value:
    print()
    for (variant, seed), rows in sorted(metrics.items()):
      if seed in returns.get(variant, {}):  # the seeds kept by --min_seed / --max_seed
        print(run_row(variant, seed, returns[variant][seed], rows, _RUN_STEPS.value))


if __name__ == '__main__':
  app.run(main)
