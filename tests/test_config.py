"""Config validation, the per-task table, derived values and the ablation mapping."""
import dataclasses
import os

import pytest

from ccem_jax.config import TASKS, VARIANTS, Config


@pytest.mark.parametrize('overrides, field, allowed', [
    (dict(task='humanoid-run'), 'task', 'finger-spin, cartpole-swingup'),
    (dict(planner='mppi'), 'planner', 'ccem, tdmpc, values, rewards'),
    (dict(obs='depth'), 'obs', 'pixels, state'),
    (dict(horizon=0), 'horizon', 'an integer >= 1'),
    (dict(num_elites=600), 'num_elites', '<= num_samples + policy trajectories (537)'),
    (dict(lr=-3e-4), 'lr', 'a finite number > 0'),
    (dict(contrastive_lr=-1e-5), 'contrastive_lr', 'a finite number > 0'),
    (dict(inverse_lr=float('nan')), 'inverse_lr', 'a finite number > 0'),
    (dict(intrinsic_norm='l1'), 'intrinsic_norm', 'squared, l2'),
    (dict(intrinsic_decay_clock='wall'), 'intrinsic_decay_clock', 'env_step, update_step'),
    (dict(inverse_reduction='max'), 'inverse_reduction', 'sum, mean'),
    (dict(consistency_reduction='max'), 'consistency_reduction', 'mean, sum'),
    (dict(encoder_dtype='float16'), 'encoder_dtype', 'float32, bfloat16'),
    (dict(encoder_adam='joint'), 'encoder_adam', 'per_loss, shared'),
    (dict(encoder_stem='im2col'), 'encoder_stem', 'direct, space_to_depth'),
    (dict(optimizer_layout='vector'), 'optimizer_layout', 'tree, flat'),
    (dict(rho=1.5), 'rho', 'a number in [0, 1]'),
    (dict(episode_length=999), 'episode_length', 'a multiple of the action repeat 8'),
    (dict(seed_steps=0), 'seed_steps', '>= one episode (125 agent steps)'),
    (dict(seed_steps=200), 'seed_steps', 'a multiple of one episode (125 agent steps)'),
    # Caught here, before any work (they used to fail inside make_train, after the workdir was made):
    (dict(horizon=200), 'horizon', '<= agent steps per episode (125)'),
    (dict(buffer_capacity=249), 'buffer_capacity', '>= two episodes (250 agent steps)'),
    (dict(frame_stack=4), 'frame_stack', '3 (the environments stack 3 frames'),
])
def test_bad_values_name_field_and_allowed(overrides, field, allowed):
  with pytest.raises(ValueError) as err:
    Config(**overrides)
  message = str(err.value)
  assert f'invalid {field}=' in message
  assert allowed in message


def test_unknown_variant_names_the_allowed_ones():
  with pytest.raises(ValueError, match="invalid variant='ccem2': allowed ccem, non_contrastive, "
                                       'non_ccem, tdmpc'):
    Config.from_variant('ccem2')


@pytest.mark.parametrize('variant, planner, contrastive, use_intrinsic, target_encoder_every', [
    ('ccem', 'ccem', True, True, 1),
    ('non_contrastive', 'ccem', False, True, 1),
    ('non_ccem', 'tdmpc', True, False, 1),
    ('tdmpc', 'tdmpc', False, False, 2),  # TD-MPC's code: the whole target every 2 updates.
])
def test_ablation_mapping(variant, planner, contrastive, use_intrinsic, target_encoder_every):
  config = Config.from_variant(variant)
  assert (config.planner, config.contrastive, config.use_intrinsic,
          config.target_encoder_every) == (planner, contrastive, use_intrinsic, target_encoder_every)
  assert set(VARIANTS) == {'ccem', 'non_contrastive', 'non_ccem', 'tdmpc'}


def test_from_variant_keeps_overrides():
  config = Config.from_variant('tdmpc', task='walker-walk', horizon=3)
  assert (config.task, config.horizon, config.planner, config.contrastive) == ('walker-walk', 3,
                                                                               'tdmpc', False)


def test_intrinsic_must_agree_with_planner():
  with pytest.raises(ValueError, match='invalid intrinsic=False'):
    Config(planner='ccem', intrinsic=False)
  assert not Config(planner='values').use_intrinsic
  assert Config(planner='rewards', intrinsic=True).use_intrinsic


def test_table1_and_derived_values():
  expected = {'finger-spin': (0.4, 2), 'cartpole-swingup': (0.2, 8), 'reacher-easy': (0.3, 4),
              'cheetah-run': (0.2, 4), 'walker-walk': (0.2, 2), 'ball_in_cup-catch': (0.3, 4)}
  assert {name: (s.intrinsic_weight, s.action_repeat) for name, s in TASKS.items()} == expected
  config = Config(task='cartpole-swingup')
  assert (config.c_intrinsic, config.repeat) == (0.2, 8)
  assert config.agent_steps_per_episode == 125
  assert config.total_agent_steps == 100_000 // 8
  assert config.num_pi_trajs == 25
  assert config.obs_channels == 9
  override = Config(task='cartpole-swingup', intrinsic_weight=0.5, action_repeat=4)
  assert (override.c_intrinsic, override.repeat) == (0.5, 4)


def test_paper_defaults():
  config = Config()
  assert (config.lr, config.inverse_lr, config.contrastive_lr) == (3e-4, 3e-4, 1e-5)
  assert (config.value_coef, config.reward_coef, config.consistency_coef) == (0.1, 0.5, 2.0)
  assert (config.rho, config.tau, config.contrastive_coef) == (0.5, 0.01, 2.0)
  assert (config.target_q_every, config.target_encoder_every) == (2, 1)
  assert (config.batch_size, config.intrinsic_decay, config.shift_pad) == (256, 1e-5, 4)


def test_config_is_frozen():
  with pytest.raises(dataclasses.FrozenInstanceError):
    Config().lr = 1.0  # type: ignore[misc]


def test_import_turns_off_xla_cpu_concurrency_scheduler_unless_user_set_it():
  import subprocess
  import sys
  code = 'import os, ccem_jax; print(os.environ["XLA_FLAGS"])'
  env = {k: v for k, v in os.environ.items() if k != 'XLA_FLAGS'}
  out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True)
  assert out.stdout.split() == ['--xla_cpu_enable_concurrency_optimized_scheduler=false']
  env['XLA_FLAGS'] = '--xla_force_host_platform_device_count=2 --xla_cpu_enable_concurrency_optimized_scheduler=true'
  out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True)
  assert out.stdout.strip() == env['XLA_FLAGS']
