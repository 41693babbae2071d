"""Side-by-side images (ours | dm_control) and parity numbers for ccem_jax.envs.render.

Writes docs/render_<domain>.png (rgb, upscaled 3x; top row ours, bottom row dm_control, one column
per state) and prints, per task, the segmentation agreement and the mean absolute rgb difference.

  MUJOCO_GL=egl python experiments/render_compare.py [--states 3] [--out docs]

With --bench, instead times jit(vmap(render)) on copies of one state per task:
  python experiments/render_compare.py --bench --batches 1,64,1024 [--tasks cheetah,walker]
"""
import argparse
import copy
import os
import time

os.environ.setdefault('MUJOCO_GL', 'egl')
os.environ.setdefault('JAX_PLATFORMS', 'cpu')

import jax  # pylint: disable=g-import-not-at-top
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np
from PIL import Image
from dm_control import suite

from ccem_jax.envs.render import make_renderer

TASKS = (('finger', 'spin'), ('cartpole', 'swingup'), ('reacher', 'easy'), ('cheetah', 'run'),
         ('walker', 'walk'), ('ball_in_cup', 'catch'))


def dm_states(domain, task, n_states, seed=0, steps=30, render_dm=True):
  """dm_control env after reset + random actions; returns (env, qpos, qvel, rgb, seg) (rgb and
  seg empty without render_dm, for machines without OpenGL)."""
  env = suite.load(domain, task, task_kwargs={'random': seed})
  rng = np.random.default_rng(seed)
  spec = env.action_spec()
  qpos, qvel, rgbs, segs = [], [], [], []
  env.reset()  # One episode: some tasks (reacher) move model constants on reset.
  for _ in range(n_states):
    for _ in range(steps):
      env.step(rng.uniform(spec.minimum, spec.maximum))
    physics = env.physics
    physics.forward()
    qpos.append(physics.data.qpos.copy())
    qvel.append(physics.data.qvel.copy())
    if not render_dm:
      continue
    rgbs.append(physics.render(84, 84, camera_id=0))
    seg = physics.render(84, 84, camera_id=0, segmentation=True)
    geom = int(mujoco.mjtObj.mjOBJ_GEOM)
    segs.append(np.where(seg[..., 1] == geom, seg[..., 0], -1))
  return env, np.stack(qpos), np.stack(qvel), np.array(rgbs), np.array(segs)


def mjx_batch(mj_model, qpos, qvel):
  """mjx model and a batch of mjx.forward-ed data with the given qpos / qvel (B, nq) / (B, nv)."""
  model = copy.deepcopy(mj_model)
  model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
  mx = mjx.put_model(model)
  d0 = mjx.make_data(mx)

  @jax.jit
  @jax.vmap
  def forward(q, v):
    return mjx.forward(mx, d0.replace(qpos=q, qvel=v))

  return mx, forward(qpos, qvel)


def compare(domain, task, n_states):
  """Renders both ways; returns (ours rgb, dm rgb, ours seg, dm seg) as (B, 84, 84, ...)."""
  env, qpos, qvel, dm_rgb, dm_seg = dm_states(domain, task, n_states)
  mj_model = env.physics.model.ptr
  renderer = make_renderer(mj_model, 84, 84, camera=0)
  mx, data = mjx_batch(mj_model, qpos, qvel)
  rgb = jax.jit(jax.vmap(renderer.rgb, in_axes=(None, 0)))(mx, data)
  seg = jax.jit(jax.vmap(renderer.segmentation, in_axes=(None, 0)))(mx, data)
  return np.asarray(rgb), dm_rgb, np.asarray(seg), dm_seg


def bench(domains, batches, reps=5):
  """Prints frames/s of jit(vmap(fn)) for rgb (default, and without shadows / reflections) and
  segmentation, on `batch` copies of one state (the work per frame does not depend on it)."""
  print('device:', jax.devices()[0].device_kind, flush=True)
  for domain, task in TASKS:
    if domain not in domains:
      continue
    env, qpos, qvel, _, _ = dm_states(domain, task, 1, render_dm=False)
    mj_model = env.physics.model.ptr
    mx, data = mjx_batch(mj_model, qpos, qvel)
    variants = [('rgb', {}), ('rgb no shadows/reflections', dict(shadows=False, reflections=False)),
                ('segmentation', {})]
    for name, kwargs in variants:
      renderer = make_renderer(mj_model, 84, 84, camera=0, **kwargs)
      fn = renderer.segmentation if name == 'segmentation' else renderer.rgb
      fn = jax.jit(jax.vmap(fn, in_axes=(None, 0)))
      for batch in batches:
        batched = jax.tree.map(lambda x, b=batch: jnp.repeat(x, b, axis=0), data)
        fn(mx, batched).block_until_ready()
        start = time.perf_counter()
        for _ in range(reps):
          fn(mx, batched).block_until_ready()
        seconds = (time.perf_counter() - start) / reps
        print(f'{domain} {name} batch {batch}: {batch / seconds:,.0f} frames/s '
              f'({1e3 * seconds:.2f} ms per call)', flush=True)


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument('--states', type=int, default=3)
  parser.add_argument('--out', default='docs')
  parser.add_argument('--bench', action='store_true')
  parser.add_argument('--batches', default='1,64,1024')
  parser.add_argument('--tasks', default=','.join(d for d, _ in TASKS))
  parser.add_argument('--reps', type=int, default=5)
  args = parser.parse_args()
  if args.bench:
    bench(args.tasks.split(','), [int(b) for b in args.batches.split(',')], args.reps)
    return
  os.makedirs(args.out, exist_ok=True)
  for domain, task in TASKS:
    rgb, dm_rgb, seg, dm_seg = compare(domain, task, args.states)
    agree = (seg == dm_seg).mean(axis=(1, 2))
    mad = np.abs(rgb.astype(np.int32) - dm_rgb.astype(np.int32)).mean(axis=(0, 1, 2))
    print(f'{domain}-{task}: seg agreement per state {np.round(100 * agree, 2)} %, '
          f'rgb mean |diff| per channel {np.round(mad, 2)} (0-255)')
    grid = np.concatenate([np.concatenate(list(rgb), 1), np.concatenate(list(dm_rgb), 1)], 0)
    image = Image.fromarray(grid).resize((grid.shape[1] * 3, grid.shape[0] * 3), Image.NEAREST)
    image.save(os.path.join(args.out, f'render_{domain}.png'))


if __name__ == '__main__':
  main()
