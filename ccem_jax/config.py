"""The single source of every hyper-parameter: one frozen dataclass plus the per-task table.

Values follow the paper (§V.B, Table 1) and, where it is silent, the TD-MPC defaults listed in
shared/reference/REFERENCE.md. Where the paper and the authors' code differ, the default is the paper
and the code's choice is an option (BUILD_NOTES.md lists each). Derived values are properties, never
stored; `validate()` (called on construction) rejects bad values with a message naming the field and
the allowed values.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  """Per-task settings of Table 1 plus the dm_control names of the task."""
  domain: str  # dm_control domain name.
  task: str  # dm_control task name.
  intrinsic_weight: float  # C of Eq. 3.
  action_repeat: int  # Environment steps per agent step (from CURL).


TASKS: dict[str, TaskSpec] = {
    'finger-spin': TaskSpec('finger', 'spin', 0.4, 2),
    'cartpole-swingup': TaskSpec('cartpole', 'swingup', 0.2, 8),
    'reacher-easy': TaskSpec('reacher', 'easy', 0.3, 4),
    'cheetah-run': TaskSpec('cheetah', 'run', 0.2, 4),
    'walker-walk': TaskSpec('walker', 'walk', 0.2, 2),
    'ball_in_cup-catch': TaskSpec('ball_in_cup', 'catch', 0.3, 4),
}

PLANNERS = ('ccem', 'tdmpc', 'values', 'rewards')
OBS_TYPES = ('pixels', 'state')
BACKENDS = ('mjx', 'dmc')
PHYSICS = ('mjx', 'host')
INTRINSIC_NORMS = ('squared', 'l2')
DECAY_CLOCKS = ('env_step', 'update_step')
INVERSE_REDUCTIONS = ('sum', 'mean')
CONSISTENCY_REDUCTIONS = ('mean', 'sum')
ENCODER_DTYPES = ('float32', 'bfloat16')
ENCODER_STEMS = ('direct', 'space_to_depth')
SEED_UPDATES = ('auto', 'map', 'encoder_map', 'vmap')
ENCODER_ADAMS = ('per_loss', 'shared')
OPTIMIZER_LAYOUTS = ('tree', 'flat')

# Named ablations of the paper (§V.E) as (planner, contrastive) pairs. The TD-MPC baseline also moves its
# target encoder every 2 updates with the target Q, as TD-MPC's code does (CCEM's code: every update).
VARIANTS: dict[str, dict[str, object]] = {
    'ccem': dict(planner='ccem', contrastive=True),
    'non_contrastive': dict(planner='ccem', contrastive=False),
    'non_ccem': dict(planner='tdmpc', contrastive=True),
    'tdmpc': dict(planner='tdmpc', contrastive=False, target_encoder_every=2),
}

# Named settings of experiments/train.py's `--preset` (explicit flags and `--set` win over them).
PRESETS: dict[str, dict[str, object]] = {
    # Tiny networks, short episodes, a few hundred steps: the whole pipeline on a CPU, mostly compilation.
    'smoke': dict(episode_length=200, env_steps=800, eval_every=400, eval_episodes=2, seed_steps=25,
                  horizon=3, horizon_schedule_steps=50, std_schedule_steps=50, num_samples=32,
                  num_elites=8, iterations=2, batch_size=16, mlp_dim=64, enc_dim=64, latent_dim=16,
                  num_channels=8, action_repeat=8),
    # Learning on a CPU: from states, narrower MLPs (128), 500 seed steps and shorter schedules; on
    # cartpole-swingup well above a random policy at 10k env steps (tests/test_learning.py).
    'cpu_state': dict(obs='state', env_steps=20_000, eval_every=5000, eval_episodes=5, seed_steps=500,
                      horizon=5, horizon_schedule_steps=1000, std_schedule_steps=2000, num_samples=256,
                      num_elites=32, iterations=4, batch_size=128, mlp_dim=128, latent_dim=32,
                      enc_dim=128),
}


def _require(ok: bool, field: str, value, allowed: str) -> None:
  if not ok:
    raise ValueError(f'invalid {field}={value!r}: allowed {allowed}')


@dataclasses.dataclass(frozen=True)
class Config:
  """Every setting of a run. Construct with keywords; `Config.from_variant` names the ablations."""
  # --- Task and environment ---
  task: str = 'cartpole-swingup'  # One of TASKS.
  obs: str = 'pixels'  # 'pixels' (3 stacked 84x84 RGB frames) or 'state'.
  backend: str = 'mjx'  # 'mjx' (batched, on device) or 'dmc' (dm_control on host).
  # MJX backend's physics: 'mjx' (MJX on the device) or 'host' (MuJoCo's C step called back from the
  # compiled loop, bit for bit MuJoCo's; rendering stays on the device; for small batches, envs/host.py).
  physics: str = 'mjx'
  episode_length: int = 1000  # Environment steps per episode.
  img_size: int = 84  # Height and width of rendered frames.
  frame_stack: int = 3  # Frames stacked into one pixel observation.
  action_repeat: Optional[int] = None  # None: Table 1's value for the task.
  intrinsic_weight: Optional[float] = None  # C of Eq. 3; None: Table 1's value for the task.

  # --- Variant switches ---
  planner: str = 'ccem'  # Score: 'ccem' Eq. 10 with intrinsic Q; 'tdmpc'; 'values'; 'rewards'.
  intrinsic: Optional[bool] = None  # Train Q on r_e + r_i (Eq. 4); None: True only for 'ccem'.
  contrastive: bool = True  # Add the temporal InfoNCE loss (Eq. 11).

  # --- Paper vs authors' code options (defaults follow the paper, except consistency_reduction) ---
  intrinsic_norm: str = 'squared'  # Eq. 3 uses ||.||^2; the authors' code uses ||.||_2.
  intrinsic_decay_clock: str = 'env_step'  # E_t of Eq. 3; the code decays with the update step.
  inverse_reduction: str = 'sum'  # Eq. 2 sums squares over action dims; the code takes the mean.
  consistency_reduction: str = 'mean'  # Eq. 7 over latent dims; 'mean' as TD-MPC (c3 tuned so).

  # --- Networks (TD-MPC) ---
  latent_dim: int = 50  # Size of z.
  mlp_dim: int = 512  # Hidden width of dynamics, reward, Q, policy, inverse and action encoder.
  enc_dim: int = 256  # Hidden width of the state encoder.
  num_channels: int = 32  # Channels of every conv layer of the pixel encoder.
  encoder_dtype: str = 'float32'  # Conv arithmetic: 'float32' or 'bfloat16' (params stay float32).
  encoder_stem: str = 'direct'  # First conv as a stride-2 conv, or 'space_to_depth' (same outputs; speed).
  action_feature_dim: int = 16  # Output of the action encoder g_psi (LayerNorm).

  # --- Planner (TD-MPC CEM) ---
  horizon: int = 5  # Final planning horizon H.
  horizon_schedule_steps: int = 25_000  # Agent steps over which H grows linearly from 1.
  num_samples: int = 512  # Gaussian action sequences per CEM iteration.
  mixture_coef: float = 0.05  # Fraction of policy trajectories (25 of 512).
  num_elites: int = 64  # Elites kept per iteration.
  iterations: int = 6  # CEM iterations per plan step.
  temperature: float = 0.5  # Elite weights softmax(temperature * (v - max v)).
  momentum: float = 0.1  # mean = momentum * old + (1 - momentum) * new.
  max_std: float = 2.0  # CEM std at the start of every plan step; upper clamp.
  min_std_start: float = 0.5  # Lower std clamp at step 0 ...
  min_std_end: float = 0.05  # ... decaying linearly to this ...
  std_schedule_steps: int = 25_000  # ... over these agent steps.
  policy_noise_std: float = 0.05  # Noise added to policy trajectories in the planner.
  policy_noise_clip: float = 0.3  # Clip of that noise.
  seed_steps: int = 5000  # Agent steps of uniform random actions before planning.

  # --- Losses (paper §V.B) ---
  discount: float = 0.99  # gamma.
  rho: float = 0.5  # lambda of Eq. 8, temporal weight.
  value_coef: float = 0.1  # c1.
  reward_coef: float = 0.5  # c2.
  consistency_coef: float = 2.0  # c3.
  contrastive_coef: float = 2.0  # Weight of Eq. 11.
  inverse_coef: float = 1.0  # Weight of Eq. 9.
  intrinsic_decay: float = 1e-5  # alpha of Eq. 3.
  max_extrinsic_init: float = 1.0  # Initial running max of r_e (authors' code).
  max_intrinsic_init: float = 1e-6  # Initial running max of r_i (authors' code).

  # --- Optimisation ---
  lr: float = 3e-4  # eta_m, TOLD model and encoder.
  inverse_lr: float = 3e-4  # eta_i, inverse model.
  contrastive_lr: float = 1e-5  # eta_c, action encoder and W.
  grad_clip_norm: float = 10.0  # Global gradient-norm clip.
  # How Eqs. 8, 9 and 11 move the encoder they share: 'per_loss' one Adam (and clip) per loss, at its own
  # rate, as the authors' three optimisers; 'shared' one Adam at lr on the summed gradient, Eq. 9's and
  # Eq. 11's parts scaled by their lr ratios (cheaper: o_0 is encoded once instead of three times).
  encoder_adam: str = 'per_loss'
  # Each Adam group's state and step: 'tree' one array per parameter, 'flat' the group's parameters as one
  # vector (`optax.flatten`: the same arithmetic in a few large kernels instead of many small ones; speed).
  optimizer_layout: str = 'tree'
  batch_size: int = 256  # Sampled slices per update.
  tau: float = 0.01  # zeta, EMA coefficient of the targets.
  target_q_every: int = 2  # Update steps between target-Q EMA updates.
  target_encoder_every: int = 1  # Update steps between target-encoder EMA updates.
  shift_pad: int = 4  # +-pixels of random-shift augmentation.

  # --- Replay (prioritised) ---
  buffer_capacity: int = 1_000_000  # Max stored agent steps (one frame each); TD-MPC's max_buffer_size.
  per_alpha: float = 0.6  # Priority exponent.
  per_beta: float = 0.4  # Importance-weight exponent.

  # --- Run ---
  seed: int = 0  # First seed; seed i of an N-seed run is seed + i.
  num_seeds: int = 1  # Seeds vmapped in one process.
  # Updates of the seeds: 'map' one after another, 'vmap' batched together (one grouped conv),
  # 'encoder_map' only the encoder one seed after another and the rest batched; 'auto' map on GPU, vmap
  # elsewhere (measured fastest on each: BUILD_NOTES.md). Results are the same either way.
  seed_update: str = 'auto'
  env_steps: int = 100_000  # Environment steps of training.
  eval_every: int = 10_000  # Environment steps between evaluations.
  eval_episodes: int = 10  # Episodes per evaluation.

  def __post_init__(self):
    self.validate()

  # ---------------------------------------------------------------- derived values
  @property
  def spec(self) -> TaskSpec:
    return TASKS[self.task]

  @property
  def repeat(self) -> int:
    """Action repeat in force (Table 1 unless overridden)."""
    return self.spec.action_repeat if self.action_repeat is None else self.action_repeat

  @property
  def c_intrinsic(self) -> float:
    """C of Eq. 3 in force (Table 1 unless overridden)."""
    return self.spec.intrinsic_weight if self.intrinsic_weight is None else self.intrinsic_weight

  @property
  def use_intrinsic(self) -> bool:
    """Whether Q is trained on r_e + r_i (Eq. 4)."""
    return self.planner == 'ccem' if self.intrinsic is None else self.intrinsic

  @property
  def num_pi_trajs(self) -> int:
    """Policy trajectories mixed into the CEM samples."""
    return int(self.mixture_coef * self.num_samples)

  @property
  def agent_steps_per_episode(self) -> int:
    return self.episode_length // self.repeat

  @property
  def total_agent_steps(self) -> int:
    return self.env_steps // self.repeat

  @property
  def obs_channels(self) -> int:
    return 3 * self.frame_stack

  # ---------------------------------------------------------------- constructors
  @classmethod
  def from_variant(cls, variant: str, **overrides) -> 'Config':
    """A config for one of the paper's named ablations (VARIANTS)."""
    _require(variant in VARIANTS, 'variant', variant, ', '.join(VARIANTS))
    return cls(**{**VARIANTS[variant], **overrides})

  # ---------------------------------------------------------------- validation
  def validate(self) -> None:
    """Raises ValueError naming the first bad field and its allowed values."""
    _require(self.task in TASKS, 'task', self.task, ', '.join(TASKS))
    _require(self.obs in OBS_TYPES, 'obs', self.obs, ', '.join(OBS_TYPES))
    _require(self.backend in BACKENDS, 'backend', self.backend, ', '.join(BACKENDS))
    _require(self.physics in PHYSICS, 'physics', self.physics, ', '.join(PHYSICS))
    _require(self.planner in PLANNERS, 'planner', self.planner, ', '.join(PLANNERS))
    _require(self.intrinsic_norm in INTRINSIC_NORMS, 'intrinsic_norm', self.intrinsic_norm,
             ', '.join(INTRINSIC_NORMS))
    _require(self.intrinsic_decay_clock in DECAY_CLOCKS, 'intrinsic_decay_clock',
             self.intrinsic_decay_clock, ', '.join(DECAY_CLOCKS))
    _require(self.inverse_reduction in INVERSE_REDUCTIONS, 'inverse_reduction',
             self.inverse_reduction, ', '.join(INVERSE_REDUCTIONS))
    _require(self.seed_update in SEED_UPDATES, 'seed_update', self.seed_update, ', '.join(SEED_UPDATES))
    _require(self.encoder_dtype in ENCODER_DTYPES, 'encoder_dtype', self.encoder_dtype,
             ', '.join(ENCODER_DTYPES))
    _require(self.encoder_stem in ENCODER_STEMS, 'encoder_stem', self.encoder_stem, ', '.join(ENCODER_STEMS))
    _require(self.encoder_adam in ENCODER_ADAMS, 'encoder_adam', self.encoder_adam,
             ', '.join(ENCODER_ADAMS))
    _require(self.optimizer_layout in OPTIMIZER_LAYOUTS, 'optimizer_layout', self.optimizer_layout,
             ', '.join(OPTIMIZER_LAYOUTS))
    _require(self.consistency_reduction in CONSISTENCY_REDUCTIONS, 'consistency_reduction',
             self.consistency_reduction, ', '.join(CONSISTENCY_REDUCTIONS))
    if self.intrinsic is not None:
      # 'ccem' and 'values' share the score of Eq. 10 and differ only in the intrinsic reward.
      _require(not (self.planner == 'ccem' and not self.intrinsic), 'intrinsic', self.intrinsic,
               "True with planner='ccem' (use planner='values' for sum of Q without it)")
      _require(not (self.planner == 'values' and self.intrinsic), 'intrinsic', self.intrinsic,
               "False with planner='values' (use planner='ccem' for sum of Q with it)")
    positive_ints = ('episode_length', 'img_size', 'frame_stack', 'latent_dim', 'mlp_dim', 'enc_dim',
                     'num_channels', 'action_feature_dim', 'horizon', 'num_samples', 'num_elites',
                     'iterations', 'batch_size', 'buffer_capacity', 'num_seeds', 'eval_every',
                     'eval_episodes', 'target_q_every', 'target_encoder_every')
    for name in positive_ints:
      value = getattr(self, name)
      _require(isinstance(value, int) and value >= 1, name, value, 'an integer >= 1')
    for name in ('horizon_schedule_steps', 'std_schedule_steps', 'seed_steps', 'shift_pad',
                 'env_steps', 'seed'):
      value = getattr(self, name)
      _require(isinstance(value, int) and value >= 0, name, value, 'an integer >= 0')
    if self.action_repeat is not None:
      _require(isinstance(self.action_repeat, int) and self.action_repeat >= 1, 'action_repeat',
               self.action_repeat, 'None or an integer >= 1')
    _require(self.episode_length % self.repeat == 0, 'episode_length', self.episode_length,
             f'a multiple of the action repeat {self.repeat}')
    _require(self.seed_steps >= self.agent_steps_per_episode, 'seed_steps', self.seed_steps,
             f'>= one episode ({self.agent_steps_per_episode} agent steps): updates sample complete '
             'episodes only')
    # TD-MPC switches from random to planned actions, and runs its pre-training batch, only at an episode
    # start (its `step == seed_steps`); elsewhere ours would plan with untrained networks mid-episode.
    _require(self.seed_steps % self.agent_steps_per_episode == 0, 'seed_steps', self.seed_steps,
             f'a multiple of one episode ({self.agent_steps_per_episode} agent steps): the seed phase '
             'ends at an episode start')
    _require(self.horizon <= self.agent_steps_per_episode, 'horizon', self.horizon,
             f'<= agent steps per episode ({self.agent_steps_per_episode}): slices never cross an episode')
    _require(self.buffer_capacity >= 2 * self.agent_steps_per_episode, 'buffer_capacity',
             self.buffer_capacity, f'>= two episodes ({2 * self.agent_steps_per_episode} agent steps): the '
             'episode being written is never sampled')
    _require(self.frame_stack == 3, 'frame_stack', self.frame_stack,
             '3 (the environments stack 3 frames, ccem_jax/envs/base.py FRAME_STACK)')
    _require(self.eval_every % self.episode_length == 0, 'eval_every', self.eval_every,
             f'a multiple of episode_length ({self.episode_length})')
    _require(self.env_steps % self.eval_every == 0, 'env_steps', self.env_steps,
             f'a multiple of eval_every ({self.eval_every})')
    _require(self.num_elites <= self.num_samples + self.num_pi_trajs, 'num_elites',
             self.num_elites, f'<= num_samples + policy trajectories '
             f'({self.num_samples + self.num_pi_trajs})')
    for name in ('lr', 'inverse_lr', 'contrastive_lr', 'grad_clip_norm', 'temperature', 'max_std',
                 'min_std_start', 'min_std_end'):
      value = getattr(self, name)
      _require(math.isfinite(value) and value > 0, name, value, 'a finite number > 0')
    for name in ('value_coef', 'reward_coef', 'consistency_coef', 'contrastive_coef',
                 'inverse_coef', 'intrinsic_decay', 'policy_noise_std', 'policy_noise_clip',
                 'max_extrinsic_init', 'max_intrinsic_init', 'per_beta', 'per_alpha'):
      value = getattr(self, name)
      _require(math.isfinite(value) and value >= 0, name, value, 'a finite number >= 0')
    if self.intrinsic_weight is not None:
      _require(math.isfinite(self.intrinsic_weight) and self.intrinsic_weight >= 0,
               'intrinsic_weight', self.intrinsic_weight, 'None or a finite number >= 0')
    for name in ('discount', 'rho', 'tau', 'momentum', 'mixture_coef'):
      value = getattr(self, name)
      _require(0 <= value <= 1, name, value, 'a number in [0, 1]')
    _require(self.min_std_end <= self.min_std_start <= self.max_std, 'min_std_start',
             self.min_std_start, f'min_std_end ({self.min_std_end}) <= min_std_start <= max_std '
             f'({self.max_std})')


def parse_override(text: str) -> tuple[str, object]:
  """'name=value' -> (name, value typed as the Config field), for command-line overrides."""
  fields = {f.name: f for f in dataclasses.fields(Config)}
  name, sep, value = text.partition('=')
  if not sep or name not in fields:
    raise ValueError(f'invalid override {text!r}: allowed name=value with name a Config field')
  kind = str(fields[name].type)
  if value == 'None' and 'Optional' in kind:
    return name, None
  if 'bool' in kind:
    if value not in ('True', 'False', 'true', 'false', '1', '0'):
      raise ValueError(f'invalid {name}={value!r}: allowed True or False')
    return name, value in ('True', 'true', '1')
  for cast in (int, float):
    if cast.__name__ in kind:
      try:
        return name, cast(value)
      except ValueError:
        raise ValueError(f'invalid {name}={value!r}: allowed a {cast.__name__}') from None
  return name, value
