r"""Probe: does the per-loss encoder Adam grow the consistency loss (Eq. 7) by running the encoder ahead of its
EMA target, or by growing the latents? cartpole-swingup from states on the CPU, per-loss vs shared.

  python experiments/probes/encoder_adam_states.py --workroot=/tmp/encoder_adam --seeds=0,1
  python experiments/probes/encoder_adam_states.py --workroot=/tmp/encoder_adam --seeds=0,1 --table_only

The config is tests/test_learning.py's (mlp_dim 128, 500 seed steps, ...) trained for 40k env steps with
an evaluation every 10k. Each run takes about 6 minutes on a 2-core CPU. The table prints, per evaluation,
the return and the metrics that separate the two causes: `consistency_loss / latent_scale` (relative
error) and `target_gap` (Eq. 7 between the online and EMA target encoders). Result: BUILD_NOTES.md
("Consistency loss of the per-loss encoder Adam"). Nothing here is used by the library.
"""
import csv
import json
import os
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), 'tests'))
from test_learning import LEARN  # pylint: disable=wrong-import-position

from ccem_jax import train  # pylint: disable=wrong-import-position
from ccem_jax.config import ENCODER_ADAMS, Config  # pylint: disable=wrong-import-position

_WORKROOT = flags.DEFINE_string('workroot', '/tmp/encoder_adam', 'Run folders: <workroot>/<adam>_s<seed>.')
_SEEDS = flags.DEFINE_list('seeds', ['0', '1'], 'Seeds of each encoder_adam.')
_ENV_STEPS = flags.DEFINE_integer('env_steps', 40_000, 'Env steps of each run.')
_TABLE_ONLY = flags.DEFINE_bool('table_only', False, 'Print the table of finished runs, train nothing.')


def main(argv):
  del argv
  for seed in map(int, _SEEDS.value):
    for adam in ENCODER_ADAMS:
      workdir = os.path.join(_WORKROOT.value, f'{adam}_s{seed}')
      if not _TABLE_ONLY.value:
        config = Config(**{**LEARN, 'env_steps': _ENV_STEPS.value, 'eval_every': 10_000,
                           'encoder_adam': adam, 'seed': seed})
        train.train_and_evaluate(config, workdir, resume=True)
      with open(os.path.join(workdir, 'eval.csv'), newline='') as f:
        returns = {int(r['env_step']): float(r['return']) for r in csv.DictReader(f)}
      with open(os.path.join(workdir, 'metrics.jsonl')) as f:
        for m in map(json.loads, f):
          print(f"{adam:8s} seed {seed} {m['env_step']:6d}: return {returns[m['env_step']]:6.1f} "
                f"consistency {m['consistency_loss']:.3f} latent_scale {m['latent_scale']:.3f} "
                f"relative {m['consistency_loss'] / m['latent_scale']:.3f} "
                f"target_gap {m['target_gap']:.4f}", flush=True)


if __name__ == '__main__':
  app.run(main)
