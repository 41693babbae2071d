r"""Probe: one physics step of our tasks with MJX's JAX implementation (ours, with the while-loop line
search) against MuJoCo Warp through MJX (`impl='warp'`), on the same moving states; speed and agreement.

  python experiments/probes/warp_physics.py [--tasks=cartpole-swingup,cheetah-run] [--batches=1,1024]

Needs `warp-lang` and `mujoco-warp` (not project dependencies). Runs on a GPU, and on a CPU through warp's
CPU kernels (slow; for checking). Why: at batch 1 one MJX physics step costs about 3 ms on the H100, the
latency of the solver's loops (BUILD_NOTES.md "GPU, session 4"); MuJoCo Warp runs each stage as one kernel
over all worlds. Each row: median ms per step; then the largest |qpos| and |qvel| difference after one step
(the two solvers start from different warm starts, so agreement is to the solver's tolerance, not bitwise).
Nothing here is used by the library.
"""
import copy
import os
import sys

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
from mujoco.mjx.warp import types as mjx_warp_types
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from profile_ops import median_seconds  # pylint: disable=wrong-import-position

from ccem_jax import envs  # pylint: disable=wrong-import-position
from ccem_jax.envs import base  # pylint: disable=wrong-import-position

_TASKS = flags.DEFINE_list('tasks', ['cartpole-swingup', 'cheetah-run'], 'Tasks.')
_BATCHES = flags.DEFINE_list('batches', ['1', '1024'], 'Batch sizes (worlds).')
_REPEATS = flags.DEFINE_integer('repeats', 10, 'Timed calls per row.')
_CONTACTS_PER_WORLD = 32  # naconmax = this x batch (MJX-Warp sizes its contact buffer over all worlds)
_ROWS_PER_WORLD = 256  # njmax: constraint rows per world


def world_axes(d: mjx.Data) -> list:
  """vmap axes of the leaves of a warp mjx.Data: 0 per-world fields, None fields all worlds share."""
  ndim = mjx_warp_types._NDIM['Data']  # pylint: disable=protected-access

  def axis(path, leaf):
    want = ndim.get(jax.tree_util.keystr(path, simple=True, separator='.'))
    return 0 if want is not None and want >= 0 and want == leaf.ndim + 1 else None

  return [axis(path, leaf) for path, leaf in jax.tree_util.tree_flatten_with_path(d)[0]]


def vmap_worlds(fn, one: mjx.Data):
  """jax.vmap over worlds of `fn: Data -> arrays`, on leaf lists (None axes are no pytree prefix)."""
  axes = world_axes(one)
  treedef = jax.tree.structure(one)
  batched = jax.vmap(lambda leaves: fn(jax.tree.unflatten(treedef, leaves)), in_axes=(axes,))
  return lambda d: batched(jax.tree.leaves(d)), axes


def main(argv):
  del argv
  print(f'# {jax.devices()[0].device_kind}; ms per physics step (n_sub_steps of the task)', flush=True)
  for task in _TASKS.value:
    env = envs.make_env(task, backend='mjx', obs='state')
    n = env.mjx_task.n_sub_steps
    mj_model = copy.copy(env.mj_model)
    mj_model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)  # unsupported by the warp path
    warp_model = mjx.put_model(mj_model, impl='warp')
    for batch in map(int, _BATCHES.value):
      states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
      actions = jax.random.uniform(jax.random.PRNGKey(1), (batch, env.action_dim), minval=-1, maxval=1)
      states = jax.jit(jax.vmap(env.step))(states, actions)
      ctrl = jax.vmap(base.action_to_ctrl, in_axes=(0, None))(
          actions, np.asarray(env.mj_model.actuator_ctrlrange, np.float32))
      ours = jax.jit(jax.vmap(lambda d, c: base.physics_step(env.mjx_model, d.replace(ctrl=c), n)))
      one = mjx.make_data(mj_model, impl='warp', naconmax=_CONTACTS_PER_WORLD * batch,
                          njmax=_ROWS_PER_WORLD)

      def warp_step(d):
        d = jax.lax.fori_loop(0, n, lambda _, d: mjx.step(warp_model, d), d)
        return d.qpos, d.qvel

      batched_step, axes = vmap_worlds(warp_step, one)
      warp = jax.jit(batched_step)
      leaves = [x if a is None else jnp.broadcast_to(x, (batch,) + x.shape)
                for x, a in zip(jax.tree.leaves(one), axes)]
      worlds = jax.tree.unflatten(jax.tree.structure(one), leaves).replace(
          qpos=states.data.qpos, qvel=states.data.qvel, ctrl=ctrl, act=states.data.act)
      ref = ours(states.data, ctrl)
      qpos, qvel = warp(worlds)
      dq = float(jnp.max(jnp.abs(ref.qpos - qpos)))
      dv = float(jnp.max(jnp.abs(ref.qvel - qvel)))
      t_ours = median_seconds(ours, states.data, ctrl, repeats=_REPEATS.value)
      t_warp = median_seconds(warp, worlds, repeats=_REPEATS.value)
      print(f'{task:18s} x{n} batch {batch:5d}  MJX-JAX (ours) {1e3 * t_ours:9.3f} ms  '
            f'MJX-Warp {1e3 * t_warp:9.3f} ms  max|dqpos| {dq:.2e}  max|dqvel| {dv:.2e}', flush=True)


if __name__ == '__main__':
  app.run(main)
