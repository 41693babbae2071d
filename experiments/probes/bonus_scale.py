r"""Probe: Eq. 3's bonus under the paper's choices and under the authors' code's, from stored pixel metrics.

  python experiments/probes/bonus_scale.py [--results=results] [--icm_variant=ccem]

Why: Eq. 3 as the paper writes it (our defaults) squares the latent error and decays with the environment step;
the authors' code takes the error's L2 norm and decays with the agent step (BUILD_NOTES.md "Paper vs authors'
code"). Both pass through the running-maximum normalisation, so their effect on the bonus's size is not obvious.
This reads each stored run's logged period means and gives, at the first period with updates and at 100k:
- q = mean(d^2) / max(d^2), solved from the logged mean bonus r_i = C e^(-alpha E) q r_e^max (E the period's
  last env step, so q is slightly under-estimated where the period's own decay was larger);
- r_i over the extrinsic reward of an agent step (the period's training return x action repeat / 1000);
- the same ratio with the authors' pair, on the same errors: the decay at E / repeat, and mean(d) / max(d) in
  place of q, at most sqrt(q) since mean(d) <= sqrt(mean(d^2)): an upper bound, not a run.
Nothing here is used by the library. Result: BUILD_NOTES.md ("Session 59 review").
"""
import glob
import json
import math
import os

from absl import app
from absl import flags

from ccem_jax.config import TASKS
from ccem_jax.config import Config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_RESULTS = flags.DEFINE_string('results', os.path.join(ROOT, 'results'), 'Folder of results/<task>/<variant>/.')
_VARIANT = flags.DEFINE_string('icm_variant', 'ccem', 'Variant folder to read (one that runs the ICM).')


def bonus_scale(row: dict, task: str, decay: float = Config.intrinsic_decay) -> tuple[float, float, float]:
  """(q, r_i / r_e ours, r_i / r_e with the authors' pair at most) of one logged metrics row of `task`."""
  spec = TASKS[task]
  env_step, mean = row['env_step'], row['intrinsic_reward_mean']
  q = mean / (spec.intrinsic_weight * math.exp(-decay * env_step) * row['max_extrinsic'])
  authors = mean * math.exp(decay * env_step * (1 - 1 / spec.action_repeat)) / math.sqrt(q)
  extrinsic = row['train_return'] * spec.action_repeat / 1000
  return q, mean / extrinsic, authors / extrinsic


def main(argv):
  del argv
  print('| task (seeds) | period | q = mean(d^2) / max(d^2) | r_i / r_e, ours | r_i / r_e, authors\' pair (at most) |')
  print('|---|---|---|---|---|')
  for task in TASKS:
    files = sorted(glob.glob(os.path.join(_RESULTS.value, task, _VARIANT.value, 'metrics_s*.jsonl')))
    if not files:
      continue
    cells = {}
    for path in files:
      with open(path) as f:
        rows = {r['env_step']: r for r in map(json.loads, f)}
      first = min(s for s, r in rows.items() if r.get('intrinsic_reward_mean', 0) > 0)
      for name, step in (('first with updates', first), ('100k', 100_000)):
        if step in rows:
          cells.setdefault((name, step), []).append(bonus_scale(rows[step], task))
    for (name, step), values in cells.items():
      span = [f'{min(v[i] for v in values):.3f}-{max(v[i] for v in values):.3f}' for i in range(3)]
      print(f'| {task} ({len(files)}) | {name} ({step // 1000}k) | ' + ' | '.join(span) + ' |')


if __name__ == '__main__':
  app.run(main)
