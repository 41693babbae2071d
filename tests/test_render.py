"""Tests of ccem_jax.envs.render: primitive intersections by hand, parity with dm_control."""
import copy
import functools

import chex
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np
import pytest
from dm_control import suite

from ccem_jax.envs import render

TASKS = (('finger', 'spin'), ('cartpole', 'swingup'), ('reacher', 'easy'), ('cheetah', 'run'),
         ('walker', 'walk'), ('ball_in_cup', 'catch'))
SEG_AGREEMENT = 0.97  # Fraction of pixels whose geom id matches dm_control (the bar).
# Mean |ours - dm_control| per channel (0-255) allowed per task. Measured 2.0-4.7 (see the report /
# BUILD_NOTES.md); the rest comes from MSAA edges, tessellated silhouettes and the random skybox
# marks, which we render as their mean.
RGB_MAD_BOUND = 8.0


def _ray(origin, direction):
  o = jnp.asarray(origin, jnp.float32)
  d = jnp.asarray(direction, jnp.float32)
  return o, d / jnp.linalg.norm(d)


# ------------------------------------------------------------------ hand-checked intersections

CASES = [
    # (function, size, origin, direction, expected t); NO_HIT for a miss.
    (render.intersect_sphere, (1, 0, 0), (0, 0, -5), (0, 0, 1), 4.0),
    (render.intersect_sphere, (1, 0, 0), (0, 0, 0), (1, 0, 0), 1.0),  # From inside: far root.
    (render.intersect_sphere, (1, 0, 0), (0, 2, -5), (0, 0, 1), render._NO_HIT),
    (render.intersect_box, (1, 2, 3), (-5, 0, 0), (1, 0, 0), 4.0),
    (render.intersect_box, (1, 2, 3), (0, 0, 0), (0, 1, 0), 2.0),
    (render.intersect_box, (1, 2, 3), (-5, 2.5, 0), (1, 0, 0), render._NO_HIT),
    (render.intersect_box, (1, 1, 1), (-5, -5, 0), (1, 1, 0), 4.0 * np.sqrt(2.0)),  # Edge on.
    # Capsule radius 0.5, half-length 1: cap, side, and the cap seen from the side.
    (render.intersect_capsule, (0.5, 1, 0), (0, 0, -5), (0, 0, 1), 3.5),
    (render.intersect_capsule, (0.5, 1, 0), (-5, 0, 0.5), (1, 0, 0), 4.5),
    (render.intersect_capsule, (0.5, 1, 0), (-5, 0, 1.2), (1, 0, 0), 5.0 - np.sqrt(0.21)),
    (render.intersect_capsule, (0.5, 1, 0), (-5, 0, 1.6), (1, 0, 0), render._NO_HIT),
    # Cylinder radius 0.5, half-length 1: flat cap, side; no hemisphere above the cap.
    (render.intersect_cylinder, (0.5, 1, 0), (0, 0, -5), (0, 0, 1), 4.0),
    (render.intersect_cylinder, (0.5, 1, 0), (0.3, 0, 5), (0, 0, -1), 4.0),
    (render.intersect_cylinder, (0.5, 1, 0), (-5, 0, 0.5), (1, 0, 0), 4.5),
    (render.intersect_cylinder, (0.5, 1, 0), (-5, 0, 1.2), (1, 0, 0), render._NO_HIT),
    # Plane: finite rectangle 1 x 1, both faces; an infinite plane (size 0).
    (render.intersect_plane, (1, 1, 0.1), (0.5, 0.5, 2), (0, 0, -1), 2.0),
    (render.intersect_plane, (1, 1, 0.1), (0.5, 0.5, -2), (0, 0, 1), 2.0),
    (render.intersect_plane, (1, 1, 0.1), (1.5, 0, 2), (0, 0, -1), render._NO_HIT),
    (render.intersect_plane, (0, 0, 1), (30, -40, 3), (0, 0.6, -0.8), 3.75),
    (render.intersect_plane, (1, 1, 0.1), (0, 0, 2), (0, 0, 1), render._NO_HIT),  # Behind.
    (render.intersect_ellipsoid, (1, 2, 3), (0, -5, 0), (0, 1, 0), 3.0),
    (render.intersect_ellipsoid, (1, 2, 3), (0, 0, 5), (0, 0, -1), 2.0),
]


@pytest.mark.parametrize('fn,size,origin,direction,expected', CASES)
@pytest.mark.parametrize('jit', [False, True])
def test_intersection_by_hand(fn, size, origin, direction, expected, jit):
  o, d = _ray(origin, direction)
  f = jax.jit(fn) if jit else fn
  t = f(o, d, jnp.asarray(size, jnp.float32))
  chex.assert_shape(t, ())
  np.testing.assert_allclose(t, expected, rtol=1e-5)


def test_intersections_broadcast_over_pixels_and_objects():
  """(P, N) rays x objects, as the renderer calls them: each entry equals the single-ray value."""
  o = jnp.zeros((2, 3, 3)) + jnp.array([-5.0, 0.0, 0.0])
  d = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), (2, 3, 3))
  size = jnp.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0], [3.0, 1.0, 1.0]])[None]
  t = render.intersect_box(o, d, size)
  np.testing.assert_allclose(t, [[4.0, 3.0, 2.0]] * 2, rtol=1e-6)


@pytest.mark.parametrize('gtype,size,point,expected', [
    (render.SPHERE, (1, 0, 0), (0, 0, -1), (0, 0, -1)),
    (render.BOX, (1, 2, 3), (-1, 0.5, 0.5), (-1, 0, 0)),
    (render.BOX, (1, 2, 3), (0.2, 0.1, 3), (0, 0, 1)),
    (render.CAPSULE, (0.5, 1, 0), (0, 0.5, 0.3), (0, 1, 0)),
    (render.CAPSULE, (0.5, 1, 0), (0, 0, 1.5), (0, 0, 1)),
    (render.CYLINDER, (0.5, 1, 0), (0.2, 0, -1), (0, 0, -1)),
    (render.CYLINDER, (0.5, 1, 0), (0, -0.5, 0.9), (0, -1, 0)),
    (render.ELLIPSOID, (1, 2, 3), (0, 2, 0), (0, 1, 0)),
    (render.PLANE, (1, 1, 0), (0.3, 0.3, 0), (0, 0, 1)),
])
def test_local_normal_by_hand(gtype, size, point, expected):
  n = render.local_normal(jnp.asarray(gtype), jnp.asarray(point, jnp.float32),
                          jnp.asarray(size, jnp.float32))
  np.testing.assert_allclose(n, expected, atol=1e-6)


def test_skybox_gradient_matches_mujoco_interp():
  """MuJoCo's interp(): alpha = (1 + sqrt2 p / sqrt(1 + p^2)) / 2, p = elevation / (pi / 2)."""
  np.testing.assert_allclose(render._sky_alpha(jnp.array(0.0)), 0.5, atol=1e-7)
  np.testing.assert_allclose(render._sky_alpha(jnp.array(np.pi / 2)), 1.0, atol=1e-7)
  np.testing.assert_allclose(render._sky_alpha(jnp.array(-np.pi / 2)), 0.0, atol=1e-7)
  # p = 0.5: 0.5 (1 + sqrt2 * 0.5 / sqrt(1.25)) = 0.816228.
  np.testing.assert_allclose(render._sky_alpha(jnp.array(np.pi / 4)), 0.816228, atol=1e-6)


def test_filtered_square_wave():
  """Sharp values away from edges; the average (0) when the filter spans a whole period."""
  u = jnp.array([0.25, 0.75, 1.25])
  np.testing.assert_allclose(render._square_wave_filtered(u, jnp.zeros(3)), [1, -1, 1])
  np.testing.assert_allclose(render._square_wave_filtered(u, jnp.full(3, 0.2)), [1, -1, 1],
                             atol=1e-5)
  np.testing.assert_allclose(render._square_wave_filtered(u, jnp.ones(3)), [0, 0, 0], atol=1e-5)
  # Centred on an edge (u = 0.5) with width 0.2: half +1, half -1.
  np.testing.assert_allclose(render._square_wave_filtered(jnp.array([0.5]), jnp.array([0.2])),
                             [0.0], atol=1e-5)


# ------------------------------------------------------------------ parity with dm_control


@functools.lru_cache(maxsize=None)
def _states(domain, task):
  """3 states of one dm_control episode: (mj_model, mjx model, batched mjx data, dm_seg, dm_rgb)."""
  env = suite.load(domain, task, task_kwargs={'random': 1})
  rng = np.random.default_rng(1)
  spec = env.action_spec()
  env.reset()  # One episode: reacher moves its target (a model constant) on reset.
  physics = env.physics
  mj_model = physics.model.ptr
  datas, dm_rgb, dm_seg = [], [], []
  for _ in range(3):
    for _ in range(25):
      env.step(rng.uniform(spec.minimum, spec.maximum))
    physics.forward()
    datas.append(mjx.put_data(mj_model, physics.data.ptr))
    dm_rgb.append(physics.render(84, 84, camera_id=0))
    seg = physics.render(84, 84, camera_id=0, segmentation=True)
    dm_seg.append(np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1))
  mx = mjx.put_model(_without_energy(mj_model))
  data = jax.tree.map(lambda *x: jnp.stack(x), *datas)
  return mj_model, mx, data, np.stack(dm_seg), np.stack(dm_rgb)


@functools.lru_cache(maxsize=None)
def _task(domain, task):
  """Ours and dm_control's renders of the 3 states: (seg, dm_seg, rgb, dm_rgb)."""
  mj_model, mx, data, dm_seg, dm_rgb = _states(domain, task)
  renderer = render.make_renderer(mj_model, 84, 84, camera=0)
  seg = jax.jit(jax.vmap(renderer.segmentation, in_axes=(None, 0)))(mx, data)
  rgb = jax.jit(jax.vmap(renderer.rgb, in_axes=(None, 0)))(mx, data)
  return np.asarray(seg), dm_seg, np.asarray(rgb), dm_rgb


def _without_energy(mj_model):
  """Copy of the model with the energy flag cleared (mjx.put_model refuses it for cartpole)."""
  model = copy.deepcopy(mj_model)
  model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
  return model


@pytest.mark.parametrize('domain,task', TASKS)
def test_segmentation_matches_dm_control(domain, task):
  seg, dm_seg, _, _ = _task(domain, task)
  chex.assert_shape(seg, (3, 84, 84))
  assert seg.dtype == np.int32
  agreement = (seg == dm_seg).mean(axis=(1, 2))
  assert np.all(agreement >= SEG_AGREEMENT), (domain, agreement)
  # The map is not trivially all background: several geoms are in view.
  assert len(np.unique(seg)) >= 3


# Per geom, over the 3 states: the whole-image agreement above would pass with a small object (reacher's
# target, 12-16 pixels; ball_in_cup's ball) missing. Measured (2026-12-18): IoU 0.929-1.0 for every geom,
# the lowest on ball_in_cup's 13-18-pixel geoms; a missing or misplaced object scores near 0.
GEOM_IOU = 0.85
GEOM_MIN_PIXELS = 10  # Smaller masks are a handful of edge pixels: IoU is not meaningful there.


@pytest.mark.parametrize('domain,task', TASKS)
def test_every_visible_geom_matches_dm_control(domain, task):
  seg, dm_seg, _, _ = _task(domain, task)
  ids = np.union1d(np.unique(seg), np.unique(dm_seg))
  ious = {}
  for g in ids[ids >= 0]:
    ours, theirs = seg == g, dm_seg == g
    if max(ours.sum(), theirs.sum()) >= GEOM_MIN_PIXELS:
      ious[int(g)] = (ours & theirs).sum() / (ours | theirs).sum()
  low = {g: round(float(v), 3) for g, v in ious.items() if v < GEOM_IOU}
  assert not low, (domain, low)
  assert len(ious) >= 4, (domain, ious)  # the floor or skybox plus the task's bodies


@pytest.mark.parametrize('domain,task', TASKS)
def test_rgb_colours_match_dm_control(domain, task):
  _, _, rgb, dm_rgb = _task(domain, task)
  chex.assert_shape(rgb, (3, 84, 84, 3))
  assert rgb.dtype == np.uint8
  mad = np.abs(rgb.astype(np.float64) - dm_rgb.astype(np.float64)).mean(axis=(0, 1, 2))
  assert np.all(mad < RGB_MAD_BOUND), (domain, mad)


@pytest.mark.parametrize('domain,task', [('reacher', 'easy'), ('walker', 'walk')])
def test_fast_rgb_without_shadow_rays_and_reflections_stays_close(domain, task):
  """The cheaper options keep MuJoCo's pass structure: measured +0.5 to 1.8 in mean |diff|."""
  mj_model, mx, data, _, dm_rgb = _states(domain, task)
  renderer = render.make_renderer(mj_model, 84, 84, shadows=False, reflections=False)
  rgb = np.asarray(jax.jit(jax.vmap(renderer.rgb, in_axes=(None, 0)))(mx, data))
  mad = np.abs(rgb.astype(np.float64) - dm_rgb.astype(np.float64)).mean(axis=(0, 1, 2))
  assert np.all(mad < RGB_MAD_BOUND), (domain, mad)
  _, _, full, _ = _task(domain, task)
  assert np.any(rgb != full)  # The options do change the image.


def test_rgb_jit_vmap_eight_states_no_nan_no_retrace():
  env = suite.load('cheetah', 'run', task_kwargs={'random': 2})
  env.reset()
  physics = env.physics
  mj_model = physics.model.ptr
  renderer = render.make_renderer(mj_model, 84, 84, camera=0)
  mx = mjx.put_model(mj_model)
  rng = np.random.default_rng(2)
  datas = []
  for _ in range(8):
    env.step(rng.uniform(-1, 1, env.action_spec().shape))
    physics.forward()
    datas.append(mjx.put_data(mj_model, physics.data.ptr))
  data = jax.tree.map(lambda *x: jnp.stack(x), *datas)
  rgb_float = jax.jit(jax.vmap(renderer.rgb_float, in_axes=(None, 0)))
  out = rgb_float(mx, data)
  chex.assert_shape(out, (8, 84, 84, 3))
  assert not np.isnan(np.asarray(out)).any()
  assert 0.0 <= float(out.min()) and float(out.max()) <= 1.0
  rgb = jax.jit(jax.vmap(renderer.rgb, in_axes=(None, 0)))
  images = rgb(mx, data)
  chex.assert_shape(images, (8, 84, 84, 3))
  assert images.dtype == jnp.uint8
  # The states differ, so do the images; a second call with new data does not recompile.
  assert np.any(np.asarray(images[0]) != np.asarray(images[7]))
  rgb(mx, jax.tree.map(lambda x: x[::-1], data))
  assert rgb._cache_size() == 1


def test_mjx_forward_camera_pose_matches_mujoco():
  """The renderer reads cam_xpos / cam_xmat from mjx data: mjx.forward's 'trackcom' camera."""
  env = suite.load('cheetah', 'run', task_kwargs={'random': 3})
  env.reset()
  for _ in range(20):
    env.step(np.full(env.action_spec().shape, 0.5))
  physics = env.physics
  physics.forward()
  mj_model = physics.model.ptr
  mx = mjx.put_model(mj_model)
  d = mjx.make_data(mx).replace(qpos=jnp.asarray(physics.data.qpos),
                                qvel=jnp.asarray(physics.data.qvel))
  d = jax.jit(mjx.forward)(mx, d)
  np.testing.assert_allclose(d.cam_xpos[0], physics.data.cam_xpos[0], atol=1e-5)
  np.testing.assert_allclose(d.cam_xmat[0].reshape(-1), physics.data.cam_xmat[0], atol=1e-5)
  np.testing.assert_allclose(d.subtree_com, physics.data.subtree_com, atol=1e-5)


def test_bad_camera_is_rejected():
  mj_model = suite.load('cartpole', 'swingup').physics.model.ptr
  with pytest.raises(ValueError, match='invalid camera'):
    render.make_renderer(mj_model, camera=5)


@pytest.mark.parametrize('size,texuniform', [('0.8 0.8 0.1', 'true'), ('1.5 0.6 0.1', 'true'),
                                             ('0.8 0.8 0.1', 'false')])
def test_checker_texture_layout_matches_mujoco(size, texuniform):
  """A red / blue checker floor seen from above: the squares sit where MuJoCo puts them."""
  xml = f"""<mujoco><asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="1 0 0" rgb2="0 0 1" width="64"
             height="64"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="{texuniform}"/></asset>
    <visual><headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/></visual>
    <worldbody><geom type="plane" size="{size}" material="grid"/>
    <camera name="top" pos="0 0 2" fovy="60"/></worldbody></mujoco>"""
  mj_model = mujoco.MjModel.from_xml_string(xml)
  mj_data = mujoco.MjData(mj_model)
  mujoco.mj_forward(mj_model, mj_data)
  with mujoco.Renderer(mj_model, 84, 84) as renderer:
    renderer.update_scene(mj_data, camera=0)
    theirs = renderer.render()
  ours = np.asarray(render.make_renderer(mj_model, 84, 84).rgb(
      mjx.put_model(mj_model), mjx.put_data(mj_model, mj_data)))
  floor = (theirs[..., 0] > 128) | (theirs[..., 2] > 128)
  assert floor.mean() > 0.3
  red_theirs = theirs[..., 0] > theirs[..., 2]
  red_ours = ours[..., 0] > ours[..., 2]
  assert (red_theirs == red_ours)[floor].mean() > 0.97
