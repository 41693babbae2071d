"""experiments/probes/bonus_scale.py: Eq. 3's bonus scale solved from a logged metrics row, on hand cases."""
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'experiments', 'probes'))
import bonus_scale  # pylint: disable=wrong-import-position


def test_bonus_scale_without_decay():
  # cartpole-swingup: C 0.2, repeat 8. At env step 0 both decays are 1: q = 0.02 / (0.2 * 1.0) = 0.1; the authors'
  # bonus 0.02 / sqrt(0.1); the extrinsic reward of an agent step 500 * 8 / 1000 = 4.
  row = {'env_step': 0, 'intrinsic_reward_mean': 0.02, 'max_extrinsic': 1.0, 'train_return': 500.0}
  q, ours, authors = bonus_scale.bonus_scale(row, 'cartpole-swingup')
  assert q == pytest.approx(0.1)
  assert ours == pytest.approx(0.02 / 4)
  assert authors == pytest.approx(0.02 / math.sqrt(0.1) / 4)


def test_bonus_scale_at_100k_uses_each_clock():
  # cheetah-run: C 0.2, repeat 4. At 100k env steps ours decays by e^-1, the authors' by e^-0.25 (25k agent steps).
  row = {'env_step': 100_000, 'intrinsic_reward_mean': 0.2 * math.exp(-1) * 2.0 * 0.04, 'max_extrinsic': 2.0,
         'train_return': 250.0}
  q, ours, authors = bonus_scale.bonus_scale(row, 'cheetah-run')
  assert q == pytest.approx(0.04)
  authors_bonus = 0.2 * math.exp(-0.25) * 2.0 * math.sqrt(0.04)
  assert authors == pytest.approx(authors_bonus / 1.0)
  assert ours == pytest.approx(row['intrinsic_reward_mean'] / 1.0)
