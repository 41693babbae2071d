"""The six DeepMind Control tasks of the paper, ported to MJX.

Physics comes from dm_control's own XML (read from the installed package, never copied here); the
changes MJX needs are made in code in each `build_model`. Rewards, observations and initial-state
distributions are ported from dm_control/suite/<domain>.py (line-by-line, names kept).

Rejection sampling (finger: no contact at start; ball_in_cup: the ball penetrates nothing) uses a
`lax.while_loop` that redraws until accepted, the exact distribution of dm_control's resampling loop,
capped like dm_control's finger at 1000 attempts (where dm_control raises; here the last draw is
kept: acceptance is > 50% per draw for both tasks, so the cap is never reached in practice).
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np

from ccem_jax.envs import base
from ccem_jax.envs.rewards import tolerance

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_MAX_ATTEMPTS = 1000  # dm_control's finger `_set_random_joint_angles(max_attempts=1000)`.


def _load(domain: str) -> mujoco.MjModel:
  """dm_control's model for `domain`, from the installed suite."""
  import importlib  # pylint: disable=import-outside-toplevel
  module = importlib.import_module(f'dm_control.suite.{domain}')
  xml, assets = module.get_model_and_assets()
  return mujoco.MjModel.from_xml_string(xml, assets)


def _randomize_joints(key: chex.PRNGKey, mj_model: mujoco.MjModel, qpos: jax.Array) -> jax.Array:
  """dm_control's `randomize_limited_and_rotational_joints` for hinge and slide joints.

  Limited hinges and slides: uniform in their range; unlimited hinges: uniform in [-pi, pi];
  unlimited slides untouched.
  """
  keys = jax.random.split(key, mj_model.njnt)
  for j in range(mj_model.njnt):
    jtype = int(mj_model.jnt_type[j])
    if jtype not in (_HINGE, _SLIDE):
      raise ValueError(f'invalid joint type {jtype} in {mj_model.joint(j).name}: allowed hinge, slide')
    adr = mj_model.jnt_qposadr[j]
    if mj_model.jnt_limited[j]:
      low, high = mj_model.jnt_range[j]
    elif jtype == _HINGE:
      low, high = -np.pi, np.pi
    else:
      continue
    qpos = qpos.at[adr].set(jax.random.uniform(keys[j], (), minval=low, maxval=high))
  return qpos


def _resample_until_free(key: chex.PRNGKey, m: mjx.Model, d: mjx.Data, sample_qpos) -> jax.Array:
  """Redraws `sample_qpos(key, qpos) -> qpos` until the pose has no contact (dm_control's ncon == 0)."""

  def cond(carry):
    attempt, _, _, bad = carry
    return bad & (attempt < _MAX_ATTEMPTS)

  def body(carry):
    attempt, key, _, _ = carry
    key, key_draw = jax.random.split(key)
    qpos = sample_qpos(key_draw, d.qpos)
    return attempt + 1, key, qpos, base.penetrating(m, d.replace(qpos=qpos))

  _, _, qpos, _ = jax.lax.while_loop(cond, body, (0, key, d.qpos, jnp.bool_(True)))
  return qpos


def _sensor(mj_model: mujoco.MjModel, name: str) -> slice:
  sensor = mj_model.sensor(name)
  return slice(int(sensor.adr[0]), int(sensor.adr[0] + sensor.dim[0]))


class CartpoleSwingup(base.MjxTask):
  """cartpole.Balance(swing_up=True, sparse=False)."""
  domain, task, n_sub_steps = 'cartpole', 'swingup', 1

  def build_model(self):
    model = _load('cartpole')
    # MJX does not support the energy flag; energy does not enter the dynamics.
    model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    return model

  def initialize(self, key, m, d):
    key_slider, key_hinge, key_vel = jax.random.split(key, 3)
    qpos = d.qpos.at[0].set(0.01 * jax.random.normal(key_slider))
    qpos = qpos.at[1].set(jnp.pi + 0.01 * jax.random.normal(key_hinge))
    qvel = 0.01 * jax.random.normal(key_vel, (self.mj_model.nv,))
    return d.replace(qpos=qpos, qvel=qvel)

  def reward(self, m, d):
    upright = (d.xmat[2:, 2, 2] + 1) / 2
    centered = (1 + tolerance(d.qpos[0], margin=2)) / 2
    small_control = tolerance(d.ctrl, margin=1, value_at_margin=0, sigmoid='quadratic')[0]
    small_control = (4 + small_control) / 5
    small_velocity = (1 + tolerance(d.qvel[1:], margin=5).min()) / 2
    return upright.mean() * small_control * small_velocity * centered

  def observation(self, m, d):
    bounded_position = jnp.concatenate(
        [d.qpos[:1], jnp.stack([d.xmat[2:, 2, 2], d.xmat[2:, 0, 2]], axis=-1).ravel()])
    return jnp.concatenate([bounded_position, d.qvel])


class FingerSpin(base.MjxTask):
  """finger.Spin."""
  domain, task, n_sub_steps = 'finger', 'spin', 2
  _SPIN_VELOCITY = 15.0

  def build_model(self):
    model = _load('finger')
    # Constant settings dm_control's Spin.initialize_episode writes into the model at every reset.
    model.site('target').rgba[3] = 0
    model.site('tip').rgba[3] = 0
    model.dof_damping[model.joint('hinge').dofadr[0]] = 0.03
    self._s = {name: _sensor(model, name) for name in (
        'proximal', 'distal', 'proximal_velocity', 'distal_velocity', 'hinge_velocity', 'tip',
        'spinner', 'touchtop', 'touchbottom')}
    return model

  def initialize(self, key, m, d):
    sample = lambda k, qpos: _randomize_joints(k, self.mj_model, qpos)
    return d.replace(qpos=_resample_until_free(key, m, d, sample))

  def reward(self, m, d):
    hinge_velocity = d.sensordata[self._s['hinge_velocity']][0]
    return (hinge_velocity <= -self._SPIN_VELOCITY).astype(jnp.float32)

  def observation(self, m, d):
    s = lambda name: d.sensordata[self._s[name]]
    tip_position = s('tip')[jnp.array([0, 2])] - s('spinner')[jnp.array([0, 2])]
    position = jnp.concatenate([s('proximal'), s('distal'), tip_position])
    velocity = jnp.concatenate([s('proximal_velocity'), s('distal_velocity'), s('hinge_velocity')])
    touch = jnp.log1p(jnp.concatenate([s('touchtop'), s('touchbottom')]))
    return jnp.concatenate([position, velocity, touch])


class ReacherEasy(base.MjxTask):
  """reacher.Reacher(target_size=.05).

  The target is a world geom whose model position dm_control rewrites at every reset. Here it is
  moved onto a mocap body (same geom, same world pose) so that its position lives in mjx.Data
  (`mocap_pos`) and each env of a vmapped batch has its own; contacts are disabled in reacher.xml,
  so this changes no dynamics.
  """
  domain, task, n_sub_steps = 'reacher', 'easy', 1
  _TARGET_SIZE = .05

  def build_model(self):
    import importlib  # pylint: disable=import-outside-toplevel
    xml, assets = importlib.import_module('dm_control.suite.reacher').get_model_and_assets()
    spec = mujoco.MjSpec.from_string(xml, include=assets)
    old = spec.geom('target')
    fields = dict(type=old.type, size=np.array(old.size), material=old.material,
                  contype=old.contype, conaffinity=old.conaffinity, rgba=np.array(old.rgba),
                  group=old.group)
    pos = np.array(old.pos)
    spec.delete(old)
    # mocap_pos then equals dm_control's geom_pos['target'].
    mocap = spec.worldbody.add_body(name='target', mocap=True, pos=pos)
    mocap.add_geom(name='target', **fields)
    model = spec.compile()
    model.geom('target').size[0] = self._TARGET_SIZE
    self._target = model.geom('target').id
    self._finger = model.geom('finger').id
    return model

  def initialize(self, key, m, d):
    key_joints, key_angle, key_radius = jax.random.split(key, 3)
    qpos = _randomize_joints(key_joints, self.mj_model, d.qpos)
    angle = jax.random.uniform(key_angle, (), minval=0, maxval=2 * jnp.pi)
    radius = jax.random.uniform(key_radius, (), minval=.05, maxval=.20)
    mocap_pos = d.mocap_pos.at[0, :2].set(jnp.stack([radius * jnp.sin(angle),
                                                     radius * jnp.cos(angle)]))
    return d.replace(qpos=qpos, mocap_pos=mocap_pos)

  def _finger_to_target(self, d):
    return d.geom_xpos[self._target, :2] - d.geom_xpos[self._finger, :2]

  def reward(self, m, d):
    radii = self.mj_model.geom_size[[self._target, self._finger], 0].sum()
    return tolerance(jnp.linalg.norm(self._finger_to_target(d)), (0, float(radii)))

  def observation(self, m, d):
    return jnp.concatenate([d.qpos, self._finger_to_target(d), d.qvel])


class CheetahRun(base.MjxTask):
  """cheetah.Cheetah (run)."""
  domain, task, n_sub_steps = 'cheetah', 'run', 1
  _RUN_SPEED = 10
  _SETTLE_STEPS = 200  # dm_control: physics.step(nstep=200) before the episode.

  def build_model(self):
    model = _load('cheetah')
    self._speed = _sensor(model, 'torso_subtreelinvel')
    return model

  def initialize(self, key, m, d):
    limited = np.flatnonzero(self.mj_model.jnt_limited == 1)
    lower, upper = self.mj_model.jnt_range[limited].T
    qpos = d.qpos.at[limited].set(jax.random.uniform(key, (len(limited),), minval=lower,
                                                     maxval=upper))
    # As in dm_control the first settle step starts from data forwarded at qpos0 (legacy step).
    d = base.physics_step(m, d.replace(qpos=qpos), self._SETTLE_STEPS)
    return d.replace(time=jnp.zeros_like(d.time))

  def reward(self, m, d):
    return tolerance(d.sensordata[self._speed][0], bounds=(self._RUN_SPEED, float('inf')),
                     margin=self._RUN_SPEED, value_at_margin=0, sigmoid='linear')

  def observation(self, m, d):
    return jnp.concatenate([d.qpos[1:], d.qvel])


class WalkerWalk(base.MjxTask):
  """walker.PlanarWalker(move_speed=1)."""
  domain, task, n_sub_steps = 'walker', 'walk', 10
  _STAND_HEIGHT = 1.2
  _WALK_SPEED = 1

  def build_model(self):
    model = _load('walker')
    self._torso = model.body('torso').id
    self._speed = _sensor(model, 'torso_subtreelinvel')
    return model

  def initialize(self, key, m, d):
    return d.replace(qpos=_randomize_joints(key, self.mj_model, d.qpos))

  def reward(self, m, d):
    standing = tolerance(d.xpos[self._torso, 2], bounds=(self._STAND_HEIGHT, float('inf')),
                         margin=self._STAND_HEIGHT / 2)
    upright = (1 + d.xmat[self._torso, 2, 2]) / 2
    stand_reward = (3 * standing + upright) / 4
    move_reward = tolerance(d.sensordata[self._speed][0], bounds=(self._WALK_SPEED, float('inf')),
                            margin=self._WALK_SPEED / 2, value_at_margin=0.5, sigmoid='linear')
    return stand_reward * (5 * move_reward + 1) / 6

  def observation(self, m, d):
    orientations = jnp.stack([d.xmat[1:, 0, 0], d.xmat[1:, 0, 2]], axis=-1).ravel()
    return jnp.concatenate([orientations, d.xpos[self._torso, 2:3], d.qvel])


class BallInCupCatch(base.MjxTask):
  """ball_in_cup.BallInCup (catch)."""
  domain, task, n_sub_steps = 'ball_in_cup', 'catch', 10

  def build_model(self):
    model = _load('ball_in_cup')
    self._ball_x = model.joint('ball_x').qposadr[0]
    self._ball_z = model.joint('ball_z').qposadr[0]
    self._target = model.site('target').id
    self._ball_body = model.body('ball').id
    self._ball_geom = model.geom('ball').id
    return model

  def initialize(self, key, m, d):
    def sample(k, qpos):
      key_x, key_z = jax.random.split(k)
      qpos = qpos.at[self._ball_x].set(jax.random.uniform(key_x, (), minval=-.2, maxval=.2))
      return qpos.at[self._ball_z].set(jax.random.uniform(key_z, (), minval=.2, maxval=.5))
    return d.replace(qpos=_resample_until_free(key, m, d, sample))

  def in_target(self, d) -> jax.Array:
    """() bool: the ball is entirely inside the cup's target box (x, z)."""
    ball_to_target = jnp.abs(d.site_xpos[self._target, jnp.array([0, 2])]
                             - d.xpos[self._ball_body, jnp.array([0, 2])])
    target_size = self.mj_model.site_size[self._target, [0, 2]]
    ball_size = self.mj_model.geom_size[self._ball_geom, 0]
    return jnp.all(ball_to_target < target_size - ball_size)

  def reward(self, m, d):
    return self.in_target(d).astype(jnp.float32)

  def observation(self, m, d):
    return jnp.concatenate([d.qpos, d.qvel])


TASK_CLASSES: dict[str, type[base.MjxTask]] = {
    'finger-spin': FingerSpin,
    'cartpole-swingup': CartpoleSwingup,
    'reacher-easy': ReacherEasy,
    'cheetah-run': CheetahRun,
    'walker-walk': WalkerWalk,
    'ball_in_cup-catch': BallInCupCatch,
}
