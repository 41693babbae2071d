"""Training: pure compiled chunks of collection + learning, and the one impure host driver.

`make_train(config)` returns a `Trainer` of pure functions over a `RunState` (everything one seed carries
between chunks), stacked over seeds on axis 0. The agent step counter is shared by all seeds and passed
unbatched, so the seed-phase and pre-training branches stay real `lax.cond`s.

On MJX one compiled chunk is `episodes_per_chunk` episodes: a `lax.scan` over episodes of a `lax.scan` over
agent steps (plan -> env step with rendering -> replay insert -> one update). The host acts only between
chunks (evaluation, logging, checkpoints). On dm_control (`backend='dmc'`) a host loop calls the same jitted
plan, replay and update functions per agent step.

Seeds: plan, env step and replay are vmapped over the seed axis; the update is vmapped too, or run seed after
seed (`seed_update='map'`, the default on GPU): a convolution vmapped over per-seed weights becomes one grouped
convolution, which on an H100 made 5 seeds' pixel updates 7.5x slower than running them one by one.

Schedule (TD-MPC's counts): uniform random actions for the first `seed_steps` agent steps; at the start of the
first episode after them, `seed_steps` updates at once and none during that episode (TD-MPC runs them after
it, BUILD_NOTES.md); from the next episode on, one update per agent step. Every episode is thus planned after
as many updates as TD-MPC's.
"""
from __future__ import annotations

import os
import time
from typing import Any, Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from ccem_jax import agent as agent_lib
from ccem_jax import envs as envs_lib
from ccem_jax import networks as networks_lib
from ccem_jax import planner as planner_lib
from ccem_jax import replay as replay_lib
from ccem_jax.config import Config


@flax.struct.dataclass
class RunState:
  """What one seed carries between agent steps and chunks."""
  agent: Any  # agent.TrainState
  planner: Any  # planner.PlannerState
  env: Any  # envs.EnvState (MJX backend; zeros after init: each episode resets it); None on dm_control
  replay: Any  # replay.ReplayState
  key: chex.PRNGKey


class Trainer(NamedTuple):
  """Pure pieces of training. `init` is for one seed, `init_seeds` for a stack of keys; the others take
  every seed's state stacked on axis 0."""
  config: Config
  env: Any
  nets: networks_lib.Networks
  agent: Any
  planner: Any
  eval_planner: Any
  replay: Any
  init: Callable[[chex.PRNGKey], RunState]
  init_seeds: Callable[[chex.Array], RunState]  # keys (S, 2) -> RunStates stacked on axis 0
  # (run_states, obs_t, action_t, reward_t, obs_tp1 (all S, ...), agent step, learning) ->
  # (run_states, per-step metrics (S,) incl. planner_std): replay insert and, if learning, one update per
  # seed.
  learn_step: Callable[..., tuple[RunState, dict]]
  # (run_states (S, ...), start agent step) -> (run_states, metrics stacked over steps), MJX only.
  chunk_seeds: Callable[..., tuple[RunState, dict]]
  # (run_states, agent step) -> (run_states, actions, next env states): plan + env step, MJX only.
  act_seeds: Callable[..., tuple[RunState, chex.Array, Any]]
  # run_states -> (run_states after `seed_steps` updates (end of the seed phase), their metrics
  # `pretrain_<name>` (S,), see `make_train`).
  pretrain: Callable[..., tuple[RunState, dict]]
  # (params (S, ...), keys (S, 2), agent step) -> episode returns (S, eval_episodes), MJX only.
  evaluate_seeds: Callable[..., chex.Array]
  episodes_per_chunk: int
  sharding: Any  # of every seed-stacked state and output (`seed_sharding`)


def resolve_seed_update(seed_update: str) -> str:
  """'auto' -> 'map' on GPU (5 pixel seeds on an H100: 65 ms mapped vs 483 ms vmapped per update) and
  'vmap' elsewhere (XLA:CPU runs convolutions inside loops slowly, mapped ones worst)."""
  if seed_update != 'auto':
    return seed_update
  return 'map' if jax.default_backend() == 'gpu' else 'vmap'


def _seed_groups(num_seeds: int) -> int:
  """Groups of seeds whose updates `seed_update='map'` runs one after another: one per device."""
  devices = len(jax.devices())
  return devices if devices > 1 and num_seeds % devices == 0 else 1


def newest_frame(config: Config, obs: chex.Array) -> chex.Array:
  """The part of an observation the replay stores: the newest RGB frame, or the whole state."""
  return obs[..., -3:] if config.obs == 'pixels' else obs


def _zeros_like_shapes(tree):
  return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), tree)


def make_train(config: Config) -> Trainer:
  """Builds the environment, networks, agent, planners and replay for `config`."""
  env = envs_lib.make_env(config.task, backend=config.backend, obs=config.obs, seed=config.seed,
                          action_repeat=config.repeat, episode_length=config.episode_length,
                          img_size=config.img_size, physics=config.physics)
  nets = networks_lib.make_networks(config, env.obs_shape, env.action_dim)
  agent = agent_lib.make_agent(config, nets)
  planner = planner_lib.make_planner(config, nets, train=True)
  eval_planner = planner_lib.make_planner(config, nets, train=False)
  replay = replay_lib.make_replay(config, env.obs_shape, env.action_dim)
  steps_per_episode = config.agent_steps_per_episode
  episodes_per_chunk = config.eval_every // config.episode_length
  on_mjx = config.backend == 'mjx'

  # Every chunk resets the environments at its first episode, so a fresh state needs only their structure:
  # zeros, and no MJX reset compiled into init (init_seeds with its compile, tests/test_train.py's STATE
  # config on a 2-core CPU: cartpole 14.7 s -> 6.1 s, finger-spin from pixels 50.1 s -> 6.5 s). Not a state
  # to step from: reset it first (experiments/benchmark.py does).
  env_shapes = jax.eval_shape(env.reset, jax.random.PRNGKey(0)) if on_mjx else None

  def init_all_but_agent(key_env, key_run):
    del key_env  # split off all the same: the other keys stay those of a run that reset here
    env_state = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), env_shapes) if on_mjx else None
    return RunState(agent=None, planner=planner.init(jnp.int32(0)), env=env_state,
                    replay=replay.init(), key=key_run)

  def init(key):
    key_agent, key_env, key_run = jax.random.split(key, 3)
    return init_all_but_agent(key_env, key_run).replace(agent=agent.init(key_agent))

  def init_many(keys):
    """`init` of every key, the same values. The agents are initialised seed after seed (`lax.map`):
    vmapped, the default-size agent init deadlocked XLA:CPU with 2 seeds (BUILD_NOTES.md, "Known
    problems"); the rest stays vmapped, so a sharded replay is never built whole on one device."""
    key_agent, key_env, key_run = jnp.moveaxis(jax.vmap(lambda k: jax.random.split(k, 3))(keys), 1, 0)
    rest = jax.vmap(init_all_but_agent)(key_env, key_run)
    return rest.replace(agent=jax.lax.map(agent.init, key_agent))

  num_groups = _seed_groups(config.num_seeds)
  seed_update = resolve_seed_update(config.seed_update)

  def update_seeds(rss, keys):
    """One update of every seed (stacked on axis 0): replay sampling and priorities are vmapped; the
    agent update is vmapped or, with `seed_update='map'`, run seed after seed (lax.map), which keeps
    XLA from turning per-seed conv weights into one grouped convolution; `'encoder_map'` maps only the
    encoder and vmaps the rest (`Agent.update_encoder_map`). With several devices the
    seeds are split into one group per device and only the seeds within a group are mapped."""
    keys = jax.vmap(jax.random.split)(keys)
    batches = jax.vmap(replay.sample)(rss.replay, keys[:, 0])
    if seed_update == 'vmap':
      agent_states, metrics = jax.vmap(agent.update)(rss.agent, batches, keys[:, 1])
    elif seed_update == 'encoder_map':
      agent_states, metrics = agent.update_encoder_map(rss.agent, batches, keys[:, 1], num_groups)
    else:
      agent_states, metrics = agent_lib.map_in_groups(
          lambda a: agent.update(*a), (rss.agent, batches, keys[:, 1]), num_groups)
    replay_states = jax.vmap(replay.update_priorities)(rss.replay, batches.indices,
                                                       metrics['td_error'])
    return rss.replace(agent=agent_states, replay=replay_states), metrics

  def _metric_shapes():
    rs = jax.eval_shape(init, jax.random.PRNGKey(0))
    rss = jax.tree.map(lambda x: jax.ShapeDtypeStruct((config.num_seeds,) + x.shape, x.dtype), rs)
    keys = jax.ShapeDtypeStruct((config.num_seeds, 2), jnp.uint32)
    _, metrics = jax.eval_shape(update_seeds, rss, keys)
    return metrics

  metric_shapes = _metric_shapes()

  def insert(rs, obs_t, action_t, reward_t, obs_tp1, step):
    """Replay insert of one transition of one seed; returns the state and the key of its update."""
    replay_state = replay.add(rs.replay, newest_frame(config, obs_t), action_t, reward_t,
                              newest_frame(config, obs_tp1))
    key, key_update = jax.random.split(rs.key)
    env_step = ((step + 1) * config.repeat).astype(jnp.int32)
    return rs.replace(replay=replay_state, key=key,
                      agent=rs.agent.replace(env_step=env_step)), key_update

  def learn_step(rss, obs_t, action_t, reward_t, obs_tp1, step, learning):
    """Replay insert of one transition per seed, then one update per seed if `learning` (unbatched)."""
    rss, keys = jax.vmap(insert, in_axes=(0, 0, 0, 0, 0, None))(rss, obs_t, action_t, reward_t,
                                                                 obs_tp1, step)

    def skip(rss, keys):
      del keys
      return rss, _zeros_like_shapes(metric_shapes)

    rss, metrics = jax.lax.cond(learning, update_seeds, skip, rss, keys)
    metrics = dict(metrics)
    metrics['td_error'] = jnp.mean(metrics['td_error'], axis=-1)
    metrics['reward'] = reward_t
    metrics['planner_std'] = jnp.mean(rss.planner.std.reshape(config.num_seeds, -1), axis=-1)
    return rss, metrics

  pretrain_shapes = {f'pretrain_{k}': jax.ShapeDtypeStruct((config.num_seeds,), jnp.float32)
                     for k in metric_shapes}

  def pretrain(rss):
    """`seed_steps` updates of every seed on the seed-phase data (TD-MPC). Returns the states and each
    metric of the updates reduced over them per seed, as `pretrain_<name>` (S,): the max for `*_max`
    metrics, else the mean (`td_error` first averaged over its batch, as per step)."""
    def per_seed(metrics):
      return {k: jnp.mean(v.reshape(config.num_seeds, -1), axis=1) for k, v in metrics.items()}

    def body(rss, _):
      keys = jax.vmap(jax.random.split)(rss.key)
      rss, metrics = update_seeds(rss.replace(key=keys[:, 0]), keys[:, 1])
      return rss, per_seed(metrics)

    rss, metrics = jax.lax.scan(body, rss, None, length=config.seed_steps)  # (seed_steps, S) each
    return rss, {f'pretrain_{k}': (jnp.max if k.endswith('_max') else jnp.mean)(v, axis=0)
                 for k, v in metrics.items()}

  def begin_episode(rs, ep_start):
    key, key_reset = jax.random.split(rs.key)
    return rs.replace(key=key, env=env.reset(key_reset), planner=planner.reset(rs.planner, ep_start))

  def act(rs, step):
    """Plan and step the environment for one seed."""
    key, key_plan = jax.random.split(rs.key)
    action, planner_state = planner.plan(rs.agent.params, rs.planner, rs.env.obs, key_plan, step)
    env_state = env.step(rs.env, action)
    return rs.replace(key=key, planner=planner_state), action, env_state

  act_seeds = jax.vmap(act, in_axes=(0, None))

  def episode(rss, ep_start):
    """One episode of every seed on MJX, starting at agent step `ep_start` (unbatched)."""
    rss = jax.vmap(begin_episode, in_axes=(0, None))(rss, ep_start)
    learning, first_learning_episode = episode_schedule(config, ep_start)
    rss, pretrain_metrics = jax.lax.cond(
        first_learning_episode, pretrain, lambda rss: (rss, _zeros_like_shapes(pretrain_shapes)), rss)

    def step_fn(rss, t):
      step = ep_start + t
      rss, action, env_states = act_seeds(rss, step)
      rss, metrics = learn_step(rss, rss.env.obs, action, env_states.reward, env_states.obs, step,
                                learning)
      metrics['env_invalid'] = env_states.invalid.astype(jnp.float32)
      return rss.replace(env=env_states), metrics

    rss, metrics = jax.lax.scan(step_fn, rss, jnp.arange(steps_per_episode, dtype=jnp.int32))
    return rss, (metrics, pretrain_metrics)

  def chunk(rss, start_step):
    """`episodes_per_chunk` episodes of every seed; per-step metrics (S, episodes, steps) and the
    pre-training's `pretrain_<name>` (S, episodes) (zeros but in the first learning episode)."""
    starts = start_step + steps_per_episode * jnp.arange(episodes_per_chunk, dtype=jnp.int32)
    # (episodes, steps, S) and (episodes, S)
    rss, (metrics, pretrain_metrics) = jax.lax.scan(episode, rss, starts)
    metrics = jax.tree.map(lambda x: jnp.moveaxis(x, 2, 0), metrics)
    return rss, {**metrics, **jax.tree.map(lambda x: jnp.moveaxis(x, 1, 0), pretrain_metrics)}

  # Every output of these keeps the seeds' sharding of the input (the state of `init_seeds`): left to XLA,
  # a sharded chunk returned some leaves replicated and the next call compiled the chunk again.
  sharding = seed_sharding(config.num_seeds)
  chunk_seeds = jax.jit(chunk, donate_argnums=0, out_shardings=sharding)
  pretrain_seeds = jax.jit(pretrain, donate_argnums=0, out_shardings=sharding)

  def evaluate_seeds(params, keys, step):
    """Returns (S, eval_episodes) of eval returns: seeds x episodes flattened into one env batch."""
    num_seeds = keys.shape[0]
    n = config.eval_episodes
    keys = jax.vmap(lambda k: jax.random.split(k, 2 * n))(keys)  # (S, 2n, 2)
    key_reset, key_plan = keys[:, :n], keys[:, n:]
    env_states = jax.vmap(env.reset)(key_reset.reshape(num_seeds * n, -1))
    pstate = jax.vmap(lambda _: eval_planner.init(step))(jnp.arange(num_seeds * n))
    pstate = jax.tree.map(lambda x: x.reshape((num_seeds, n) + x.shape[1:]), pstate)
    plan = jax.vmap(jax.vmap(eval_planner.plan, in_axes=(None, 0, 0, 0, None)),
                    in_axes=(0, 0, 0, 0, None))
    unflat = lambda x: x.reshape((num_seeds, n) + x.shape[1:])

    def step_fn(carry, t):
      env_states, pstate, key_plan, ret = carry
      keys = jax.vmap(jax.vmap(jax.random.split))(key_plan)
      obs = unflat(env_states.obs)
      action, pstate = plan(params, pstate, obs, keys[:, :, 0], step)
      env_states = jax.vmap(env.step)(env_states, action.reshape((num_seeds * n,) + action.shape[2:]))
      return (env_states, pstate, keys[:, :, 1], ret + unflat(env_states.reward)), None

    init = (env_states, pstate, key_plan, jnp.zeros((num_seeds, n), jnp.float32))
    (_, _, _, returns), _ = jax.lax.scan(step_fn, init, jnp.arange(steps_per_episode))
    return returns

  return Trainer(config=config, env=env, nets=nets, agent=agent, planner=planner,
                 eval_planner=eval_planner, replay=replay, init=init, init_seeds=init_many,
                 learn_step=learn_step,
                 chunk_seeds=chunk_seeds, act_seeds=act_seeds,
                 pretrain=pretrain_seeds,
                 evaluate_seeds=jax.jit(evaluate_seeds, out_shardings=sharding) if on_mjx else None,
                 episodes_per_chunk=episodes_per_chunk, sharding=sharding)



# ------------------------------------------------------------------------------------------- host driver
class DivergenceError(RuntimeError):
  """Training produced a non-finite loss; the last good checkpoint is kept."""


def seed_sharding(num_seeds: int):
  """A NamedSharding that splits the leading seed axis over all devices; on one device, that device.

  Never None: the state a checkpoint restores is committed to its devices, so the state of a fresh run must
  be too, or the resumed run lowers (and compiles) every program anew instead of hitting the compilation
  cache of the fresh one."""
  devices = jax.devices()
  if len(devices) == 1:
    return jax.sharding.SingleDeviceSharding(devices[0])
  if num_seeds % len(devices):
    raise ValueError(f'invalid num_seeds={num_seeds}: allowed multiples of the device count '
                     f'({len(devices)}) when running on several devices')
  mesh = jax.sharding.Mesh(np.array(devices), ('seeds',))
  return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec('seeds'))


def init_seeds(trainer: Trainer) -> RunState:
  """RunStates of all seeds stacked on a leading axis (sharded over devices when there are several)."""
  config = trainer.config
  keys = jnp.stack([jax.random.PRNGKey(config.seed + i) for i in range(config.num_seeds)])
  return jax.jit(trainer.init_seeds, out_shardings=trainer.sharding)(keys)


def eval_keys(config: Config, chunk: int) -> chex.Array:
  """Evaluation keys of every seed after `chunk`, independent of the training keys (resume-safe)."""
  return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(config.seed + i + 10_007), chunk)
                    for i in range(config.num_seeds)])


@jax.jit
def finite_per_seed(params) -> jax.Array:
  """(S,) whether every parameter of each seed of a seed-stacked tree is finite."""
  return jnp.stack([jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
                    for x in jax.tree.leaves(params)]).all(axis=0)


def summarize_chunk(config: Config, metrics: dict, learning: np.ndarray,
                    first: np.ndarray) -> list[dict]:
  """Per-seed summaries of a chunk's metrics: per-step ones (S, episodes, T) as means over the learning
  episodes' steps (`learning` (episodes,)), the pre-training's `pretrain_<name>` (S, episodes) taken from
  the first learning episode (`first` (episodes,), `chunk_schedule`); `*_max` metrics as maxima."""
  rows = []
  for s in range(config.num_seeds):
    row = {'train_return': float(np.mean(np.sum(metrics['reward'][s], axis=-1)))}
    for name, value in metrics.items():
      if name == 'reward':
        continue
      every_step = name in ('planner_std', 'env_invalid')
      if name.startswith('pretrain_'):
        v = np.asarray(value[s])[first]
      else:
        v = np.asarray(value[s]) if every_step else np.asarray(value[s])[learning]
      if v.size == 0:
        continue
      row[name] = float(np.max(v)) if name.endswith('_max') else float(np.mean(v))
    rows.append(row)
  return rows


class _DmcRunner:
  """dm_control backend: host environments, the same jitted plan / replay / update per agent step."""

  def __init__(self, trainer: Trainer):
    config = self.config = trainer.config
    seeds = [config.seed + i for i in range(config.num_seeds)]
    make = lambda seed: envs_lib.make_env(config.task, backend='dmc', obs=config.obs, seed=seed,
                                          action_repeat=config.repeat,
                                          episode_length=config.episode_length,
                                          img_size=config.img_size)
    self.envs = [make(s) for s in seeds]
    self.eval_envs = [make(s * 1000 + e) for s in seeds for e in range(config.eval_episodes)]
    planner, eval_planner = trainer.planner, trainer.eval_planner

    def act(rs, obs, step):
      key, key_plan = jax.random.split(rs.key)
      action, pstate = planner.plan(rs.agent.params, rs.planner, obs, key_plan, step)
      return rs.replace(key=key, planner=pstate), action

    def start_episode(rs, step):
      key, key_reset = jax.random.split(rs.key)
      return rs.replace(key=key, planner=planner.reset(rs.planner, step)), key_reset

    sharding = trainer.sharding  # outputs keep the seeds' sharding (see make_train)
    self._act = jax.jit(jax.vmap(act, in_axes=(0, 0, None)), donate_argnums=0, out_shardings=sharding)
    self._start = jax.jit(jax.vmap(start_episode, in_axes=(0, None)), donate_argnums=0,
                          out_shardings=sharding)
    # Donated: the replay inside the state is updated in place instead of copied every step.
    self._learn = jax.jit(trainer.learn_step, donate_argnums=0, out_shardings=sharding)
    self._pretrain = trainer.pretrain
    # Evaluation: one row per (seed, episode), split over the devices like the seeds. Its planner state
    # goes back in every step: given XLA's choice of output sharding instead, the second step of the
    # first evaluation compiled the plan again on several devices.
    plan = jax.vmap(eval_planner.plan, in_axes=(0, 0, 0, 0, None))
    self._eval_plan = jax.jit(plan, out_shardings=sharding)
    self._eval_init = jax.jit(jax.vmap(lambda _, step: eval_planner.init(step), in_axes=(0, None)),
                              out_shardings=sharding)
    self.steps_per_episode = config.agent_steps_per_episode
    self.episodes_per_chunk = trainer.episodes_per_chunk

  def chunk(self, states: RunState, start_step: int):
    config, T = self.config, self.steps_per_episode
    per_step, pretrain_metrics, pretrain_at = [], {}, None
    for e in range(self.episodes_per_chunk):
      ep_start = start_step + e * T
      states, key_reset = self._start(states, ep_start)
      learning, first_learning_episode = episode_schedule(config, np.int64(ep_start))
      if first_learning_episode:
        states, pretrain_metrics = self._pretrain(states)
        pretrain_at = e
      env_states = [env.reset(k) for env, k in zip(self.envs, np.asarray(key_reset))]
      learning = jnp.asarray(learning)
      episode = []
      for t in range(T):
        obs = np.stack([s.obs for s in env_states])
        states, action = self._act(states, obs, ep_start + t)
        action_np = np.asarray(action)
        nonfinite = ~np.isfinite(action_np).all(axis=-1)
        if nonfinite.any():  # dm_control would raise ValueError; the driver names the last checkpoint
          seeds = [config.seed + i for i in np.flatnonzero(nonfinite)]
          raise DivergenceError(f'non-finite action for seed(s) {seeds} at agent step {ep_start + t}')
        env_states = [env.step(s, a) for env, s, a in zip(self.envs, env_states, action_np)]
        obs_tp1 = np.stack([s.obs for s in env_states])
        reward = np.asarray([s.reward for s in env_states], np.float32)
        states, metrics = self._learn(states, obs, action, reward, obs_tp1,
                                      jnp.int32(ep_start + t), learning)
        metrics['env_invalid'] = jnp.asarray([s.invalid for s in env_states], jnp.float32)
        episode.append(metrics)
      per_step.append(jax.tree.map(lambda *x: jnp.stack(x, axis=1), *episode))
    metrics = jax.tree.map(lambda *x: jnp.stack(x, axis=1), *per_step)
    for name, value in pretrain_metrics.items():  # (S, episodes) as on MJX: zeros but where it ran
      metrics[name] = jnp.zeros((config.num_seeds, self.episodes_per_chunk)).at[:, pretrain_at].set(value)
    return states, metrics

  def evaluate(self, params, keys, step: int) -> np.ndarray:
    config = self.config
    num_seeds, n = config.num_seeds, config.eval_episodes
    keys = np.asarray(jax.vmap(lambda k: jax.random.split(k, 2 * n))(keys))  # (S, 2n, 2)
    env_states = [env.reset(k) for env, k in zip(self.eval_envs, keys[:, :n].reshape(-1, 2))]
    pstate = self._eval_init(jnp.arange(num_seeds * n), step)
    key_plan = jnp.asarray(keys[:, n:].reshape(-1, 2))  # one planner key per episode, as on MJX
    rep = jax.tree.map(lambda x: jnp.repeat(x, n, axis=0), params)
    returns = np.zeros(num_seeds * n)
    for _ in range(self.steps_per_episode):
      key_plan, key_now = jax.vmap(jax.random.split, out_axes=1)(key_plan)
      obs = np.stack([s.obs for s in env_states])
      action, pstate = self._eval_plan(rep, pstate, obs, key_now, step)
      env_states = [env.step(s, a) for env, s, a in zip(self.eval_envs, env_states,
                                                       np.asarray(action))]
      returns += np.asarray([s.reward for s in env_states])
    return returns.reshape(num_seeds, n)


def record_episode(trainer: Trainer, params, key: chex.PRNGKey, step: int, *, size: int = 84,
                   camera: int = 0) -> np.ndarray:
  """One evaluation episode of one seed's `params`, rendered at camera `camera`: (T+1, size, size, 3)."""
  config, env = trainer.config, trainer.env
  planner = trainer.eval_planner
  step = jnp.int32(step)
  if config.backend == 'dmc':
    dmc_env = envs_lib.make_env(config.task, backend='dmc', obs=config.obs, seed=config.seed,
                                action_repeat=config.repeat, episode_length=config.episode_length,
                                img_size=config.img_size)
    plan = jax.jit(planner.plan)
    env_state, pstate = dmc_env.reset(key), planner.init(step)
    frames = [dmc_env.physics.render(size, size, camera_id=camera)]
    for key_t in jax.random.split(key, config.agent_steps_per_episode):
      action, pstate = plan(params, pstate, env_state.obs, key_t, step)
      env_state = dmc_env.step(env_state, np.asarray(action))
      frames.append(dmc_env.physics.render(size, size, camera_id=camera))
    return np.stack(frames)
  from ccem_jax.envs.render import make_renderer  # only recording needs a second renderer
  renderer = make_renderer(env.mj_model, height=size, width=size, camera=camera)

  @jax.jit
  def run(params, key):
    key_reset, key_plan = jax.random.split(key)
    env_state = env.reset(key_reset)

    def step_fn(carry, key_t):
      env_state, pstate = carry
      action, pstate = planner.plan(params, pstate, env_state.obs, key_t, step)
      env_state = env.step(env_state, action)
      return (env_state, pstate), renderer.rgb(env.mjx_model, env_state.data)

    keys = jax.random.split(key_plan, config.agent_steps_per_episode)
    _, frames = jax.lax.scan(step_fn, (env_state, planner.init(step)), keys)
    return jnp.concatenate([renderer.rgb(env.mjx_model, env_state.data)[None], frames])

  return np.asarray(run(params, key))


def save_gif(frames: np.ndarray, path: str, fps: int = 25) -> None:
  """Writes (T, H, W, 3) uint8 frames as an animated GIF (written to a temporary name, then renamed)."""
  from PIL import Image
  images = [Image.fromarray(f) for f in frames]
  tmp = path + '.tmp'
  images[0].save(tmp, format='GIF', save_all=True, append_images=images[1:], duration=1000 // fps,
                 loop=0)
  os.replace(tmp, path)


def checkpointed(states: RunState) -> dict:
  """The part of the run state a checkpoint keeps. The env state is left out: every chunk ends at an
  episode end, and the next chunk resets the environments."""
  return dict(agent=states.agent, planner=states.planner, replay=states.replay, key=states.key)


def episode_schedule(config: Config, ep_start):
  """(learning, first) for episodes starting at agent step `ep_start` (a numpy or jax array, traced or
  not): the episode updates once per agent step; it is the first after the seed phase (`seed_steps`
  updates at its start, none during it). The one schedule of both backends and of `chunk_schedule`."""
  past_seed_phase = ep_start >= config.seed_steps
  first = past_seed_phase & (ep_start - config.agent_steps_per_episode < config.seed_steps)
  return past_seed_phase & ~first, first


def chunk_schedule(config: Config, chunk: int) -> tuple[np.ndarray, np.ndarray]:
  """(episodes,) bool masks (`episode_schedule`) of the episodes of evaluation period `chunk`."""
  per_episode = config.agent_steps_per_episode
  episodes = config.eval_every // config.episode_length
  return episode_schedule(config, (chunk * episodes + np.arange(episodes)) * per_episode)


def chunk_updates(config: Config, chunk: int) -> int:
  """Updates per seed in evaluation period `chunk`."""
  learning, first = chunk_schedule(config, chunk)
  return int(learning.sum() * config.agent_steps_per_episode + first.sum() * config.seed_steps)


def starts_in_time(config: Config, chunk: int, elapsed_s: float, last_chunk_s: float,
                   time_limit_s: float, update_s: float | None = None) -> bool:
  """Whether a time-limited call starts evaluation period `chunk` after an earlier period of this call:
  only if it would end inside the limit at the pace of the previous one (`last_chunk_s`). A period with
  more updates than the previous one (whose pace then says nothing, e.g. the end of the seed phase) is
  started only given `update_s`, the caller's estimate of one update of one seed in seconds (e.g. from
  experiments/benchmark.py): then its extra updates are counted at that cost."""
  extra = chunk_updates(config, chunk) - chunk_updates(config, chunk - 1)
  if extra <= 0:
    return elapsed_s + last_chunk_s <= time_limit_s
  if update_s is None:
    return False
  return elapsed_s + last_chunk_s + extra * config.num_seeds * update_s <= time_limit_s


def train_and_evaluate(config: Config, workdir: str, *, resume: bool = False, video: bool = False,
                       log_stream=None, time_limit_s: float | None = None,
                       update_s: float | None = None) -> list[dict]:
  """Runs training with evaluation, logging and checkpoints. The only impure function of training.

  With `video`, the last evaluation also writes `<workdir>/video_<env_step>.gif` (seed 0, one episode).
  With `time_limit_s`, no chunk is started that would end (at the pace of the previous chunk, checkpoint
  included) after that many seconds from the call, nor one with more updates than the previous chunk
  (its pace is unknown: the seed phase's chunks run none, the chunk that ends it `seed_steps` at once)
  unless `update_s` estimates one update of one seed (see `starts_in_time`); such a chunk waits for the
  next call, where it runs first. The run stops at its last checkpoint, to be
  continued with `resume=True` (for machines that limit the length of one command).
  Returns the evaluation rows written. Raises DivergenceError on a non-finite loss (no checkpoint of the
  diverged chunk is written) and checkpoint.CheckpointError for an unusable checkpoint on resume.
  """
  call_start = time.time()  # `time_limit_s` counts from here: setup and compilation included
  from ccem_jax.checkpoint import Checkpointer, config_dict  # orbax import is slow; only the driver needs it
  from ccem_jax.logger import RunLogger, software_versions
  os.makedirs(workdir, exist_ok=True)
  # JAX's in-memory tracing caches (LRU) change how a program lowers: after much other tracing in a process
  # (measured in the test suite), the same config lowered to other HLO than in a fresh process, missed the
  # persistent compilation cache and compiled anew (BUILD_NOTES.md, "Training loop"). Cleared, every run
  # lowers as in a fresh process.
  jax.clear_caches()
  trainer = make_train(config)
  logger = RunLogger(workdir, **({'stream': log_stream} if log_stream else {}))
  ckpt = Checkpointer(workdir)
  states = init_seeds(trainer)
  chunks_done = 0
  wall_offset = 0.0  # Wall time of the run before this call (resumed runs count on from their checkpoint).
  if resume and ckpt.latest_step() is not None:
    saved, meta = ckpt.restore(ckpt.latest_step(), checkpointed(states), config)
    states = states.replace(**saved)
    chunks_done = int(meta['chunks_done'])
    wall_offset = float(meta.get('wall_s', 0.0))
  if resume:  # rows of a period whose checkpoint was not written (also before the first checkpoint)
    logger.truncate_after(chunks_done * config.eval_every)
  # Which software and device made the rows from here on; a resume under others says so.
  device = jax.devices()[0]
  note = logger.software(chunks_done * config.eval_every,
                         dict(software_versions(), device=f'{device.platform}: {device.device_kind}'),
                         resume=resume)
  if note:
    logger.message(note)
  if config.backend == 'mjx':
    run_chunk, evaluate = trainer.chunk_seeds, trainer.evaluate_seeds
  else:
    runner = _DmcRunner(trainer)
    run_chunk, evaluate = runner.chunk, runner.evaluate
  steps_per_chunk = trainer.episodes_per_chunk * config.agent_steps_per_episode
  num_chunks = config.env_steps // config.eval_every
  seeds = [config.seed + i for i in range(config.num_seeds)]
  rows = []
  wall_start = time.time()
  last_chunk_s = 0.0
  stopped_early = False
  for c in range(chunks_done, num_chunks):
    t0 = time.time()
    if time_limit_s is not None and c > chunks_done and not starts_in_time(
        config, c, t0 - call_start, last_chunk_s, time_limit_s, update_s):
      logger.message(f'time limit: stopped after env step {c * config.eval_every} of {config.env_steps}; '
                     f'continue with --resume')
      stopped_early = True
      break
    start_step = c * steps_per_chunk
    env_step = (c + 1) * config.eval_every
    latest = ckpt.latest_step()
    last_good = f'the last good checkpoint is {ckpt.path(latest) if latest else "none"}'
    try:
      states, metrics = run_chunk(states, jnp.int32(start_step))
    except DivergenceError as e:  # the dm_control runner's non-finite action
      raise DivergenceError(f'{e} before env step {env_step}; {last_good}') from None
    metrics = jax.device_get(metrics)
    summaries = summarize_chunk(config, metrics, *chunk_schedule(config, c))
    # The parameters too: a planner with non-finite parameters still returns finite actions (TD-MPC's
    # nan_to_num of the scores), and no loss of a period says whether its last update diverged.
    params_ok = np.asarray(finite_per_seed(states.agent.params))
    bad = [s for s, row, ok in zip(seeds, summaries, params_ok)
           if not ok or not all(np.isfinite(list(row.values())))]
    invalid = [s for s, row in zip(seeds, summaries) if row['env_invalid'] > 0]
    if bad or invalid:
      raise DivergenceError(
          f'non-finite {"loss or parameters" if bad else "action or physics state"} for seed(s) '
          f'{bad or invalid} before env step {env_step}; {last_good}')
    end_step = start_step + steps_per_chunk
    returns = np.asarray(evaluate(states.agent.params, eval_keys(config, c), jnp.int32(end_step)))
    wall = time.time() - wall_start + wall_offset
    chunk_time = time.time() - t0
    mean_returns = returns.mean(axis=1)
    logger.eval_rows(env_step, seeds, mean_returns, wall)
    logger.metrics_rows([dict(env_step=env_step, seed=s, env_steps_per_s=config.eval_every / chunk_time,
                              **row) for s, row in zip(seeds, summaries)])
    ckpt.save(c + 1, checkpointed(states), {'config': config_dict(config), 'chunks_done': c + 1,
                              'env_step': env_step, 'wall_s': wall})
    last_chunk_s = time.time() - t0
    rows.extend(dict(env_step=env_step, seed=s, ret=float(r)) for s, r in zip(seeds, mean_returns))
    logger.progress(env_step, config.env_steps, config.eval_every / chunk_time,
                    f'eval return {mean_returns.mean():.1f}')
  ckpt.close()
  if video and rows and not stopped_early:
    seed0 = jax.tree.map(lambda x: x[0], states.agent.params)
    frames = record_episode(trainer, seed0, eval_keys(config, num_chunks)[0], num_chunks * steps_per_chunk)
    save_gif(frames, os.path.join(workdir, f'video_{config.env_steps}.gif'))
  return rows
