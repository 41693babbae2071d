r"""Runs of the paper's Table 2 and ablations, one (task, variant) per call, and their collection.

On the GPU machine (outputs under $OUT):
  JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache python experiments/paper.py run --task=cartpole-swingup \
      --variant=ccem --out=$OUT
A run that does not fit one command stops at its last checkpoint before --time_limit_s; the same command again
(on the still-warm machine, whose /tmp and compilation cache survive) resumes it.
Or let the repo say what is next: `paper.py queue --out=$OUT --update_ms=20` trains, one 1-seed run after
another, every run of PLAN (Table 2, the ablations, one dm_control run; 5 seeds each) whose seed is not yet
stored under results/, until the time limit, with physics=host unless --set says otherwise; the same command
on the warm machine goes on. `--queue_tasks=cartpole-swingup` keeps it to one task's runs (a cartpole run fits
one device command; a cheetah-run CCEM one needs two chained calls, which a machine taken back mid-call
loses); `--queue_variants=tdmpc` to one variant's.
`--workers=2 --worker=0|1` splits the queue between two processes sharing one GPU (each takes 0.9/workers
of its memory unless XLA_PYTHON_CLIENT_MEM_FRACTION is set).
Back here, store the small CSV/JSONL files in the repo:
  python experiments/paper.py collect --src=/path/to/fetched/files

Variants are ccem_jax.config.VARIANTS (ccem, non_contrastive, non_ccem, tdmpc); 5 seeds, 100k env steps,
pixels, unless flags say otherwise. Files land in results/<task>/<variant>[-<backend>][.<label>]/; a --set
that changes the results (anything but physics and seed_update) needs a --label, so that such runs never
mix with the paper's variants.

The seeds of one (task, variant) may be split over calls or sessions: seed i of an N-seed run gives exactly
the numbers of a 1-seed run with seed i (tests/test_train.py), so `--seed=0 --num_seeds=2` now and
`--seed=2 --num_seeds=3` later make the 5-seed run. `--split_seeds` trains the seeds of one call as 1-seed runs
one after another: a machine lost mid-call then loses one seed's run, not all of them, and each run fits
one command more easily. `collect` merges the seeds of such runs into one
eval.csv (a seed collected again replaces its earlier rows) and keeps each run's metrics and config (with the
device it ran on and, per call, the software and device of its versions.jsonl) as metrics_s<first>-<last>.jsonl
and config_s<first>-<last>.json.
"""
import csv
import dataclasses
import glob
import json
import os
import re
import shutil
import sys
import time

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
from absl import logging

from ccem_jax import config as config_lib
from ccem_jax.logger import EVAL_COLUMNS

_TASK = flags.DEFINE_string('task', 'cartpole-swingup', 'Task.')
_VARIANT = flags.DEFINE_string('variant', 'ccem', f'One of {", ".join(config_lib.VARIANTS)}.')
_BACKEND = flags.DEFINE_string('backend', 'mjx', 'mjx or dmc.')
_SEEDS = flags.DEFINE_integer('num_seeds', 5, 'Seeds.')
_SEED = flags.DEFINE_integer('seed', 0, 'First seed; the run has seeds seed .. seed + num_seeds - 1.')
_ENV_STEPS = flags.DEFINE_integer('env_steps', 100_000, 'Environment steps.')
_OUT = flags.DEFINE_string('out', None, 'Folder for the run outputs (run mode).')
_SRC = flags.DEFINE_string('src', None, 'Folder with fetched outputs (collect mode).')
_SET = flags.DEFINE_multi_string('set', [], 'Other Config fields, name=value.')
_TIME_LIMIT = flags.DEFINE_float('time_limit_s', 540, 'Start no evaluation period that would end after this '
                                 'many seconds; the run stops at its last checkpoint and the next call '
                                 'with the same flags resumes it (on a machine kept warm).')
_UPDATE_MS = flags.DEFINE_float('update_ms', None, 'Estimate of one update of one seed in ms (e.g. '
                                 'benchmark.py --parts=update): lets a call start the period that ends the '
                                 'seed phase (its updates counted at this cost) instead of leaving it to '
                                 'the next call.')
_LABEL = flags.DEFINE_string('label', '', 'Names a run whose --set fields change its results (any but '
                             'physics, seed_update): stored as results/<task>/<variant>.<label>/.')
_WORKERS = flags.DEFINE_integer('workers', 1, 'queue: processes sharing the queue (e.g. on one GPU); '
                                 'this one trains every workers-th queued run from --worker on.')
_WORKER = flags.DEFINE_integer('worker', 0, 'queue: this process\'s index, 0 .. workers - 1.')
_SPLIT = flags.DEFINE_bool('split_seeds', False, 'Train the seeds as 1-seed runs one after another (each '
                            'its own run folder and files, resumed separately), instead of one vmapped run.')
_MIN_START = flags.DEFINE_float('min_start_s', 150, 'With --split_seeds and in queue mode: start no further '
                                'run with less than this many seconds of --time_limit_s left (the call\'s '
                                'first run always starts). A run\'s checkpoint lives on the machine, so on '
                                'the last call a machine gets, set it to a whole run\'s time (cartpole on '
                                'an H200: about 310 s) to start no run that cannot finish.')
_FIT_RUNS = flags.DEFINE_bool('fit_runs', False, 'With --split_seeds and in queue mode: also start no further '
                               'run with less of --time_limit_s left than the longest run this call trained '
                               'from its start to its end (for a last call, when the run time is unknown).')
_QUEUE_TASKS = flags.DEFINE_list('queue_tasks', [], 'queue: train only the queued runs of these tasks (in plan '
                                  'order), e.g. cartpole-swingup, whose 1-seed runs fit one device command; '
                                  'empty: every task.')
_QUEUE_VARIANTS = flags.DEFINE_list('queue_variants', [], 'queue: train only the queued runs of these variants '
                                     '(in plan order), e.g. tdmpc, whose cartpole runs were the shortest '
                                     '(209-242 s against CCEM\'s 292-331 s, H100s and H200s); empty: every '
                                     'variant.')
_WORKROOT = flags.DEFINE_string('workroot', '/tmp', 'Run folders live here (<workroot>/<run name>).')

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --set fields that leave a run's numbers those of the paper's setting: `seed_update` changes no number
# (tested); `physics=host` is dm_control's own physics (tested bit for bit) in place of MJX's. Any other
# field needs --label, so that such runs are stored apart from the paper's variants.
NEUTRAL_FIELDS = ('physics', 'seed_update')


def check_label(overrides: dict, label: str) -> None:
  """Raises ValueError for --set fields that change the results of a run without a --label."""
  if label and not re.fullmatch(r'[A-Za-z0-9_]+', label):
    raise ValueError(f'invalid label={label!r}: allowed letters, digits and _')
  changed = sorted(set(overrides) - set(NEUTRAL_FIELDS))
  if changed and not label:
    raise ValueError(f'invalid set={",".join(changed)} without --label: these change the results; allowed '
                     f'without a label: {", ".join(NEUTRAL_FIELDS)} (e.g. --label=bf16 stores the run '
                     'as <variant>.bf16)')


def variant_dir(variant: str, backend: str, label: str = '') -> str:
  """<variant>[-<backend>][.<label>]: the folder under results/<task>/ and the run name's middle part."""
  return variant + ('' if backend == 'mjx' else f'-{backend}') + (f'.{label}' if label else '')


def run_name(task: str, variant: str, backend: str, seed: int, num_seeds: int, label: str = '') -> str:
  """<task>__<variant dir>__s<first seed>-<last seed>: the file-name prefix `collect` parses."""
  return f'{task}__{variant_dir(variant, backend, label)}__s{seed}-{seed + num_seeds - 1}'


def _device_kind() -> str:
  import jax
  return jax.devices()[0].device_kind


def _software(workdir: str) -> list:
  """The run's versions.jsonl rows (one per call: the env step it trained from, the software and device)."""
  from ccem_jax.logger import read_versions
  return read_versions(workdir)


def finished(workdir: str, chunks: int) -> bool:
  """Whether the run in `workdir` has checkpointed all its `chunks` evaluation periods."""
  if not os.path.isdir(workdir):
    return False
  from ccem_jax.checkpoint import Checkpointer
  ckpt = Checkpointer(workdir)
  try:
    return ckpt.latest_step() == chunks
  finally:
    ckpt.close()


def run(configs, out: str, workroot: str, time_limit_s: float, min_start_s: float,
        update_s: float | None, fit_runs: bool = False) -> None:
  """Trains each (config, run name) of `configs` in turn in <workroot>/<run name>, resuming what an
  earlier call left, and copies the files of each run it trains to `out`; a run finished (or diverged)
  before this call is skipped, its files not copied again (the call that finished it brought them back,
  and the device tool returns at most 8 files per command). Later runs wait
  for the next call once one stops at the time limit, or when less than `min_start_s` is left. A run that
  diverges is reported (<out>/<name>__diverged.txt, and a DIVERGED file in its folder that later calls
  skip) and the next run goes on: it would diverge again from its last checkpoint. With `fit_runs` a further
  run also needs as much time left as the longest whole run (start to end) of this call took."""
  from ccem_jax import train
  start = time.time()
  started = 0  # runs this call has trained: the first always starts
  whole_run_s = 0.0  # the longest run this call trained from its start to its end
  for config, name in configs:
    workdir = os.path.join(workroot, name)
    chunks = config.env_steps // config.eval_every
    diverged = os.path.join(workdir, 'DIVERGED')
    if finished(workdir, chunks) or os.path.exists(diverged):
      print(f'{name}: finished or diverged in an earlier call, skipped', flush=True)
      continue
    left = time_limit_s - (time.time() - start)
    if started and (left < min_start_s or (fit_runs and left < whole_run_s)):
      print(f'{name}: not started, {left:.0f} s of the time limit left (min_start_s={min_start_s:g}'
            + (f', a whole run of this call took {whole_run_s:.0f} s' if fit_runs else '')
            + '); the same command continues it', flush=True)
      return
    started += 1
    from_start, run_start = not os.path.exists(workdir), time.time()
    try:
      train.train_and_evaluate(config, workdir, resume=True, time_limit_s=left, update_s=update_s)
    except train.DivergenceError as e:
      print(f'{name}: {e}', flush=True)
      with open(diverged, 'w') as f:
        f.write(f'{e}\n')
    finally:  # whatever was evaluated comes back, also from a run cut short
      os.makedirs(out, exist_ok=True)
      for part in ('eval.csv', 'metrics.jsonl'):
        if os.path.exists(os.path.join(workdir, part)):
          shutil.copy(os.path.join(workdir, part), os.path.join(out, f'{name}__{part}'))
      if os.path.exists(diverged):
        shutil.copy(diverged, os.path.join(out, f'{name}__diverged.txt'))
      with open(os.path.join(out, f'{name}__config.json'), 'w') as f:  # how the run was made
        json.dump(dict(dataclasses.asdict(config), device=_device_kind(), software=_software(workdir)), f,
                  indent=1)
    if not (finished(workdir, chunks) or os.path.exists(diverged)):  # stopped at the time limit
      return
    if from_start:
      whole_run_s = max(whole_run_s, time.time() - run_start)


def configs_from_flags(overrides: dict):
  """(config, run name) of the run, or with --split_seeds of each seed's 1-seed run."""
  groups = ([(s, 1) for s in range(_SEED.value, _SEED.value + _SEEDS.value)] if _SPLIT.value
            else [(_SEED.value, _SEEDS.value)])
  configs = []
  for seed, num_seeds in groups:
    config = config_lib.Config.from_variant(_VARIANT.value, task=_TASK.value, backend=_BACKEND.value,
                                            num_seeds=num_seeds, seed=seed, env_steps=_ENV_STEPS.value,
                                            **overrides)
    configs.append((config, run_name(config.task, _VARIANT.value, config.backend, seed, num_seeds,
                                     _LABEL.value)))
  return configs


# The runs Table 2 and the ablations need, in the order `queue` trains them: (task, variant, backend).
# Cheapest first within each group (action repeat 8, then 4, then 2: agent steps per 100k env steps).
PLAN = (
    [(t, 'ccem', 'mjx') for t in ('cartpole-swingup', 'reacher-easy', 'cheetah-run', 'ball_in_cup-catch',
                                  'finger-spin', 'walker-walk')]
    + [(t, v, 'mjx') for t in ('cartpole-swingup', 'cheetah-run')
       for v in ('tdmpc', 'non_contrastive', 'non_ccem')]
    + [('cartpole-swingup', 'ccem', 'dmc')])
PLAN_SEEDS = 5
# The queue's physics unless --set says otherwise: dm_control's own (envs/host.py); plan + env step of 1-5
# seeds 2.6-3.5x faster than with MJX's on an H100 (BUILD_NOTES.md); every queued cell is made the same way.
QUEUE_PHYSICS = 'host'


def seeds_done(results: str, task: str, variant: str, backend: str, env_steps: int,
               label: str = '') -> set[int]:
  """Seeds whose evaluation at `env_steps` is stored in results/<task>/<variant dir>/eval.csv."""
  path = os.path.join(results, task, variant_dir(variant, backend, label), 'eval.csv')
  if not os.path.exists(path):
    return set()
  with open(path, newline='') as f:
    return {int(r['seed']) for r in csv.DictReader(f) if int(r['env_step']) == env_steps}


def queue(results: str, env_steps: int, plan=PLAN, num_seeds: int = PLAN_SEEDS, label: str = '',
          tasks=(), variants=()):
  """(task, variant, backend, seed) of every planned 1-seed run not yet stored in `results`, in plan order;
  only those of `tasks` and of `variants`, each unless it is empty."""
  for task in tasks:
    if task not in config_lib.TASKS:
      raise ValueError(f'invalid queue_tasks entry {task!r}: allowed {", ".join(config_lib.TASKS)}')
  for variant in variants:
    if variant not in config_lib.VARIANTS:
      raise ValueError(f'invalid queue_variants entry {variant!r}: allowed {", ".join(config_lib.VARIANTS)}')
  return [(task, variant, backend, seed) for task, variant, backend in plan
          if (not tasks or task in tasks) and (not variants or variant in variants)
          for seed in range(num_seeds)
          if seed not in seeds_done(results, task, variant, backend, env_steps, label)]


def queue_configs(overrides: dict, env_steps: int, results: str = os.path.join(ROOT, 'results'),
                  label: str = '', worker: int = 0, workers: int = 1, tasks=(), variants=()):
  """(config, run name) of each queued run (of `tasks` and `variants` only, each unless empty), or of every
  `workers`-th from `worker` on (for processes sharing one GPU); `overrides` (--set) apply to the mjx runs."""
  configs = []
  overrides = {'physics': QUEUE_PHYSICS, **overrides}
  todo = queue(results, env_steps, label=label, tasks=tasks, variants=variants)
  for task, variant, backend, seed in todo[worker::workers]:
    extra = overrides if backend == 'mjx' else {k: v for k, v in overrides.items() if k != 'physics'}
    config = config_lib.Config.from_variant(variant, task=task, backend=backend, num_seeds=1, seed=seed,
                                            env_steps=env_steps, **extra)
    configs.append((config, run_name(task, variant, backend, seed, 1, label)))
  return configs


def merge_eval(src: str, dest: str) -> None:
  """Adds the rows of `src` to the eval.csv `dest`; rows of a seed that `src` holds are replaced."""
  with open(src, newline='') as f:
    new = list(csv.DictReader(f))
  seeds = {r['seed'] for r in new}
  old = []
  if os.path.exists(dest):
    with open(dest, newline='') as f:
      old = [r for r in csv.DictReader(f) if r['seed'] not in seeds]
  rows = sorted(old + new, key=lambda r: (int(r['env_step']), int(r['seed'])))
  tmp = dest + '.tmp'
  with open(tmp, 'w', newline='') as f:
    writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
  os.replace(tmp, dest)


def collect(src: str, results: str = os.path.join(ROOT, 'results')) -> None:
  """Stores the fetched run files of `src` under `results/<task>/<variant>/`."""
  paths = sorted(glob.glob(os.path.join(src, '*__*__s*-*__*')))
  if not paths:
    sys.exit(f'error: invalid src={src!r}: no <task>__<variant>__s<a>-<b>__<file> files in it')
  for path in paths:
    task, variant, seeds, part = os.path.basename(path).split('__')
    dest = os.path.join(results, task, variant)
    os.makedirs(dest, exist_ok=True)
    if part == 'eval.csv':
      merge_eval(path, os.path.join(dest, part))
      target = os.path.join(dest, part)
    else:
      stem, ext = os.path.splitext(part)
      target = os.path.join(dest, f'{stem}_{seeds}{ext}')
      shutil.copy(path, target)
    print(f'{path} -> {target}')


def main(argv):
  if len(argv) != 2 or argv[1] not in ('run', 'queue', 'collect'):
    sys.exit('error: invalid mode: allowed `paper.py run ...`, `paper.py queue ...` or '
             '`paper.py collect --src=...`')
  if argv[1] in ('run', 'queue'):
    if _VARIANT.value not in config_lib.VARIANTS:
      sys.exit(f'error: invalid variant={_VARIANT.value!r}: allowed {", ".join(config_lib.VARIANTS)}')
    if not _OUT.value:
      sys.exit('error: invalid out=None: allowed a folder')
    try:
      overrides = dict(config_lib.parse_override(t) for t in _SET.value)
      check_label(overrides, _LABEL.value)
      if argv[1] == 'run':
        configs = configs_from_flags(overrides)
      else:
        if not 0 <= _WORKER.value < _WORKERS.value:
          raise ValueError(f'invalid worker={_WORKER.value}: allowed 0 .. workers - 1 = {_WORKERS.value - 1}')
        configs = queue_configs(overrides, _ENV_STEPS.value, label=_LABEL.value, worker=_WORKER.value,
                                workers=_WORKERS.value, tasks=_QUEUE_TASKS.value,
                                variants=_QUEUE_VARIANTS.value)
    except ValueError as e:
      sys.exit(f'error: {e}')
    print(f'{len(configs)} run(s) to go: {", ".join(name for _, name in configs[:6])}'
          + (', ...' if len(configs) > 6 else ''), flush=True)
    if not flags.FLAGS['verbosity'].present:  # orbax logs every checkpoint step at INFO
      logging.set_verbosity(logging.WARNING)
    if _WORKERS.value > 1 and 'XLA_PYTHON_CLIENT_MEM_FRACTION' not in os.environ:
      # JAX takes 75% of a GPU's memory by default: workers sharing one GPU split it (read at backend start).
      os.environ['XLA_PYTHON_CLIENT_MEM_FRACTION'] = f'{0.9 / _WORKERS.value:.2f}'
    if not os.environ.get('JAX_COMPILATION_CACHE_DIR'):  # later seeds and resumed calls skip compiling
      import jax
      jax.config.update('jax_compilation_cache_dir', os.path.join(_WORKROOT.value, 'jax_cache'))
    run(configs, _OUT.value, _WORKROOT.value, _TIME_LIMIT.value, _MIN_START.value,
        None if _UPDATE_MS.value is None else _UPDATE_MS.value / 1e3, _FIT_RUNS.value)
  else:
    if not _SRC.value or not os.path.isdir(_SRC.value):
      sys.exit(f'error: invalid src={_SRC.value!r}: allowed a folder of fetched outputs')
    collect(_SRC.value)


if __name__ == '__main__':
  app.run(main)
