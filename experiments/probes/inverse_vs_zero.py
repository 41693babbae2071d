r"""Probe: the logged inverse loss (Eq. 9) of finished runs beside what predicting a~_t = 0 would score.

  python experiments/probes/inverse_vs_zero.py --workdirs=<workdir>[,<workdir>...]

Why: metrics.jsonl's `inverse_loss` is Eq. 9, the sum over the H steps of a slice of Eq. 2 (itself a sum
over action dimensions with the default `inverse_reduction=sum`). Read against one step's loss it looks
like an inverse model that learned nothing; the fair floor is predicting zero on the run's own actions.
This restores each workdir's last checkpoint (raw orbax tree; H from the config saved beside it, read with
Checkpointer.restore_meta), takes every stored action of the replay buffer, and prints
H x mean_t sum_d a_t,d^2 (the predict-zero Eq. 9, uniform over the buffer; the logged loss is over
prioritised samples) beside the last logged `inverse_loss`. Nothing here is used by the library. Result: BUILD_NOTES.md ("walker-walk from states").
"""
import json
import os

from absl import app
from absl import flags
from absl import logging
import numpy as np
import orbax.checkpoint as ocp

from ccem_jax.checkpoint import Checkpointer

_WORKDIRS = flags.DEFINE_list('workdirs', None, 'Finished training workdirs.', required=True)


def main(argv):
  del argv
  logging.set_verbosity(logging.WARNING)  # orbax logs every restore at INFO
  print(f'{"workdir":40s} {"buffer steps":>12s} {"frac |a|>0.9":>12s} {"predict-0 Eq.9":>14s} '
        f'{"logged Eq.9":>11s} {"ratio":>6s}')
  for workdir in _WORKDIRS.value:
    ckpt = Checkpointer(workdir)
    step = ckpt.latest_step()
    path = ckpt.path(step)
    horizon = ckpt.restore_meta(step)['config']['horizon']  # H, the slice length of Eq. 9
    ckpt.close()
    state = ocp.StandardCheckpointer().restore(os.path.join(path, 'state'))
    action = np.asarray(state['replay']['action'])
    action = action.reshape(-1, action.shape[-1])
    action = action[np.abs(action).sum(-1) > 0]  # slots never written hold zeros
    zero_loss = horizon * float(np.mean(np.sum(action**2, axis=-1)))
    with open(os.path.join(workdir, 'metrics.jsonl')) as f:
      logged = [json.loads(line)['inverse_loss'] for line in f if 'inverse_loss' in line]
    print(f'{workdir:40s} {len(action):12d} {np.mean(np.abs(action) > 0.9):12.3f} {zero_loss:14.2f} '
          f'{logged[-1]:11.2f} {logged[-1] / zero_loss:6.3f}')


if __name__ == '__main__':
  app.run(main)
