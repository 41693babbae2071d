r"""Probe: does XLA inline the nested `jax.jit`s of envs/base.py (physics_step, forward) into the program
that calls them?

  python experiments/probes/nested_jit_inlined.py [--task=cartpole-swingup] [--envs=4] [--steps=3]

Why: `physics_step` and `forward` are jitted so that a second trace of the same model reuses the traced jaxpr
(BUILD_NOTES.md "MJX traced once per process"); each nested jit lowers to a `func.call`. A call left in the
compiled HLO would be a fusion barrier. This prints the calls in the lowered StableHLO and in the compiled
HLO of a jitted `lax.scan` over the vmapped env step; nothing here is used by the library.
"""
import re

from absl import app
from absl import flags
import jax
import jax.numpy as jnp

from ccem_jax.envs import make_env

_TASK = flags.DEFINE_string('task', 'cartpole-swingup', 'Task.')
_ENVS = flags.DEFINE_integer('envs', 4, 'Batch of environments (vmapped).')
_STEPS = flags.DEFINE_integer('steps', 3, 'Agent steps in the scan.')


def main(_):
  env = make_env(_TASK.value, obs='state')
  states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), _ENVS.value))
  actions = jnp.zeros((_ENVS.value, env.action_dim))

  def rollout(s, a):
    return jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, a), None), s, None, length=_STEPS.value)[0]

  lowered = jax.jit(rollout).lower(states, actions)
  stablehlo = lowered.as_text()
  compiled = lowered.compile().as_text()
  calls = [line.strip() for line in compiled.splitlines() if re.search(r'\scall\(', line)]
  print(f'# {jax.devices()[0].device_kind}, jax {jax.__version__}, {_TASK.value}, {_ENVS.value} envs, '
        f'{_STEPS.value} steps')
  print(f'lowered StableHLO: {len(re.findall(r"call @", stablehlo))} func.call ops, '
        f'{len(re.findall(r"func.func", stablehlo))} functions')
  print(f'compiled HLO: {len(calls)} call instructions')
  for line in calls[:5]:
    print('  ', line[:160])


if __name__ == '__main__':
  app.run(main)
