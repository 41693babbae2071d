"""Device-resident prioritised replay of whole episodes, as a pytree (see `make_replay`).

Storage follows TD-MPC's pixel buffer: one newest frame per agent step plus the final frame of each
episode, so a 3-frame observation costs one frame (3x less than storing stacks, 6x less than storing
obs and next_obs). Stacks are rebuilt when a slice is sampled, with the first frame of the episode
repeated before it, as the environment does at reset.

Capacity. Episodes all have T = config.agent_steps_per_episode agent steps (DMC ends episodes by time
limit only). The buffer holds E = min(buffer_capacity, total_agent_steps) // T episode slots (at least
one): the min keeps small runs from allocating gigabytes they never fill. The episode being written
occupies one of the E slots, so once the ring is full E - 1 complete episodes are sampleable while the
E-th is written; a run never wraps when buffer_capacity >= total_agent_steps.

Prioritised replay (Schaul et al. 2016, as TD-MPC): slice start i is drawn with probability
  P(i) = p_i^alpha / sum_k p_k^alpha,
over the starts of complete episodes that leave room for H actions; its importance weight is
  w_i = (N P(i))^-beta / max_{j in batch} (N P(j))^-beta,   N = number of sampleable starts.
An update stores p_i = min(|td_i|, 1e4) + 1e-6 (TD-MPC's clamp); an episode that completes gets, at every
start, the max of the priorities then stored in complete episodes (1 while there are none), as TD-MPC's
`ReplayBuffer.add`.
Draws invert the CDF in two levels, an episode and then a start within it (`two_level_cdfs`), so float32
keeps each P(i) to a few 1e-3 even at 250k stored steps.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from ccem_jax.config import Config

PRIORITY_EPS = 1e-6  # Added to |td| so no slice ever gets probability 0 (TD-MPC).
PRIORITY_MAX = 1e4  # |td| is clamped here first, so one early TD spike cannot dominate sampling (TD-MPC).


@flax.struct.dataclass
class Batch:
  """One sampled batch of length-(H+1) slices, time-major.

  obs:     (H+1, B, *obs_shape)  uint8 (84, 84, 9) stacked frames, or float32 (D,) states
  action:  (H, B, A)   float32
  reward:  (H, B)      float32 extrinsic reward
  weights: (B,)        float32 importance weights of prioritised replay (max-normalised)
  indices: (B,)        int32 flat index of each slice start, for `update_priorities`
  """
  obs: chex.Array
  action: chex.Array
  reward: chex.Array
  weights: chex.Array
  indices: chex.Array


@flax.struct.dataclass
class ReplayState:
  """The whole buffer of one environment stream. E episode slots of T agent steps each.

  frames:   (E, T+1, *frame_shape)  uint8 (h, w, 3) newest RGB frame, or float32 (D,) state;
            frames[e, t] is seen before action[e, t], frames[e, T] is the episode's final frame
  action:   (E, T, A)  float32
  reward:   (E, T)     float32
  priority: (E, T)     float32 p of the slice starting at (e, t); meaningful only where sampleable
  complete: (E,)       bool, slot e holds a whole episode (False while it is being written)
  slot:     ()         int32, slot of the episode being written
  step:     ()         int32, agent steps already written into it (0 <= step < T)
  """
  frames: chex.Array
  action: chex.Array
  reward: chex.Array
  priority: chex.Array
  complete: chex.Array
  slot: chex.Array
  step: chex.Array


class Replay(NamedTuple):
  """Pure functions over one stream's `ReplayState` plus its static sizes (see `make_replay`)."""
  init: Callable[[], ReplayState]
  add: Callable[..., ReplayState]
  sample: Callable[[ReplayState, chex.PRNGKey], Batch]
  update_priorities: Callable[[ReplayState, chex.Array, chex.Array], ReplayState]
  num_sampleable: Callable[[ReplayState], chex.Array]
  num_episodes: int  # E, episode slots.
  capacity_steps: int  # E * T, agent steps stored.
  bytes_per_step: int  # Frame + action + reward + priority bytes per stored step (see make_replay).


def two_level_cdfs(mass: chex.Array) -> tuple[chex.Array, chex.Array]:
  """CDFs of prioritised sampling in two levels: over episodes, then over the steps of each.

  Args:
    mass: (E, T) float32 p^alpha of every slice start, 0 where it may not be drawn.
  Returns:
    episode_cdf (E,): running sum of the episodes' masses; step_cdf (E, T): running sum along each row.
  One float32 CDF over all E*T entries (as before 2026-12-18) resolves an entry's share of the total only
  to the float32 spacing at the total: at 250k stored steps, priorities spread as TD errors are, up to 11x
  off (41 % at the 99th percentile; BUILD_NOTES "Replay"). In two levels each sum runs over at most
  max(E, T) entries: the entries of the 5 rows checked kept theirs to 2.2e-3 there (the test: 1 %).
  """
  chex.assert_rank(mass, 2)
  step_cdf = jnp.cumsum(mass, axis=1)
  return jnp.cumsum(step_cdf[:, -1]), step_cdf


def inverse_cdf_draw(episode_cdf: chex.Array, step_cdf: chex.Array, u: chex.Array
                     ) -> tuple[chex.Array, chex.Array]:
  """Inverse-CDF draws of (episode, step) from `two_level_cdfs`, with uniforms u of shape (2, B) in [0, 1).

  Episode e is the number of episode_cdf entries <= u[0] * total (searchsorted side='right', so an entry of
  zero mass is never drawn); step t likewise in row e with u[1] * (row e's total). A uniform that rounds up
  to a total is clamped to the last entry with mass. Counting (B x E and B x T compares) instead of a binary
  search: E and T are at most about 1000 here, and the compares vectorise where a search is a loop. Not
  `jax.random.categorical`: it draws a Gumbel noise per entry and per draw (B x E*T).
  Returns: episode (B,) int32, step (B,) int32; all entries 0 (an empty buffer) gives the last entries,
  finite.
  """
  chex.assert_rank([episode_cdf, step_cdf, u], [1, 2, 2])
  num_episodes, length = step_cdf.shape

  def count(cdf, target, axis_size):
    """Entries of each cdf row <= target, clamped to the last entry that carries mass."""
    mass = jnp.diff(cdf, prepend=0.0, axis=-1) > 0
    last = axis_size - 1 - jnp.argmax(mass[..., ::-1], axis=-1)
    return jnp.minimum(jnp.sum(cdf <= target[..., None], axis=-1), last).astype(jnp.int32)

  episode = count(episode_cdf[None, :], u[0] * episode_cdf[-1], num_episodes)  # (B,)
  rows = step_cdf[episode]  # (B, T)
  return episode, count(rows, u[1] * rows[:, -1], length)


def make_replay(config: Config, obs_shape: tuple[int, ...], action_dim: int) -> Replay:
  """Builds the replay of one environment stream.

  Args:
    config: the run's config; uses agent_steps_per_episode, total_agent_steps, buffer_capacity,
      horizon, batch_size, frame_stack, per_alpha, per_beta and obs.
    obs_shape: (h, w, 3 * frame_stack) for pixels (frame size taken from here) or (D,) for states.
    action_dim: A.
  Returns:
    A `Replay` of pure, jittable functions; seeds are a vmap over `ReplayState` at the call site.
    `bytes_per_step` = frame + 4 A + 4 (reward) + 4 (priority); the buffer allocates E * T of these
    plus one final frame per episode and E flags.
  """
  obs_shape = tuple(obs_shape)
  pixels = config.obs == 'pixels'
  if pixels:
    if len(obs_shape) != 3 or obs_shape[-1] != 3 * config.frame_stack:
      raise ValueError(f'invalid obs_shape={obs_shape!r}: allowed (h, w, {3 * config.frame_stack}) '
                       f'for obs=pixels with frame_stack={config.frame_stack}')
    frame_shape, frame_dtype = obs_shape[:-1] + (3,), jnp.uint8
  else:
    if len(obs_shape) != 1:
      raise ValueError(f'invalid obs_shape={obs_shape!r}: allowed (D,) for obs=state')
    frame_shape, frame_dtype = obs_shape, jnp.float32
  length = config.agent_steps_per_episode  # T
  horizon = config.horizon  # H
  if length < horizon:
    raise ValueError(f'invalid horizon={horizon}: allowed <= agent steps per episode ({length})')
  num_episodes = max(1, min(config.buffer_capacity, config.total_agent_steps) // length)  # E
  batch_size = config.batch_size
  num_stack = config.frame_stack
  alpha, beta = config.per_alpha, config.per_beta
  # Slices start at t <= T - H so that their H actions stay inside the episode. (TD-MPC stops at
  # T - H - 1 because it also reads an unused (H+1)-th action.)
  valid_start = np.arange(length) <= length - horizon  # (T,)
  starts_per_episode = length - horizon + 1
  frame_bytes = jnp.dtype(frame_dtype).itemsize * math.prod(frame_shape)
  bytes_per_step = frame_bytes + 4 * action_dim + 4 + 4

  def init() -> ReplayState:
    """An empty buffer; nothing is sampleable until the first episode completes."""
    return ReplayState(
        frames=jnp.zeros((num_episodes, length + 1) + frame_shape, frame_dtype),
        action=jnp.zeros((num_episodes, length, action_dim), jnp.float32),
        reward=jnp.zeros((num_episodes, length), jnp.float32),
        priority=jnp.zeros((num_episodes, length), jnp.float32),
        complete=jnp.zeros((num_episodes,), bool),
        slot=jnp.zeros((), jnp.int32),
        step=jnp.zeros((), jnp.int32))

  def sampleable(state: ReplayState) -> chex.Array:
    """(E, T) bool: slice starts that may be drawn."""
    return state.complete[:, None] & valid_start[None, :]

  def num_sampleable(state: ReplayState) -> chex.Array:
    """() int32 number of slice starts that may be drawn: complete episodes x (T - H + 1)."""
    return jnp.sum(state.complete, dtype=jnp.int32) * starts_per_episode

  def add(state: ReplayState, frame_t: chex.Array, action_t: chex.Array, reward_t: chex.Array,
          frame_tp1: chex.Array) -> ReplayState:
    """Writes one agent step of the episode in progress.

    Args:
      state: the buffer.
      frame_t: frame_shape, newest frame (pixels: last 3 channels of obs_t) or state before the action.
      action_t: (A,) float32.
      reward_t: () float32.
      frame_tp1: frame_shape, the same after the action.
    Returns:
      The buffer with the step written. Writing step 0 of a slot withdraws the episode it held; writing
      step T-1 completes the episode: it becomes sampleable at max priority and the next slot is begun.
    """
    chex.assert_shape([frame_t, frame_tp1], frame_shape)
    chex.assert_shape(action_t, (action_dim,))
    chex.assert_shape(reward_t, ())
    slot, step = state.slot, state.step
    frame_pair = jnp.stack([frame_t, frame_tp1]).astype(frame_dtype)[None]
    frames = jax.lax.dynamic_update_slice(
        state.frames, frame_pair, (slot, step) + (0,) * len(frame_shape))
    action = state.action.at[slot, step].set(action_t.astype(jnp.float32))
    reward = state.reward.at[slot, step].set(reward_t.astype(jnp.float32))
    complete = state.complete.at[slot].set(state.complete[slot] & (step > 0))
    done = step + 1 == length
    # TD-MPC's new-episode priority: the max stored in the episodes that can be sampled (1 if none).
    stored = jnp.where(sampleable(state.replace(complete=complete)), state.priority, 0.0)
    max_priority = jnp.where(jnp.any(complete), jnp.max(stored), 1.0)
    row = jnp.where(done, jnp.full((1, length), max_priority), state.priority[slot][None])
    priority = jax.lax.dynamic_update_slice(state.priority, row, (slot, 0))
    complete = complete.at[slot].set(complete[slot] | done)
    return state.replace(
        frames=frames, action=action, reward=reward, priority=priority, complete=complete,
        slot=jnp.where(done, (slot + 1) % num_episodes, slot).astype(jnp.int32),
        step=jnp.where(done, 0, step + 1).astype(jnp.int32))

  def draw(state: ReplayState, key: chex.PRNGKey) -> tuple[chex.Array, chex.Array]:
    """B flat slice starts drawn with replacement from P(i), and their P(i) (`inverse_cdf_draw`)."""
    mass = jnp.where(sampleable(state), state.priority ** alpha, 0.0)  # (E, T)
    episode_cdf, step_cdf = two_level_cdfs(mass)
    u = jax.random.uniform(key, (2, batch_size))
    episode, step = inverse_cdf_draw(episode_cdf, step_cdf, u)
    return episode * length + step, mass[episode, step] / jnp.maximum(episode_cdf[-1], 1e-30)

  def sample(state: ReplayState, key: chex.PRNGKey) -> Batch:
    """B slices of H+1 observations, H actions and rewards, inside complete episodes.

    Returns:
      `Batch` with obs (H+1, B, *obs_shape): pixels rebuild stacks [f_{j-2}, f_{j-1}, f_j] (oldest
      first on the channel axis) with indices below 0 clamped to the episode's first frame. Undefined
      (but finite) while `num_sampleable(state) == 0`.
    """
    indices, prob = draw(state, key)  # (B,), (B,)
    episode, start = indices // length, indices % length
    # Guards keep the weights finite (all 1) on an empty buffer.
    weights = (jnp.maximum(num_sampleable(state), 1) * jnp.maximum(prob, 1e-30)) ** -beta
    weights = weights / jnp.max(weights)
    time = start[None, :] + jnp.arange(horizon + 1)[:, None]  # (H+1, B)
    if pixels:
      # Frame m (oldest first) of the stack at time j is f_{max(j - (S-1) + m, 0)}.
      stack_time = jnp.maximum(time[..., None] - (num_stack - 1) + jnp.arange(num_stack), 0)
      stacks = state.frames[episode[None, :, None], stack_time]  # (H+1, B, S, h, w, 3)
      stacks = jnp.moveaxis(stacks, 2, -2)  # (H+1, B, h, w, S, 3)
      obs = stacks.reshape(stacks.shape[:-2] + (num_stack * 3,))
    else:
      obs = state.frames[episode[None, :], time]  # (H+1, B, D)
    batch = Batch(
        obs=obs,
        action=state.action[episode[None, :], time[:-1]],
        reward=state.reward[episode[None, :], time[:-1]],
        weights=weights.astype(jnp.float32),
        indices=indices)
    chex.assert_shape(batch.obs, (horizon + 1, batch_size) + obs_shape)
    chex.assert_shape(batch.action, (horizon, batch_size, action_dim))
    return batch

  def update_priorities(state: ReplayState, indices: chex.Array, td_error: chex.Array
                        ) -> ReplayState:
    """Stores p = min(|td|, 1e4) + 1e-6 at the sampled slice starts.

    Args:
      state: the buffer.
      indices: (B,) int32 `Batch.indices`.
      td_error: (B,) float32 TD error of each slice (TD-MPC: the rho-weighted L1 TD error summed over
        the horizon). A start drawn twice keeps one of its two values.
    """
    chex.assert_rank([indices, td_error], 1)
    chex.assert_equal_shape([indices, td_error])
    priority = state.priority.reshape(-1).at[indices].set(
        jnp.minimum(jnp.abs(td_error), PRIORITY_MAX) + PRIORITY_EPS)
    return state.replace(priority=priority.reshape(state.priority.shape))

  return Replay(init=init, add=add, sample=sample, update_priorities=update_priorities,
                num_sampleable=num_sampleable, num_episodes=num_episodes,
                capacity_steps=num_episodes * length, bytes_per_step=bytes_per_step)
