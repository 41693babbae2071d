r"""Train TD-MPC + CCEM from the command line.

  python experiments/train.py --task=cartpole-swingup --workdir=runs/cartpole
  python experiments/train.py --preset=smoke --workdir=/tmp/smoke          # 2-5 min on CPU, mostly compile
  python experiments/train.py --preset=cpu_state --workdir=/tmp/state      # learns from states, ~4 min on CPU
  python experiments/train.py --num_seeds=5 --planner=tdmpc --nocontrastive # the TD-MPC baseline, 5 seeds

Flags map onto ccem_jax.config.Config; every value is checked before any work starts. Results land in
<workdir>/eval.csv, <workdir>/metrics.jsonl, <workdir>/versions.jsonl (each call's software and device) and
<workdir>/checkpoints/.
"""
import os
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
from absl import logging

from ccem_jax import config as config_lib

_TASK = flags.DEFINE_string('task', 'cartpole-swingup', f'One of: {", ".join(config_lib.TASKS)}.')
_BACKEND = flags.DEFINE_string('backend', 'mjx', 'mjx (batched on device) or dmc (dm_control).')
_PHYSICS = flags.DEFINE_string('physics', 'mjx', "mjx backend's physics: mjx (MJX on the device) or host "
                               "(MuJoCo's C step called back from the compiled loop; small batches).")
_OBS = flags.DEFINE_string('obs', 'pixels', 'pixels or state.')
_PLANNER = flags.DEFINE_string('planner', 'ccem', f'One of: {", ".join(config_lib.PLANNERS)}.')
_CONTRASTIVE = flags.DEFINE_bool('contrastive', True, 'Add the temporal InfoNCE loss (Eq. 11).')
_INTRINSIC = flags.DEFINE_bool('intrinsic', None, 'Train Q on r_e + r_i (Eq. 4); default: planner=ccem.')
_NUM_SEEDS = flags.DEFINE_integer('num_seeds', 1, 'Seeds trained in one process (vmapped).')
_SEED = flags.DEFINE_integer('seed', 0, 'First seed; seed i of the run is seed + i.')
_ENV_STEPS = flags.DEFINE_integer('env_steps', None, 'Environment steps (default 100000, the paper).')
_EVAL_EVERY = flags.DEFINE_integer('eval_every', None, 'Environment steps between evaluations (10000).')
_EVAL_EPISODES = flags.DEFINE_integer('eval_episodes', None, 'Episodes per evaluation (10).')
_WORKDIR = flags.DEFINE_string('workdir', None, 'Output folder (created).')
_RESUME = flags.DEFINE_bool('resume', False, 'Continue the run in --workdir from its last checkpoint.')
_PRESET = flags.DEFINE_string('preset', None, f'Named settings (ccem_jax.config.PRESETS): '
                              f'{", ".join(config_lib.PRESETS)}; flags given win over them.')
_VIDEO = flags.DEFINE_bool('video', False, 'Record one evaluation episode as <workdir>/video_<step>.gif.')
_OVERRIDE = flags.DEFINE_multi_string('set', [], 'Any other Config field, as name=value.')
_CACHE_DIR = flags.DEFINE_string(
    'compilation_cache_dir', os.path.join('~', '.cache', 'ccem_jax', 'jit'),
    'Persistent XLA compilation cache, so a resumed or repeated run skips most compiling; "" turns it '
    'off; the JAX_COMPILATION_CACHE_DIR environment variable, when set, wins.')
_TIME_LIMIT = flags.DEFINE_float('time_limit_s', None, 'Start no evaluation period that would end after '
                                 'this many seconds; stop at the last checkpoint (continue with --resume).')

# `--preset` (ccem_jax.config.PRESETS) measured on the 2-core CPU: smoke, most of it compilation, 139 s
# (2026-12-12), 184 s with a warm compilation cache, 280 s cold (2026-12-16, a slower machine); cpu_state
# 4 min 2 s cold, cartpole-swingup 133 / 652 / 641 / 702 at 5k / 10k / 15k / 20k env steps (2026-12-17).


def build_config() -> config_lib.Config:
  """Maps the flags (preset first, then explicit flags, then --set) onto a validated Config."""
  kwargs = {}
  if _PRESET.value is not None:
    if _PRESET.value not in config_lib.PRESETS:
      raise ValueError(f'invalid preset={_PRESET.value!r}: allowed {", ".join(config_lib.PRESETS)}')
    kwargs.update(config_lib.PRESETS[_PRESET.value])
  for flag in (_TASK, _BACKEND, _PHYSICS, _OBS, _PLANNER, _CONTRASTIVE, _INTRINSIC, _NUM_SEEDS, _SEED,
               _ENV_STEPS, _EVAL_EVERY, _EVAL_EPISODES):
    # A flag given wins over the preset; an unset flag's default applies only where the preset is silent
    # (None defaults leave the field to Config).
    if flag.present or (flag.name not in kwargs and flag.value is not None):
      kwargs[flag.name] = flag.value
  kwargs.update(config_lib.parse_override(text) for text in _OVERRIDE.value)
  return config_lib.Config(**kwargs)


def check_workdir(workdir, resume: bool) -> None:
  if not workdir:
    raise ValueError('invalid workdir=None: allowed a folder path (--workdir=...)')
  if os.path.exists(workdir) and not os.path.isdir(workdir):
    raise ValueError(f'invalid workdir={workdir!r}: it is a file; allowed a folder or a new path')
  has_run = os.path.isdir(os.path.join(workdir, 'checkpoints')) or os.path.exists(
      os.path.join(workdir, 'eval.csv'))
  if has_run and not resume:
    raise ValueError(f'invalid workdir={workdir!r}: it holds a run; allowed --resume or a new folder')


def use_compilation_cache(path: str) -> None:
  """Points JAX's persistent compilation cache at `path` (created on first write) unless it is off."""
  if os.environ.get('JAX_COMPILATION_CACHE_DIR') or not path:
    return
  path = os.path.expanduser(path)
  if os.path.exists(path) and not os.path.isdir(path):
    raise ValueError(f'invalid compilation_cache_dir={path!r}: it is a file; allowed a folder, a new '
                     'path or "" (off)')
  import jax
  jax.config.update('jax_compilation_cache_dir', path)


def main(argv):
  if not flags.FLAGS['verbosity'].present:  # orbax logs every checkpoint step at INFO
    logging.set_verbosity(logging.WARNING)
  if len(argv) > 1:
    sys.exit(f'error: unexpected arguments {argv[1:]}')
  try:
    config = build_config()
    check_workdir(_WORKDIR.value, _RESUME.value)
    if _TIME_LIMIT.value is not None and not _TIME_LIMIT.value >= 0:
      raise ValueError(f'invalid time_limit_s={_TIME_LIMIT.value!r}: allowed a number of seconds >= 0')
    use_compilation_cache(_CACHE_DIR.value)
  except ValueError as e:
    sys.exit(f'error: {e}')
  from ccem_jax import train  # heavy imports only once the flags are known to be good
  from ccem_jax.checkpoint import CheckpointError
  try:
    train.seed_sharding(config.num_seeds)  # on several devices num_seeds must split over them
  except ValueError as e:
    sys.exit(f'error: {e}')
  try:
    train.train_and_evaluate(config, _WORKDIR.value, resume=_RESUME.value, video=_VIDEO.value,
                             time_limit_s=_TIME_LIMIT.value)
  except (train.DivergenceError, CheckpointError) as e:
    sys.exit(f'error: {e}')


if __name__ == '__main__':
  app.run(main)
