r"""Probe: how many top-level fusions (about one kernel each) the compiled update has under each
`optimizer_layout`, and which JAX ops the top-level ones come from.

  python experiments/probes/optimizer_fusions.py            # pixels, the paper's config, B = 256 (~2 min a layout)

Counts the `fusion(` instructions of the compiled program's ENTRY computation (those inside while loops not
included) on this machine's backend; per-op names are the last part of each fusion's `op_name` path that
is not inside a module (add, div, ...: the optimiser, the EMA targets, the parameter adds). Session 41's
answer on the CPU: BUILD_NOTES.md, "Decisions", `optimizer_layout`. Nothing here is used by the library.
"""
import collections
import os
import re
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import update_batch  # pylint: disable=wrong-import-position

from ccem_jax import agent as agent_lib, networks  # pylint: disable=wrong-import-position
from ccem_jax.config import OPTIMIZER_LAYOUTS, Config  # pylint: disable=wrong-import-position

_BATCH = flags.DEFINE_integer('batch', 256, 'Update batch size.')
_TOP = flags.DEFINE_integer('top', 8, 'JAX ops to list per layout.')


def entry_fusions(hlo_text: str) -> collections.Counter:
  """{JAX op: count} of the fusions of an HLO text's ENTRY computation, keyed by the third component of
  their op_name (e.g. 'add' for 'jit(update)/jit(update)/add', a module such as 'jvp(QHead)' otherwise)."""
  entry = hlo_text[hlo_text.index('\nENTRY'):].split('\n}', 1)[0]
  ops = collections.Counter()
  for line in entry.splitlines():
    if ' fusion(' in line:
      name = re.search(r'op_name="([^"]+)"', line)
      ops[name.group(1).split('/')[2] if name and name.group(1).count('/') >= 2 else '?'] += 1
  return ops


def main(argv):
  del argv
  key = jax.random.PRNGKey(0)
  for layout in OPTIMIZER_LAYOUTS:
    config = Config(batch_size=_BATCH.value, optimizer_layout=layout)
    agent = agent_lib.make_agent(config, networks.make_networks(config, (84, 84, 9), 6))
    batch = update_batch(config, (84, 84, 9), 6, key)
    ops = entry_fusions(jax.jit(agent.update).lower(agent.init(key), batch, key).compile().as_text())
    print(f'optimizer_layout={layout}: {sum(ops.values())} top-level fusions ({jax.devices()[0].platform}); '
          + ', '.join(f'{op} {n}' for op, n in ops.most_common(_TOP.value)), flush=True)


if __name__ == '__main__':
  app.run(main)
