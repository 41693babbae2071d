r"""Speed of each part and of whole training, printed as one table (and optionally saved as JSON).

  python experiments/benchmark.py                       # everything at the default sizes
  python experiments/benchmark.py --parts=plan,update --plan_batches=1,64
  python experiments/benchmark.py --parts=env --env_batches=1,64,1024 --tasks=cartpole-swingup
  python experiments/benchmark.py --parts=train --train_seeds=1,5 --train_env_steps=20000

Each timing is the median of --repeats calls after a compile-and-warm-up call, with
`jax.block_until_ready` around every call. Nothing here is asserted: numbers go to BUILD_NOTES.md.
"""
import json
import os
import sys
import tempfile
import time

import ccem_jax  # pylint: disable=unused-import  (first: sets the XLA:CPU flag before JAX starts)
from absl import app
from absl import flags

_PARTS = flags.DEFINE_list('parts', ['plan', 'update', 'env', 'physics', 'loop', 'train'],
                           'plan, update, env, physics (one sub-step, our line search vs MJX\'s), '
                           'loop (time per part inside the compiled loop), train.')
_TASKS = flags.DEFINE_list('tasks', ['cartpole-swingup'], 'Tasks for env and train parts.')
_PLANNERS = flags.DEFINE_list('planners', ['ccem', 'tdmpc'], 'Scoring functions for the plan part.')
_PLAN_BATCHES = flags.DEFINE_list('plan_batches', ['1', '64'], 'Env batch sizes for the plan part.')
_ENV_BATCHES = flags.DEFINE_list('env_batches', ['1', '64', '1024'], 'Env batch sizes (env part).')
_UPDATE_BATCH = flags.DEFINE_integer('update_batch', 256, 'Batch size of the update part.')
_UPDATE_SEEDS = flags.DEFINE_list('update_seeds', ['1'], 'Seeds vmapped in the update part.')
_UPDATE_WAYS = flags.DEFINE_list('update_ways', ['vmap', 'map', 'encoder_map'],
                                 'seed_update ways timed for several seeds in the update part.')
_TRAIN_SEEDS = flags.DEFINE_list('train_seeds', ['1', '5'], 'Seeds of the end-to-end part.')
_TRAIN_ENV_STEPS = flags.DEFINE_integer('train_env_steps', 20_000, 'Env steps of the train part.')
_LOOP_STEPS = flags.DEFINE_integer('loop_steps', 50, 'Agent steps per timed call of the loop part.')
_LOOP_PIECES = flags.DEFINE_list('loop_pieces', ['env', 'plan', 'insert', 'update'],
                                 'Rows of the loop part: env; + plan; + insert; + update.')
_TRAIN_BACKENDS = flags.DEFINE_list('train_backends', ['mjx'], 'mjx and/or dmc for the train part.')
_OBS = flags.DEFINE_string('obs', 'pixels', 'pixels or state.')
_PHYSICS = flags.DEFINE_list('physics', ['mjx'], "Physics of the env part: mjx and/or host (MuJoCo's C "
                             'step called back, envs/host.py); the physics part always times all three.')
_DMC = flags.DEFINE_bool('dmc', True, "Also measure dm_control's frames/s in the env part.")
_REPEATS = flags.DEFINE_integer('repeats', 10, 'Timed calls per measurement.')
_JSON_OUT = flags.DEFINE_string('json_out', None, 'Write the rows as JSON here too.')
_PROFILE = flags.DEFINE_bool('profile', False, 'After each timing, trace one more call and print its '
                             'device time per HLO op (experiments/profile_ops.py).')
_SET = flags.DEFINE_multi_string('set', [], 'Config overrides name=value (e.g. compute_dtype=bfloat16).')

ROWS = []
_PENDING_PROFILE = []  # --profile lines, printed after the next row so each profile sits under its timing


def _row(part, what, batch, seconds, unit_count, unit, note=''):
  ROWS.append(dict(part=part, what=what, batch=batch, ms=1e3 * seconds,
                   per_s=unit_count / seconds if seconds > 0 else float('nan'), unit=unit, note=note))
  print(f'{part:7s} {what:42s} batch {batch:>5} {1e3 * seconds:10.3f} ms '
        f'{unit_count / seconds:14,.0f} {unit}/s {note}', flush=True)
  if _PENDING_PROFILE:
    ROWS[-1]['profile'] = list(_PENDING_PROFILE)
    print('\n'.join(_PENDING_PROFILE), flush=True)
    _PENDING_PROFILE.clear()
  if _JSON_OUT.value:  # rewritten after every row, so a run cut short keeps what it measured
    import jax
    with open(_JSON_OUT.value, 'w') as f:
      json.dump(dict(devices=str(jax.devices()), rows=ROWS), f, indent=1)


def _time(jitted, *args, repeats=None):
  """Median seconds per call of `jitted` (compiled once here, then warmed up); with --profile, the
  device time per HLO op of one more call is printed after the timing row."""
  from profile_ops import median_seconds, profile
  compiled = jitted.lower(*args).compile()
  seconds = median_seconds(compiled, *args, repeats=repeats or _REPEATS.value)
  if _PROFILE.value:
    _PENDING_PROFILE.extend(profile(compiled, *args))
  return seconds


def _config(**kw):
  from ccem_jax.config import Config, parse_override
  kw.update(parse_override(text) for text in _SET.value)
  return Config(**kw)


def bench_plan():
  import jax
  import jax.numpy as jnp
  from ccem_jax import networks, planner as planner_lib
  for name in _PLANNERS.value:
    config = _config(planner=name, obs=_OBS.value)
    obs_shape = (84, 84, 9) if config.obs == 'pixels' else (5,)
    nets = networks.make_networks(config, obs_shape, 6)
    params = nets.init(jax.random.PRNGKey(0))
    planner = planner_lib.make_planner(config, nets, train=True)
    step = jnp.int32(config.seed_steps + config.horizon_schedule_steps)  # full horizon, past seed phase
    for batch in map(int, _PLAN_BATCHES.value):
      pstate = jax.vmap(lambda _: planner.init(step))(jnp.arange(batch))
      obs = jnp.zeros((batch,) + obs_shape, jnp.uint8 if config.obs == 'pixels' else jnp.float32)
      keys = jax.random.split(jax.random.PRNGKey(1), batch)
      plan = jax.jit(jax.vmap(planner.plan, in_axes=(None, 0, 0, 0, None)))
      seconds = _time(plan, params, pstate, obs, keys, step)
      _row('plan', f'{name} {config.num_samples}+{config.num_pi_trajs} x{config.iterations} '
           f'H={config.horizon} A=6', batch, seconds, batch, 'env-plans',
           f'{1e3 * seconds / batch:.3f} ms/env')


def bench_update():
  import jax
  import jax.numpy as jnp
  from ccem_jax import agent as agent_lib, networks, train
  from profile_ops import update_batch
  config = _config(obs=_OBS.value, batch_size=_UPDATE_BATCH.value)
  obs_shape = (84, 84, 9) if config.obs == 'pixels' else (5,)
  action_dim = 6
  nets = networks.make_networks(config, obs_shape, action_dim)
  agent = agent_lib.make_agent(config, nets)
  H, B = config.horizon, config.batch_size
  key = jax.random.PRNGKey(0)
  batch = update_batch(config, obs_shape, action_dim, key)
  flops = _flops(jax.jit(agent.update), agent.init(key), batch, key)
  if config.obs == 'pixels':  # The encoder's share: its passes in one update, alone (agent.encodings).
    per_loss = config.encoder_adam == 'per_loss'
    with_grad = (H + 1 if config.use_intrinsic else 1) + per_loss * (config.use_intrinsic
                                                                     + config.contrastive)
    without = H + (0 if config.use_intrinsic else H)  # target h(o_1..H), online h(o_1..H) without Eq. 9
    enc = agent.init(key).params['encoder']
    online = jnp.zeros((with_grad * B,) + obs_shape, jnp.uint8)
    other = jnp.zeros((without * B,) + obs_shape, jnp.uint8)
    forward = jax.jit(lambda p, o, t: (nets.encode(p, o).sum(), nets.encode(p, t).sum()))
    seconds = _time(forward, enc, online, other)
    _row('update', f'  encoder forward, {(with_grad + without) * B} images', 1, seconds, 1, 'calls',
         f'{_flops(forward, enc, online, other) / 1e9:.1f} GFLOP')
    grad = jax.jit(jax.grad(lambda p, o: jnp.sum(nets.encode(p, o) ** 2)))
    seconds = _time(grad, enc, online)
    _row('update', f'  encoder forward+backward, {with_grad * B} images', 1, seconds, 1, 'calls',
         f'{_flops(grad, enc, online) / 1e9:.1f} GFLOP')
  peak = _PEAK_FLOPS.get(jax.devices()[0].device_kind)
  for seeds in map(int, _UPDATE_SEEDS.value):
    # Seed after seed: the vmapped default-size agent init deadlocks XLA:CPU (BUILD_NOTES.md).
    states = jax.jit(lambda k: jax.lax.map(agent.init, k))(jax.random.split(key, seeds))
    batches = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,) + x.shape), batch)
    keys = jax.random.split(key, seeds)
    ways = {'vmap': jax.vmap(agent.update),
            'map': lambda s, b, k: jax.lax.map(lambda a: agent.update(*a), (s, b, k)),
            'encoder_map': agent.update_encoder_map}
    # 1 seed: the way training runs it (seed_update auto: map on GPU, vmap elsewhere).
    for way in (_UPDATE_WAYS.value if seeds > 1 else [train.resolve_seed_update(config.seed_update)]):
      update = jax.jit(ways[way])
      # The whole new state is returned: returning only a loss would let XLA drop the backward pass. The
      # batch is an argument, as in training: closed over, it was a ~100 MB constant in the HLO (B = 256).
      seconds = _time(update, states, batches, keys)
      note = (f'{seeds} seed(s), seed_update={way}; {flops / 1e9:.1f} GFLOP per seed (XLA cost analysis)'
              if seeds > 1 else f'1 seed, seed_update={way}; {flops / 1e9:.1f} GFLOP (XLA cost analysis)')
      if peak:
        bf16 = config.encoder_dtype == 'bfloat16'
        rate = peak[2] if bf16 else peak[1]
        floor = seeds * flops / rate
        note += (f'; floor at {peak[0]} {"BF16" if bf16 else "TF32"} {rate / 1e12:.0f} TFLOP/s '
                 f'{1e3 * floor:.3f} ms, measured/floor {seconds / floor:.1f}x')
      stem = '' if config.encoder_stem == 'direct' else f', {config.encoder_stem} stem'
      _row('update', f'{config.obs} B={B} H={H} {config.encoder_dtype} conv{stem}', seeds, seconds, seeds,
           'updates', note)


# Dense tensor-core peaks (TF32, BF16) from NVIDIA's datasheets (SXM parts); XLA runs float32 dots and
# convolutions as TF32 on these cards at JAX's default precision.
_PEAK_FLOPS = {'NVIDIA H100 80GB HBM3': ('H100 SXM', 494.7e12, 989.4e12),
               'NVIDIA H200': ('H200', 494.7e12, 989.4e12)}


def _flops(jitted, *args) -> float:
  """FLOPs of one call, from XLA's cost analysis of the program lowered (not compiled) for the CPU: the
  same count whatever the device (a compiled GPU program hides its cuDNN convolutions from the analysis,
  and jax 0.11.2 gives no cost analysis for a program lowered for the GPU)."""
  import jax
  cpu = jax.devices('cpu')[0]
  with jax.default_device(cpu):
    cost = jitted.lower(*jax.device_put(args, cpu)).cost_analysis()
  if isinstance(cost, (list, tuple)):
    cost = cost[0]
  return float(cost.get('flops', float('nan'))) if cost else float('nan')


def bench_env():
  import jax
  import jax.numpy as jnp
  from ccem_jax import envs
  for task in _TASKS.value:
    for physics in _PHYSICS.value:
      env = envs.make_env(task, backend='mjx', obs=_OBS.value, physics=physics)
      for batch in map(int, _ENV_BATCHES.value):
        keys = jax.random.split(jax.random.PRNGKey(0), batch)
        states = jax.jit(jax.vmap(env.reset))(keys)
        actions = jax.random.uniform(jax.random.PRNGKey(1), (batch, env.action_dim), minval=-1, maxval=1)
        step = jax.jit(jax.vmap(env.step))
        seconds = _time(jax.jit(lambda s, step=step: step(s, actions).obs), states)
        frames = batch if _OBS.value == 'pixels' else 0
        _row('env', f'mjx {task} {_OBS.value} physics={physics} (x{env.action_repeat} repeat)', batch,
             seconds, batch, 'agent-steps', f'{frames / seconds:,.0f} frames/s' if frames else '')
    if _DMC.value and _OBS.value == 'pixels':
      env = envs.make_env(task, backend='dmc', obs='pixels')
      state = env.reset(jax.random.PRNGKey(0))
      action = jnp.zeros(env.action_dim)
      t0 = time.perf_counter()
      n = 100
      for _ in range(n):
        state = env.step(state, action)
      seconds = (time.perf_counter() - t0) / n
      _row('env', f'dm_control {task} pixels (EGL render)', 1, seconds, 1, 'agent-steps',
           f'{1 / seconds:,.0f} frames/s')


_PHYSICS_STEPS = 10  # control steps per timed call of the physics part


def bench_physics():
  """One physics control step (n_sub_steps, no rendering; a median call of 10 steps in a scan, / 10)
  from states reached by random actions: with our while-loop line search (envs/base.py), with MJX's own
  scan of `ls_iterations` conds, and with MuJoCo's C step called back (physics='host', envs/host.py)."""
  import jax
  import numpy as np
  from ccem_jax import envs
  from ccem_jax.envs import base
  for task in _TASKS.value:
    env = envs.make_env(task, backend='mjx', obs='state')
    host_env = envs.make_env(task, backend='mjx', obs='state', physics='host')
    m, n = env.mjx_model, env.mjx_task.n_sub_steps
    for batch in map(int, _ENV_BATCHES.value):
      states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
      actions = jax.random.uniform(jax.random.PRNGKey(1), (batch, env.action_dim), minval=-1, maxval=1)
      states = jax.jit(jax.vmap(env.step))(states, actions)  # moving, with contacts where the task has them
      ctrl = jax.vmap(base.action_to_ctrl, in_axes=(0, None))(
          actions, np.asarray(env.mj_model.actuator_ctrlrange, np.float32))
      def in_scan(step):  # _PHYSICS_STEPS steps in one call: no per-call dispatch of mjx.Data's leaves
        return jax.jit(lambda x, c: jax.lax.scan(lambda x, _: (step(x, c), None), x, None,
                                                 length=_PHYSICS_STEPS)[0])

      for name, physics_step in (('while-loop line search (ours)', base.physics_step),
                                 ("MJX's scan line search", base.physics_step.__wrapped__)):
        step = in_scan(jax.vmap(lambda d, c, f=physics_step: f(m, d.replace(ctrl=c), n)))
        seconds = _time(step, states.data, ctrl) / _PHYSICS_STEPS
        _row('physics', f'mjx {task} x{n} sub-steps, {name}', batch, seconds, batch, 'env-steps')
      host_physics = host_env._host  # pylint: disable=protected-access
      bits = jax.jit(jax.vmap(host_physics.jax_initial_state))(states.data)
      one = jax.vmap(lambda b, d, c: host_physics.jax_step(b, d.replace(ctrl=c))[0])
      step = in_scan(lambda b, c: one(b, states.data, c))
      seconds = _time(step, bits, ctrl) / _PHYSICS_STEPS
      _row('physics', f'mjx {task} x{n} sub-steps, MuJoCo C called back (physics=host)', batch, seconds,
           batch, 'env-steps')


def bench_loop():
  """Time per agent step of the pieces of a training chunk, each a compiled lax.scan over --loop_steps
  agent steps of all seeds (MJX, full horizon past the seed phase): env step alone (random actions);
  plan + env step; plus replay insert; plus one update per seed (the whole training step). Differences
  between rows are the cost of each piece inside the loop, where the real chunk runs it."""
  import jax
  import jax.numpy as jnp
  from ccem_jax import train
  T = _LOOP_STEPS.value
  for task in _TASKS.value:
    for seeds in map(int, _TRAIN_SEEDS.value):
      config = _config(task=task, obs=_OBS.value, num_seeds=seeds)
      trainer = train.make_train(config)
      env = trainer.env
      rss = train.init_seeds(trainer)  # its env state is zeros: reset, as each episode of a chunk does
      rss = rss.replace(env=jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), seeds)))
      step0 = config.seed_steps + config.horizon_schedule_steps

      def scan(body):
        def run(rss):
          return jax.lax.scan(lambda c, t: (body(c, step0 + t), None), rss,
                              jnp.arange(T, dtype=jnp.int32))[0]
        return jax.jit(run)

      def env_only(rss, step):
        # Random actions, not zeros: a resting system leaves the constraint solver almost no work.
        actions = jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(0), step),
                                     (seeds, env.action_dim), minval=-1, maxval=1)
        return rss.replace(env=jax.vmap(env.step)(rss.env, actions))

      def plan_env(rss, step):
        rss, _, env_states = trainer.act_seeds(rss, step)
        return rss.replace(env=env_states)

      def with_learning(learning):
        def body(rss, step):
          old_obs = rss.env.obs
          rss, action, es = trainer.act_seeds(rss, step)
          rss, _ = trainer.learn_step(rss, old_obs, action, es.reward, es.obs, step, learning)
          return rss.replace(env=es)
        return body

      pieces = {'env': ('env step', env_only), 'plan': ('plan + env step', plan_env),
                'insert': ('plan + env step + replay insert', with_learning(jnp.bool_(False))),
                'update': ('whole training step (+ update)', with_learning(jnp.bool_(True)))}
      for piece in _LOOP_PIECES.value:
        if piece not in pieces:
          sys.exit(f'error: invalid loop_pieces={piece!r}: allowed {", ".join(pieces)}')
        name, body = pieces[piece]
        seconds = _time(scan(body), rss, repeats=min(_REPEATS.value, 3)) / T
        _row('loop', f'{task} {name} (seed_update={train.resolve_seed_update(config.seed_update)})',
             seeds, seconds, seeds, 'agent-steps', f'{1e3 * seconds:.2f} ms per agent step')


def bench_train():
  """Whole training runs of two evaluation periods; the second period (compiled, with its evaluation)
  gives the steady-state speed, the whole run the speed including compilation."""
  from ccem_jax import train
  for backend in _TRAIN_BACKENDS.value:
    for task in _TASKS.value:
      for seeds in map(int, _TRAIN_SEEDS.value):
        steps = _TRAIN_ENV_STEPS.value
        config = _config(task=task, obs=_OBS.value, backend=backend, num_seeds=seeds,
                         env_steps=steps, eval_every=steps // 2)
        with tempfile.TemporaryDirectory() as workdir:
          t0 = time.perf_counter()
          # Each period's progress line goes to stdout as it ends, so a run cut by a time limit still
          # shows how far it got (session 44 lost a 5-seed row that printed nothing).
          train.train_and_evaluate(config, workdir, log_stream=sys.stdout)
          seconds = time.perf_counter() - t0
          with open(os.path.join(workdir, 'metrics.jsonl')) as f:
            last = [json.loads(line) for line in f][-1]
        period = config.eval_every / last['env_steps_per_s']
        agent_steps = seeds * config.eval_every // config.repeat
        _row('train', f'{backend} {task} {_OBS.value}, 2nd period of {config.eval_every} env steps',
             seeds, period, agent_steps, 'agent-steps',
             f'{seeds * config.eval_every / period:,.0f} env steps/s (all seeds); whole run incl. '
             f'compile {seconds:.0f} s')


def main(argv):
  del argv
  sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  import jax
  print(f'# devices: {jax.devices()}  jax {jax.__version__}  '
        f'{time.strftime("%Y-%m-%d %H:%M", time.gmtime())} UTC', flush=True)
  parts = {'plan': bench_plan, 'update': bench_update, 'env': bench_env, 'physics': bench_physics,
           'loop': bench_loop,
           'train': bench_train}
  for part in _PARTS.value:
    if part not in parts:
      sys.exit(f'error: invalid parts={part!r}: allowed {", ".join(parts)}')
  for part in _PARTS.value:
    parts[part]()
  if _JSON_OUT.value:
    with open(_JSON_OUT.value, 'w') as f:
      json.dump(dict(devices=str(jax.devices()), rows=ROWS), f, indent=1)


if __name__ == '__main__':
  app.run(main)
