"""Tests of the prioritised episode replay on tiny hand-made episodes, jitted and vmapped over 3 seeds.

Frames are 2x2 RGB images that encode where they come from: pixel (0, 0) holds 10 * t + channel (t
the step in the episode), pixel (0, 1) the episode number and pixel (1, 0) the seed, so every stack
of a sample can be checked by value.
"""
import collections

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ccem_jax.config import Config
from ccem_jax.replay import inverse_cdf_draw, make_replay, two_level_cdfs

T = 4  # Agent steps per episode.
H = 2  # Horizon: slices of 3 observations, starts 0..2 of each episode.
B = 8
A = 2
SEEDS = jnp.arange(3)
# 3 episode slots of 4 steps; alpha, beta as TD-MPC.
CONFIG = Config(episode_length=T, action_repeat=1, horizon=H, batch_size=B, buffer_capacity=12)
PIXELS = (2, 2, 9)


def make_frame(seed, episode, t):
  """(2, 2, 3) uint8 frame that names its step, episode and seed."""
  frame = jnp.zeros((2, 2, 3), jnp.int32)
  frame = frame.at[0, 0].set(10 * t + jnp.arange(3))
  frame = frame.at[0, 1].set(episode)
  frame = frame.at[1, 0].set(seed)
  return frame.astype(jnp.uint8)


def make_writer(replay, num_steps, first_step=0, pixels=True, transform=lambda w: jax.jit(jax.vmap(w))):
  """`transform` (default jit(vmap over seeds)) of `num_steps` agent steps from global step first_step.

  Step g is step t = g % T of episode g // T, with action [g, seed] and reward 100 e + t + seed / 2.
  """

  def write(rstate, seed):
    def step(rstate, g):
      episode, t = g // T, g % T
      if pixels:
        frame_t, frame_tp1 = make_frame(seed, episode, t), make_frame(seed, episode, t + 1)
      else:
        frame_t = jnp.array([seed, episode, t], jnp.float32)
        frame_tp1 = jnp.array([seed, episode, t + 1], jnp.float32)
      action_t = jnp.array([g, seed], jnp.float32)
      reward_t = (100 * episode + t + 0.5 * seed).astype(jnp.float32)
      return replay.add(rstate, frame_t, action_t, reward_t, frame_tp1), None

    steps = jnp.arange(first_step, first_step + num_steps)
    return jax.lax.scan(step, rstate, steps)[0]

  return transform(write)


def init_all(replay):
  return jax.vmap(lambda _: replay.init())(SEEDS)


def sample_many(replay, rstate, num_keys, seed=0):
  """Batches for `num_keys` keys per seed: leaves (seeds, keys, ...)."""
  keys = jax.random.split(jax.random.key(seed), (3, num_keys))
  return jax.jit(jax.vmap(jax.vmap(replay.sample, in_axes=(None, 0))))(rstate, keys)


def env_observations(frames):
  """What a frame-stacking environment wrapper returns: reset fills the stack with the first frame."""
  stack = collections.deque([frames[0]] * 3, maxlen=3)
  observations = [np.concatenate(stack, axis=-1)]
  for frame in frames[1:]:
    stack.append(frame)
    observations.append(np.concatenate(stack, axis=-1))
  return np.stack(observations)


def test_sizes_and_bytes():
  replay = make_replay(CONFIG, PIXELS, A)
  assert (replay.num_episodes, replay.capacity_steps) == (3, 12)
  # 84*84*3 uint8 frame + A float32 actions + float32 reward + float32 priority.
  big = Config(task='cartpole-swingup')
  assert make_replay(big, (84, 84, 9), 1).bytes_per_step == 21168 + 4 + 4 + 4
  assert make_replay(big, (84, 84, 9), 6).bytes_per_step == 21168 + 24 + 4 + 4
  assert make_replay(Config(obs='state'), (5,), 1).bytes_per_step == 20 + 4 + 4 + 4
  # Capacity: buffer_capacity 1M capped by the run's 100k / 8 = 12500 agent steps = 100 episodes.
  assert make_replay(big, (84, 84, 9), 1).num_episodes == 100
  # Rounded down to whole episodes: 1000 // 125 = 8.
  assert make_replay(Config(buffer_capacity=1000), (84, 84, 9), 1).num_episodes == 8
  with pytest.raises(ValueError, match='obs_shape'):
    make_replay(CONFIG, (2, 2, 3), A)


def test_frame_stacks_match_the_environment():
  replay = make_replay(CONFIG, PIXELS, A)
  rstate = make_writer(replay, T)(init_all(replay), SEEDS)
  assert replay.num_sampleable(jax.tree.map(lambda x: x[0], rstate)) == 3
  batch = sample_many(replay, rstate, 16)
  chex.assert_shape(batch.obs, (3, 16, H + 1, B, 2, 2, 9))
  chex.assert_type(batch.obs, jnp.uint8)
  # Start 0 by hand: obs_0 = [f0 f0 f0], obs_1 = [f0 f0 f1], obs_2 = [f0 f1 f2], oldest first.
  start0 = np.array(batch.indices == 0)
  assert start0.any()
  hand = np.array([[0, 1, 2, 0, 1, 2, 0, 1, 2],
                   [0, 1, 2, 0, 1, 2, 10, 11, 12],
                   [0, 1, 2, 10, 11, 12, 20, 21, 22]], np.uint8)
  obs = np.moveaxis(np.array(batch.obs), 2, -4)  # (seeds, keys, B, H+1, 2, 2, 9)
  np.testing.assert_array_equal(obs[start0][:, :, 0, 0], np.broadcast_to(hand, (start0.sum(), 3, 9)))
  # Every slice of every seed equals the wrapper's observations from its start.
  starts = np.array(batch.indices)
  assert set(starts.ravel()) == {0, 1, 2}
  for seed in range(3):
    frames = [np.array(make_frame(seed, 0, t)) for t in range(T + 1)]
    expected = env_observations(frames)  # (T+1, 2, 2, 9)
    for key in range(16):
      for b in range(B):
        s = starts[seed, key, b]
        np.testing.assert_array_equal(obs[seed, key, b], expected[s:s + H + 1])
        np.testing.assert_array_equal(batch.action[seed, key, :, b, 0], s + np.arange(H))
        np.testing.assert_array_equal(batch.reward[seed, key, :, b], s + np.arange(H) + 0.5 * seed)


def test_state_observations_are_stored_as_they_are():
  config = Config(obs='state', episode_length=T, action_repeat=1, horizon=H, batch_size=B,
                  buffer_capacity=12)
  replay = make_replay(config, (3,), A)
  rstate = make_writer(replay, T, pixels=False)(init_all(replay), SEEDS)
  batch = sample_many(replay, rstate, 4)
  chex.assert_shape(batch.obs, (3, 4, H + 1, B, 3))
  start = np.array(batch.indices)[:, :, None, :]  # (seeds, keys, 1, B)
  np.testing.assert_array_equal(batch.obs[..., 0], np.broadcast_to(np.arange(3)[:, None, None, None],
                                                                    start.shape[:2] + (H + 1, B)))
  np.testing.assert_array_equal(batch.obs[..., 1], 0)
  np.testing.assert_array_equal(batch.obs[..., 2], start + np.arange(H + 1)[:, None])


def slice_origins(batch):
  """(episode, step of each observation) of every sampled slice: (..., B), (..., H+1, B)."""
  episode = np.array(batch.obs[..., 0, 1, 0])  # (..., H+1, B)
  step = np.array(batch.obs[..., 0, 0, -3]) // 10  # Newest frame of each stack.
  return episode, step


def test_slices_stay_in_complete_episodes_and_the_ring_overwrites():
  replay = make_replay(CONFIG, PIXELS, A)
  # Episodes 0 and 1 complete, episode 2 half written (slot 2).
  rstate = make_writer(replay, 2 * T + 2)(init_all(replay), SEEDS)
  np.testing.assert_array_equal(jax.vmap(replay.num_sampleable)(rstate), [6, 6, 6])
  episode, step = slice_origins(sample_many(replay, rstate, 32))
  assert set(episode.ravel()) == {0, 1}
  # One episode per slice; consecutive steps inside it; never past its last observation T.
  assert (episode == episode[..., :1, :]).all()
  np.testing.assert_array_equal(np.diff(step, axis=-2), 1)
  assert step.max() == T and step[..., 0, :].max() == T - H

  # Episode 2 completes; episode 3's first step reuses slot 0, withdrawing episode 0 at once.
  rstate = make_writer(replay, T - 2 + 1, first_step=2 * T + 2)(rstate, SEEDS)
  np.testing.assert_array_equal(jax.vmap(replay.num_sampleable)(rstate), [6, 6, 6])
  episode, step = slice_origins(sample_many(replay, rstate, 32))
  assert set(episode.ravel()) == {1, 2}
  # Episode 3 completes in slot 0: three episodes, slot 0 now holds episode 3's frames and actions.
  rstate = make_writer(replay, T - 1, first_step=3 * T + 1)(rstate, SEEDS)
  np.testing.assert_array_equal(jax.vmap(replay.num_sampleable)(rstate), [9, 9, 9])
  batch = sample_many(replay, rstate, 32)
  episode, step = slice_origins(batch)
  assert set(episode.ravel()) == {1, 2, 3}
  in_slot0 = np.array(batch.indices) < T
  np.testing.assert_array_equal(episode[..., 0, :][in_slot0], 3)
  np.testing.assert_array_equal(batch.action[..., 0, :, 0][in_slot0],
                                3 * T + np.array(batch.indices)[in_slot0])
  np.testing.assert_array_equal(rstate.slot, [1, 1, 1])
  np.testing.assert_array_equal(rstate.step, [0, 0, 0])


def test_prioritised_sampling_frequency_weights_and_max_priority():
  replay = make_replay(CONFIG, PIXELS, A)
  rstate = make_writer(replay, 2 * T)(init_all(replay), SEEDS)
  # New episodes on an empty buffer get priority 1 at starts 0..T-H.
  np.testing.assert_array_equal(rstate.priority[:, :2, :T - H + 1], 1.0)
  # The update gives slice start 5 (episode 1, step 1) TD error -31 and start 0 TD error 0.5.
  indices = jnp.broadcast_to(jnp.array([5, 0], jnp.int32), (3, 2))
  td_error = jnp.broadcast_to(jnp.array([-31.0, 0.5]), (3, 2))
  rstate = jax.jit(jax.vmap(replay.update_priorities))(rstate, indices, td_error)
  np.testing.assert_allclose(rstate.priority[:, 1, 1], 31.0 + 1e-6)
  np.testing.assert_allclose(rstate.priority[:, 0, 0], 0.5 + 1e-6)

  num_keys = 500
  batch = sample_many(replay, rstate, num_keys)
  drawn = np.array(batch.indices)  # (3, 500, 8)
  assert set(drawn.ravel()) <= {0, 1, 2, 4, 5, 6}
  # P(5) = 31^a / (31^a + 0.5^a + 4) with a = 0.6: 7.8490 / 12.5088 = 0.6275. Over 4000 draws the
  # count is binomial with sd sqrt(4000 * 0.6275 * 0.3725) = 30.6; a 5-sd band (+-0.038) fails for a
  # correct sampler with probability < 1e-6, whatever the (here fixed) key.
  p5 = 31 ** 0.6 / (31 ** 0.6 + 0.5 ** 0.6 + 4)
  assert abs(p5 - 0.6275) < 1e-4
  frequency = (drawn == 5).mean(axis=(1, 2))
  np.testing.assert_array_less(np.abs(frequency - p5), 5 * np.sqrt(p5 * (1 - p5) / (num_keys * B)))

  # Weights (N P)^-beta / max over the batch; N cancels, so by hand w_i = p_i^(-a beta) / max:
  # start 5 -> 31^(-0.24) = 0.43860, start 0 -> 0.5^(-0.24) = 1.18099, other starts -> 1.
  assert abs(31 ** -0.24 - 0.43860) < 1e-5 and abs(0.5 ** -0.24 - 1.18099) < 1e-5
  raw = np.where(drawn == 5, 0.43860, np.where(drawn == 0, 1.18099, 1.0))
  expected = raw / raw.max(axis=-1, keepdims=True)
  np.testing.assert_allclose(batch.weights, expected, rtol=1e-4)

  # The next episode to complete gets the max priority stored: 31 + 1e-6, at its starts only.
  rstate = make_writer(replay, T, first_step=2 * T)(rstate, SEEDS)
  np.testing.assert_allclose(rstate.priority[:, 2, :T - H + 1], 31.0 + 1e-6)

  # A TD spike is stored clamped at 1e4 (TD-MPC), and so is the max priority new episodes inherit.
  spike = jax.jit(jax.vmap(replay.update_priorities))(rstate, indices, jnp.full((3, 2), -3e7))
  np.testing.assert_allclose(spike.priority[:, 1, 1], 1e4 + 1e-6)


@pytest.mark.parametrize('jit', [False, True])
def test_inverse_cdf_draw_by_hand(jit):
  # Masses of 3 episodes x 3 starts; episode 1 and start (0, 1) and (2, 2) carry none.
  mass = jnp.array([[1.0, 0.0, 3.0], [0.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
  episode_cdf, step_cdf = two_level_cdfs(mass)
  np.testing.assert_array_equal(episode_cdf, [4.0, 4.0, 8.0])
  np.testing.assert_array_equal(step_cdf, [[1, 1, 4], [0, 0, 0], [2, 4, 4]])
  draw = jax.jit(inverse_cdf_draw) if jit else inverse_cdf_draw
  # u[0] * 8 = 3.92 -> episode 0; 4.0 (a boundary) -> the next episode with mass, 2; a uniform that
  # rounds up to 1 -> clamped to the last episode with mass. u[1] * row total picks the start likewise.
  u = jnp.array([[0.49, 0.49, 0.5, 0.9999, 1.0, 1.0],
                 [0.2, 0.25, 0.999, 0.2, 0.0, 1.0]])
  episode, step = draw(episode_cdf, step_cdf, u)
  np.testing.assert_array_equal(episode, [0, 0, 2, 2, 2, 2])
  np.testing.assert_array_equal(step, [0, 2, 1, 0, 0, 1])
  # An empty buffer: finite indices (the last entries), never out of range.
  episode, step = draw(*two_level_cdfs(jnp.zeros((3, 3))), u)
  np.testing.assert_array_equal(episode, [2] * 6)
  np.testing.assert_array_equal(step, [2] * 6)


def test_inverse_cdf_draw_frequencies_match_p():
  """2M draws over 10 episodes x 125 starts of random mass (episode 3 and the last 4 starts of every episode
  empty): the counts follow P by a chi-square test (measured 1126 on 1088 degrees of freedom), and no
  zero-mass entry is drawn. The bound, dof + 5 sqrt(2 dof), fails for a correct sampler with probability
  about 1e-6 (the key is fixed, so the test is deterministic)."""
  mass = np.random.default_rng(0).uniform(0.1, 3.0, (10, 125)).astype(np.float32)
  mass[3] = 0.0
  mass[:, 121:] = 0.0
  draws = 2_000_000
  u = jax.random.uniform(jax.random.PRNGKey(0), (2, draws))
  episode, step = jax.jit(inverse_cdf_draw)(*two_level_cdfs(jnp.asarray(mass)), u)
  counts = np.bincount(np.asarray(episode) * 125 + np.asarray(step), minlength=mass.size)
  expected = (mass / mass.sum()).reshape(-1) * draws
  carries = expected > 0
  assert counts[~carries].sum() == 0
  chi2 = ((counts - expected)[carries] ** 2 / expected[carries]).sum()
  dof = carries.sum() - 1
  assert chi2 < dof + 5 * np.sqrt(2 * dof), (chi2, dof)


def drawn_probability(cdf):
  """Exact probability of each entry under `inverse_cdf_draw`'s rule for one float32 cdf: all 2^23 float32
  uniforms jax.random.uniform can return (k 2^-23), scaled by the total in float32 as the draw does."""
  grid = (np.arange(2 ** 23, dtype=np.float64) * 2.0 ** -23).astype(np.float32) * cdf[-1]
  return np.diff(np.searchsorted(grid, cdf, side='left'), prepend=0) / 2 ** 23


def test_two_level_draw_keeps_every_probability_at_250k_entries():
  """Every slice start is drawn with its P(i) to 1 % (measured <= 2.2e-3) at 500 episodes x 500 starts
  (a 500k-step walker run), priorities spread as TD errors are (log-normal, sd 2). The same measure on
  one flat float32 CDF over all 250k entries (the sampler before 2026-12-18): max error 11x, 99th
  percentile 41 % (BUILD_NOTES "Replay"); checked here too, so the measure can tell the two apart."""
  E, L = 500, 500
  priority = np.exp(np.random.default_rng(0).normal(0.0, 2.0, (E, L))).astype(np.float32)
  mass = priority ** np.float32(0.6)
  exact = mass.astype(np.float64) / mass.astype(np.float64).sum()
  episode_cdf, step_cdf = map(np.asarray, jax.jit(two_level_cdfs)(jnp.asarray(mass)))
  p_episode = drawn_probability(episode_cdf)
  for e in (0, 1, E // 2, E - 1):
    drawn = p_episode[e] * drawn_probability(step_cdf[e])
    np.testing.assert_allclose(drawn, exact[e], rtol=1e-2)
  flat = drawn_probability(np.asarray(jax.jit(jnp.cumsum)(jnp.asarray(mass.reshape(-1)))))
  assert np.abs(flat / exact.reshape(-1) - 1).max() > 0.5


def test_vmap_equals_separate_replays_and_no_retrace():
  replay = make_replay(CONFIG, PIXELS, A)
  writer = make_writer(replay, 2 * T + 1,
                       transform=lambda w: jax.jit(jax.vmap(chex.assert_max_traces(w, n=1))))
  single_writer = make_writer(replay, 2 * T + 1, transform=jax.jit)
  sample = jax.jit(jax.vmap(chex.assert_max_traces(replay.sample, n=1)))
  single_sample = jax.jit(replay.sample)
  rstate = writer(init_all(replay), SEEDS)
  keys = jax.random.split(jax.random.key(7), 3)
  batch = sample(rstate, keys)
  for seed in range(3):
    single_state = single_writer(replay.init(), SEEDS[seed])
    chex.assert_trees_all_equal(single_state, jax.tree.map(lambda x: x[seed], rstate))
    chex.assert_trees_all_equal(single_sample(single_state, keys[seed]),
                                jax.tree.map(lambda x: x[seed], batch))
  # The seeds' streams differ: their frames carry their seed number.
  np.testing.assert_array_equal(batch.obs[:, 0, 0, 1, 0, 0], [0, 1, 2])
  # Second calls with new values: assert_max_traces raises if either retraces.
  sample(rstate, jax.random.split(jax.random.key(8), 3))
  writer(rstate, SEEDS)
