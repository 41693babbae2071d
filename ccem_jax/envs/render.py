"""A batch pixel renderer in pure JAX: one ray per pixel against analytic primitives.

Reproduces what dm_control's `physics.render(H, W, camera_id)` shows for the DeepMind Control suite
models (MuJoCo's classic OpenGL renderer with default `mjvOption`), without OpenGL:

* Camera: pose from `data.cam_xpos / cam_xmat` (mjx.forward computes them, including 'trackcom'
  cameras); perspective with vertical field of view `cam_fovy` and rays through pixel centres.
  Depth is clipped to [znear, zfar] * model extent as MuJoCo's frustum does.
* Visible objects (as `mjv_addGeoms` with default options): geoms, sites and spatial tendons of
  groups 0-2 whose effective alpha is non-zero. Sites and tendons are drawn in rgb and are -1 in the
  segmentation (dm_control labels them as non-geom objects).
* Primitives: plane (finite rectangle, or infinite when a size is 0), sphere, capsule, ellipsoid,
  cylinder, box; exact ray intersections written for one ray and broadcast over pixels x objects.
* Shading: OpenGL fixed-function (MuJoCo's classic renderer): per light ambient + diffuse
  max(n.l, 0) + specular (Blinn, local viewer) with the material's specular / shininess * 128, spot
  cone and exponent, attenuation; the headlight is a directional light along the camera's forward
  axis; emission. As mjr_render, lights with castshadow are drawn in their own additive pass that
  keeps only unshadowed fragments (one shadow ray per pixel and light); each pass clamps its
  vertex colour to [0, 1] before the texture multiplies it. Planes are lit per vertex of
  MuJoCo's makePlane grid and interpolated (Gouraud), which is what makes small floors (reacher,
  finger, ball_in_cup: one or two quads) look evenly lit.
* Floor: the 2-D 'checker' texture regenerated procedurally (rgb1 / rgb2 read back from the baked
  texels, `mjCTexture::Builtin2D` layout) with the plane texture coordinates measured on MuJoCo
  renders: s = texrepeat_x (x + size_x) / 2, t = texrepeat_y (size_y - y) / 2 (metres when
  texuniform), box-filtered over the pixel footprint in place of OpenGL's mipmaps.
* Skybox: the builtin 'gradient' skybox computed per ray from its elevation with MuJoCo's sigmoid
  `interp` (rgb1 at the zenith, rgb2 at the nadir), plus the mean of its random marks.
* Reflections in the (one) reflective plane: a mirrored ray per pixel, shaded without shadows
  and with rgba scaled by the reflectance, added to the plane's colour (MuJoCo's stencil pass).

Not reproduced (BUILD_NOTES.md lists each): multisample anti-aliasing (4 samples in dm_control's
offscreen buffer), the polygon tessellation of curved surfaces and their per-vertex lighting
(we light them per pixel), the individual random marks ('stars') of the skybox, haze (only for
infinite planes), the 1-texel edge marks of the checker, 2-D textures on geoms other than planes,
reflective boxes, and planes seen from behind drawn at 30% alpha (we draw them opaque, both faces).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Union

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
SUPPORTED_TYPES = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)

_VISIBLE_GROUPS = 3  # mjvOption defaults: geom / site / tendon groups 0, 1, 2 are shown.
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)  # MuJoCo's "no rgba given" value.
_NO_HIT = 1e10
_EPS = 1e-6
_SHADOW_BIAS = 1e-4  # Metres; keeps shadow rays from hitting their own surface.

# Sources of an object's pose in mjx.Data.
_FROM_GEOM, _FROM_SITE, _FROM_TENDON = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class Renderer:
  """Pure functions of (mjx.Model, mjx.Data) for one environment; vmap over data for a batch.

  rgb(model, data) -> (H, W, 3) uint8.
  rgb_float(model, data) -> (H, W, 3) float32 in [0, 1], the colour before quantisation.
  segmentation(model, data) -> (H, W) int32 geom id; -1 for skybox, sites and tendons.
  """
  rgb: Callable[..., jax.Array]
  rgb_float: Callable[..., jax.Array]
  segmentation: Callable[..., jax.Array]
  height: int
  width: int


# ------------------------------------------------------------------ ray / primitive intersections
# Each takes rays in the primitive's local frame, o and d: (..., 3) (d need not be unit), and the
# size (..., 3) as MuJoCo stores it; returns the ray parameter t (...,) of the nearest hit with
# t > 0, or _NO_HIT.


def _first_positive(t0: jax.Array, t1: jax.Array) -> jax.Array:
  """Smaller of two roots t0 <= t1 that is > _EPS, else _NO_HIT."""
  return jnp.where(t0 > _EPS, t0, jnp.where(t1 > _EPS, t1, _NO_HIT))


def _quadratic(a: jax.Array, b: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Roots t0 <= t1 of a t^2 + 2 b t + c = 0 (a > 0) and whether they are real."""
  disc = b * b - a * c
  ok = (disc >= 0.0) & (a > _EPS * _EPS)
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  a_safe = jnp.where(ok, a, 1.0)
  return (-b - sq) / a_safe, (-b + sq) / a_safe, ok


def intersect_plane(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Plane z = 0, limited to |x| <= size[0], |y| <= size[1] when those are > 0 (both faces)."""
  dz = jnp.where(jnp.abs(d[..., 2]) < _EPS, _EPS, d[..., 2])
  t = -o[..., 2] / dz
  p = o + t[..., None] * d
  inside_x = (size[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= size[..., 0])
  inside_y = (size[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= size[..., 1])
  return jnp.where((t > _EPS) & inside_x & inside_y, t, _NO_HIT)


def intersect_sphere(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Sphere of radius size[0] at the origin."""
  r = size[..., 0]
  t0, t1, ok = _quadratic(jnp.sum(d * d, -1), jnp.sum(o * d, -1), jnp.sum(o * o, -1) - r * r)
  return jnp.where(ok, _first_positive(t0, t1), _NO_HIT)


def intersect_ellipsoid(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Ellipsoid with semi-axes size[0:3]: a unit sphere after scaling each axis."""
  inv = 1.0 / size
  return intersect_sphere(o * inv, d * inv, jnp.ones_like(size))


def _side_hits(o, d, r, h):
  """Hits with the infinite cylinder x^2 + y^2 = r^2, kept where |z| <= h."""
  t0, t1, ok = _quadratic(d[..., 0] ** 2 + d[..., 1] ** 2,
                          o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1],
                          o[..., 0] ** 2 + o[..., 1] ** 2 - r * r)

  def keep(t):
    z = o[..., 2] + t * d[..., 2]
    return jnp.where(ok & (t > _EPS) & (jnp.abs(z) <= h), t, _NO_HIT)

  return jnp.minimum(keep(t0), keep(t1))


def intersect_capsule(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Capsule along z: radius size[0], cylinder half-length size[1], hemispherical caps."""
  r, h = size[..., 0], size[..., 1]
  sphere_size = jnp.stack([r, r, r], -1)
  offset = jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h], -1)
  top = intersect_sphere(o - offset, d, sphere_size)
  bottom = intersect_sphere(o + offset, d, sphere_size)
  return jnp.minimum(_side_hits(o, d, r, h), jnp.minimum(top, bottom))


def intersect_cylinder(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Closed cylinder along z: radius size[0], half-length size[1], flat caps."""
  r, h = size[..., 0], size[..., 1]
  dz = jnp.where(jnp.abs(d[..., 2]) < _EPS, _EPS, d[..., 2])

  def cap(z0):
    t = (z0 - o[..., 2]) / dz
    x = o[..., 0] + t * d[..., 0]
    y = o[..., 1] + t * d[..., 1]
    return jnp.where((t > _EPS) & (x * x + y * y <= r * r), t, _NO_HIT)

  return jnp.minimum(_side_hits(o, d, r, h), jnp.minimum(cap(h), cap(-h)))


def intersect_box(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
  """Box with half-sizes size[0:3] (slab method)."""
  d_safe = jnp.where(jnp.abs(d) < _EPS, _EPS, d)
  t1 = (-size - o) / d_safe
  t2 = (size - o) / d_safe
  t_near = jnp.max(jnp.minimum(t1, t2), -1)
  t_far = jnp.min(jnp.maximum(t1, t2), -1)
  ok = t_far >= jnp.maximum(t_near, _EPS)
  return jnp.where(ok, _first_positive(t_near, t_far), _NO_HIT)


_INTERSECT = {
    PLANE: intersect_plane, SPHERE: intersect_sphere, CAPSULE: intersect_capsule,
    ELLIPSOID: intersect_ellipsoid, CYLINDER: intersect_cylinder, BOX: intersect_box,
}


def local_normal(gtype: jax.Array, p: jax.Array, size: jax.Array) -> jax.Array:
  """Outward unit normal at local surface point p (..., 3) of a primitive of type gtype (...)."""
  r, h = size[..., 0:1], size[..., 1:2]
  ez = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), p.shape)
  n_plane = ez
  n_sphere = p
  n_ellipsoid = p / (size * size)
  axis_point = jnp.concatenate([jnp.zeros_like(p[..., :2]),
                                jnp.clip(p[..., 2:3], -h, h)], -1)
  n_capsule = p - axis_point
  radial = jnp.concatenate([p[..., :2], jnp.zeros_like(p[..., 2:3])], -1)
  rho = jnp.sqrt(jnp.sum(p[..., :2] ** 2, -1, keepdims=True))
  on_cap = (h - jnp.abs(p[..., 2:3])) < (r - rho)
  n_cylinder = jnp.where(on_cap, ez * jnp.sign(p[..., 2:3]), radial)
  rel = jnp.abs(p) / jnp.maximum(size, _EPS)
  face = jax.nn.one_hot(jnp.argmax(rel, -1), 3, dtype=p.dtype)
  n_box = face * jnp.sign(p)
  gtype = gtype[..., None]
  n = jnp.where(gtype == PLANE, n_plane,
      jnp.where(gtype == SPHERE, n_sphere,
      jnp.where(gtype == ELLIPSOID, n_ellipsoid,
      jnp.where(gtype == CAPSULE, n_capsule,
      jnp.where(gtype == CYLINDER, n_cylinder, n_box)))))
  return n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), _EPS)


# ------------------------------------------------------------------ procedural textures


def _sky_alpha(elevation: Union[np.ndarray, jax.Array], xp=jnp):
  """Weight of rgb1 in MuJoCo's builtin gradient (`interp` in user_texture.cc).

  pos = elevation / (pi/2) in [-1, 1]; alpha = (1 + sqrt(2) pos / sqrt(1 + pos^2)) / 2, clipped.
  """
  pos = elevation / (0.5 * math.pi)
  return xp.clip(0.5 * (1.0 + pos / xp.sqrt(1.0 + pos * pos) * math.sqrt(2.0)), 0.0, 1.0)


def _square_wave_filtered(u: jax.Array, width: jax.Array) -> jax.Array:
  """+1 on the first half of each unit period, -1 on the second, box-filtered over `width`."""
  def ramp(x):  # Integral of the square wave: a triangle wave with period 1.
    f = x - jnp.floor(x)
    return jnp.minimum(f, 1.0 - f)
  w = jnp.maximum(width, 1e-4)
  filtered = (ramp(u + 0.5 * w) - ramp(u - 0.5 * w)) / (0.5 * w)
  sharp = jnp.where(u - jnp.floor(u) < 0.5, 1.0, -1.0)
  return jnp.where(width < 1e-4, sharp, jnp.clip(filtered, -1.0, 1.0))


def _tex_rgb(mj_model: mujoco.MjModel, texid: int) -> np.ndarray:
  """Texels of texture texid as float (height, width, 3) in [0, 1]."""
  w, h, nc = mj_model.tex_width[texid], mj_model.tex_height[texid], mj_model.tex_nchannel[texid]
  adr = mj_model.tex_adr[texid]
  tex = np.asarray(mj_model.tex_data[adr:adr + w * h * nc]).reshape(h, w, nc)
  return tex[..., :3].astype(np.float32) / 255.0


def _checker_colors(mj_model: mujoco.MjModel, texid: int) -> tuple[np.ndarray, np.ndarray]:
  """(rgb1, rgb2) of a builtin 2-D checker texture, read back from its texels.

  MjModel keeps only the baked texels; Builtin2D puts rgb1 in the top-left and bottom-right
  quadrants and rgb2 in the others. Raises if the texture is not such a checker.
  """
  tex = _tex_rgb(mj_model, texid)
  h, w = tex.shape[:2]
  rgb1, rgb2 = tex[h // 4, w // 4], tex[h // 4, (3 * w) // 4]
  rows = (np.arange(h) < h // 2)[:, None]
  cols = (np.arange(w) < w // 2)[None, :]
  expected = np.where((rows == cols)[..., None], rgb1, rgb2)
  inner = (slice(1, h - 1), slice(1, w - 1))  # Edge marks occupy the 1-texel border.
  if np.mean(np.abs(tex[inner] - expected[inner]) > 1.5 / 255) > 0.01:
    raise NotImplementedError(f'texture {texid} is not a builtin 2-D checker; only those render')
  return rgb1, rgb2


def _skybox_params(mj_model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
  """(rgb1, rgb2, markrgb, mark density) of the model's builtin gradient skybox.

  rgb1 / rgb2 are the zenith / nadir colours; the random marks ('stars') are the texels that
  depart from the regenerated gradient, and enter the image as their mean, as mipmapping does at
  low resolution. A model without a skybox renders black background, as MuJoCo does.
  """
  skies = np.flatnonzero(mj_model.tex_type == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX))
  zero = np.zeros(3, np.float32)
  if skies.size == 0:
    return zero, zero, zero, 0.0
  tex = _tex_rgb(mj_model, int(skies[0]))
  w = tex.shape[1]
  if tex.shape[0] != 6 * w:
    raise NotImplementedError('skybox texture must be a 6-face cube (height = 6 width)')
  step = max(1, w // 200)  # A subsample of texels is enough to measure the marks.
  faces = tex.reshape(6, w, w, 3)[:, ::step, ::step]
  c = np.arange(0, w, step)
  x = 2.0 * c[None, :] / (w - 1) - 1.0
  y = 1.0 - 2.0 * c[:, None] / (w - 1)
  r2 = 1.0 + x * x + y * y
  alpha_side = _sky_alpha(np.arcsin(y / np.sqrt(r2)), np)
  alpha_up = _sky_alpha(0.5 * np.pi - np.arccos(1.0 / np.sqrt(r2)), np)
  mid = slice(len(c) // 2 - 2, len(c) // 2 + 3)
  rgb1 = np.median(faces[2, mid, mid].reshape(-1, 3), 0)
  rgb2 = np.median(faces[3, mid, mid].reshape(-1, 3), 0)
  alphas = np.stack([alpha_side, alpha_side, alpha_up, 1.0 - alpha_up, alpha_side, alpha_side])
  smooth = np.floor(255.0 * (alphas[..., None] * rgb1 + (1.0 - alphas[..., None]) * rgb2)) / 255.0
  marks = np.any(np.abs(faces - smooth) > 2.5 / 255, -1)
  density = float(marks.mean())
  if density > 0.2:
    raise NotImplementedError('skybox texture is not a builtin gradient; only those render')
  markrgb = faces[marks].mean(0) if marks.any() else zero
  return rgb1.astype(np.float32), rgb2.astype(np.float32), markrgb.astype(np.float32), density


# ------------------------------------------------------------------ model constants


def _effective_rgba(rgba: np.ndarray, matid: int, mj_model: mujoco.MjModel) -> np.ndarray:
  """MuJoCo's setMaterial: material rgba, unless the element's rgba differs from the default."""
  if matid >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
    return np.asarray(mj_model.mat_rgba[matid], np.float32)
  return np.asarray(rgba, np.float32)


def _material(mj_model: mujoco.MjModel, matid: int) -> tuple[float, float, float, int]:
  """(specular, shininess, emission, 2-D texture id or -1) of a material (MuJoCo defaults if none)."""
  if matid < 0:
    return 0.5, 0.5, 0.0, -1
  texid = int(mj_model.mat_texid[matid, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
  if texid >= 0 and mj_model.tex_type[texid] != int(mujoco.mjtTexture.mjTEXTURE_2D):
    texid = -1
  return (float(mj_model.mat_specular[matid]), float(mj_model.mat_shininess[matid]),
          float(mj_model.mat_emission[matid]), texid)


def _visible_objects(mj_model: mujoco.MjModel) -> list[dict]:
  """One record per visible geom, site or tendon segment, as mjv_addGeoms draws them."""
  objects = []

  def add(kind, index, gtype, size, rgba, matid, segid, ends=(-1, -1)):
    if rgba[3] <= 0.0:
      return
    if gtype not in SUPPORTED_TYPES:
      raise NotImplementedError(
          f'visible object of geom type {gtype} (kind {kind}, id {index}); supported: '
          f'{SUPPORTED_TYPES}')
    spec, shin, emis, texid = _material(mj_model, matid)
    objects.append(dict(kind=kind, index=index, type=gtype, size=np.asarray(size, np.float32),
                        rgb=rgba[:3], spec=spec, shin=shin, emis=emis, texid=texid,
                        matid=matid, segid=segid, ends=ends))

  for i in range(mj_model.ngeom):
    if mj_model.geom_group[i] < _VISIBLE_GROUPS:
      matid = int(mj_model.geom_matid[i])
      add(_FROM_GEOM, i, int(mj_model.geom_type[i]), mj_model.geom_size[i],
          _effective_rgba(mj_model.geom_rgba[i], matid, mj_model), matid, i)
  for i in range(mj_model.nsite):
    if mj_model.site_group[i] < _VISIBLE_GROUPS:
      matid = int(mj_model.site_matid[i])
      add(_FROM_SITE, i, int(mj_model.site_type[i]), mj_model.site_size[i],
          _effective_rgba(mj_model.site_rgba[i], matid, mj_model), matid, -1)
  for i in range(mj_model.ntendon):
    if mj_model.tendon_group[i] >= _VISIBLE_GROUPS or mj_model.tendon_width[i] <= 0:
      continue
    adr, num = mj_model.tendon_adr[i], mj_model.tendon_num[i]
    wraps = mj_model.wrap_type[adr:adr + num]
    if not np.all(wraps == int(mujoco.mjtWrap.mjWRAP_SITE)):
      raise NotImplementedError(f'tendon {i}: only spatial tendons through sites are rendered')
    sites = mj_model.wrap_objid[adr:adr + num]
    matid = int(mj_model.tendon_matid[i])
    rgba = _effective_rgba(mj_model.tendon_rgba[i], matid, mj_model)
    width = float(mj_model.tendon_width[i])
    for a, b in zip(sites[:-1], sites[1:]):
      add(_FROM_TENDON, i, CAPSULE, [width, 0.0, 0.0], rgba, matid, -1, (int(a), int(b)))
  return objects


def _rotate(r: jax.Array, v: jax.Array) -> jax.Array:
  """r @ v for rotations r (..., 3, 3) and vectors v (..., 3), broadcast; written as
  multiply-adds because XLA lowers per-element 3x3 products to slow tiny matmuls on CPU."""
  return sum(r[..., :, j] * v[..., j:j + 1] for j in range(3))


def _rotate_inv(r: jax.Array, v: jax.Array) -> jax.Array:
  """r^T @ v (world to local) for rotations r (..., 3, 3) and vectors v (..., 3), broadcast."""
  return sum(r[..., j, :] * v[..., j:j + 1] for j in range(3))


def _frame_from_z(z: jax.Array) -> jax.Array:
  """Rotation (3, 3) whose third column is the unit vector z (3,)."""
  helper = jnp.where(jnp.abs(z[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
  x = jnp.cross(helper, z)
  x = x / jnp.linalg.norm(x)
  return jnp.stack([x, jnp.cross(z, x), z], -1)


def make_renderer(mj_model: mujoco.MjModel, height: int = 84, width: int = 84,
                  camera: Union[int, str] = 0, shadows: bool = True,
                  reflections: bool = True) -> Renderer:
  """Precomputes every per-model constant and returns pure, jittable render functions.

  Args:
    mj_model: host MuJoCo model; its colours, sizes, materials and lights are read once here
      (later edits to it are not seen). Poses come from mjx.Data at render time.
    height, width: image size in pixels.
    camera: camera id or name (dm_control's camera_id).
    shadows: cast shadow rays for lights with castshadow (as MuJoCo's default rendering); when
      False those lights still get their own pass but light every point (one ray less per pixel).
    reflections: mirror the scene in the reflective floor (as MuJoCo's default rendering); one
      more ray per pixel.
  Returns:
    Renderer with rgb(model, data) -> (height, width, 3) uint8 and segmentation(model, data) ->
    (height, width) int32, both for one environment (vmap over data for a batch).
  """
  if isinstance(camera, str):
    camera = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
  if not 0 <= camera < mj_model.ncam:
    raise ValueError(f'invalid camera={camera!r}: allowed 0..{mj_model.ncam - 1} or a camera name')
  if height <= 0 or width <= 0:
    raise ValueError(f'invalid image size {height}x{width}: both must be positive')

  objects = sorted(_visible_objects(mj_model), key=lambda ob: ob['type'])
  n_obj = len(objects)
  # Contiguous groups of objects by type: (type, start, stop), static under jit.
  groups = []
  for i, ob in enumerate(objects):
    if groups and groups[-1][0] == ob['type']:
      groups[-1][2] = i + 1
    else:
      groups.append([ob['type'], i, i + 1])

  def column(key, dtype=np.float32):
    return jnp.asarray(np.array([ob[key] for ob in objects], dtype))

  obj_type = column('type', np.int32)
  obj_size = column('size')
  obj_rgb = column('rgb')
  obj_spec = column('spec')
  obj_shin = column('shin') * 128.0  # GL_SHININESS = shininess * 128.
  obj_emis = column('emis')
  obj_segid = column('segid', np.int32)
  kinds = np.array([ob['kind'] for ob in objects], np.int32)
  indices = np.array([ob['index'] for ob in objects], np.int32)
  ends = np.array([ob['ends'] for ob in objects], np.int32).reshape(n_obj, 2)
  geom_sel = np.flatnonzero(kinds == _FROM_GEOM)
  site_sel = np.flatnonzero(kinds == _FROM_SITE)
  tendon_sel = np.flatnonzero(kinds == _FROM_TENDON)
  # Order in which [geoms, sites, tendons] poses are concatenated -> object order.
  pose_order = jnp.asarray(np.argsort(np.concatenate([geom_sel, site_sel, tendon_sel])))

  # Textured planes: checker colours, texgen scale and offset per object (scale 0 = untextured).
  # Measured on MuJoCo 4.0.1 renders: texture coordinates start at the plane's (-x, +y) corner,
  # s = texrepeat_x (x + size_x) / 2, t = texrepeat_y (size_y - y) / 2 (divided by size when not
  # texuniform), and an infinite plane (size 0) behaves as size 1.
  checker1 = np.ones((n_obj, 3), np.float32)
  checker2 = np.ones((n_obj, 3), np.float32)
  tex_scale = np.zeros((n_obj, 2), np.float32)
  tex_offset = np.zeros((n_obj, 2), np.float32)
  reflectance = np.zeros(n_obj, np.float32)
  for i, ob in enumerate(objects):
    if ob['type'] != PLANE or ob['matid'] < 0:
      continue
    if not reflectance.any():  # MuJoCo's mjr_render allows one reflective geom.
      reflectance[i] = mj_model.mat_reflectance[ob['matid']] if reflections else 0.0
    if ob['texid'] >= 0:
      checker1[i], checker2[i] = _checker_colors(mj_model, ob['texid'])
      extent_xy = np.where(ob['size'][:2] > 0, ob['size'][:2], 1.0)
      repeat = np.asarray(mj_model.mat_texrepeat[ob['matid']], np.float32)
      if not mj_model.mat_texuniform[ob['matid']]:
        repeat = repeat / extent_xy
      tex_scale[i] = 0.5 * repeat
      tex_offset[i] = extent_xy
  # Planes are drawn as MuJoCo's makePlane grid, lit per vertex (Gouraud); per object and axis:
  # (outer low, inner low, inner high, outer high, inner cell size); unused for other types.
  plane_grid = np.zeros((n_obj, 2, 5), np.float32)
  zfar_m = float(mj_model.vis.map.zfar) * float(mj_model.stat.extent)
  max_grid = 200  # mjMAXPLANEGRID.
  for i, ob in enumerate(objects):
    if ob['type'] != PLANE:
      continue
    for k in range(2):
      sz = float(ob['size'][k])
      if sz > 0:
        sz2 = max(float(ob['size'][2]), sz / (max_grid - 2))
        nn = int(np.floor(sz / max(sz2, 1e-15)))
        nn -= nn % 2
        pad = sz - nn * sz2
        plane_grid[i, k] = (-sz, -sz + pad, sz - pad, sz, 2.0 * sz2)
      else:
        repeat = mj_model.mat_texrepeat[ob['matid'], k] if ob['matid'] >= 0 else 0.0
        sx = 2.0 / repeat if repeat > 0 else 2.1 * zfar_m / (max_grid - 2)
        d = (2.1 * zfar_m + 2.0 * sx) / max_grid
        plane_grid[i, k] = (-1e9, -d * max_grid / 2, d * max_grid / 2, 1e9, d)
  plane_grid = jnp.asarray(plane_grid)
  checker1, checker2, tex_scale, tex_offset, reflectance = map(
      jnp.asarray, (checker1, checker2, tex_scale, tex_offset, reflectance))
  any_reflective = bool(np.any(np.asarray(reflectance) > 0))

  sky1, sky2, sky_mark, sky_density = map(jnp.asarray, _skybox_params(mj_model))

  # Camera intrinsics: MuJoCo's frustum, vertical fov, rays through pixel centres.
  tan_half = math.tan(math.radians(float(mj_model.cam_fovy[camera])) / 2.0)
  extent = float(mj_model.stat.extent)
  znear, zfar = float(mj_model.vis.map.znear) * extent, float(mj_model.vis.map.zfar) * extent
  ys = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * tan_half
  xs = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tan_half * width / height
  cam_dirs = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None], -np.ones((1, 1))), -1)
  cam_dirs = cam_dirs / np.linalg.norm(cam_dirs, axis=-1, keepdims=True)
  cam_dirs = jnp.asarray(cam_dirs.reshape(-1, 3), jnp.float32)  # (P, 3), camera frame.
  pixel_angle = 2.0 * tan_half / height  # Radians per pixel, for texture filtering.

  # Lights: the headlight (directional, at the camera) and the model's active lights.
  head = mj_model.vis.headlight
  lights = [i for i in range(mj_model.nlight) if mj_model.light_active[i]]
  light_arr = lambda f: jnp.asarray(np.array([f(i) for i in lights], np.float32).reshape(-1, 3))
  l_amb = light_arr(lambda i: mj_model.light_ambient[i])
  l_dif = light_arr(lambda i: mj_model.light_diffuse[i])
  l_spec = light_arr(lambda i: mj_model.light_specular[i])
  l_att = light_arr(lambda i: mj_model.light_attenuation[i])
  l_directional = np.array(
      [mj_model.light_type[i] == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL) for i in lights],
      bool)
  l_cos_cutoff = jnp.asarray(np.cos(np.radians([mj_model.light_cutoff[i] for i in lights])),
                             jnp.float32)
  l_exponent = jnp.asarray([mj_model.light_exponent[i] for i in lights], jnp.float32)
  # Lights with castshadow get their own pass (as mjr_render does with its default shadow flag);
  # `shadows` only decides whether shadow rays are cast or every point counts as lit.
  l_shadow = np.array([bool(mj_model.light_castshadow[i]) for i in lights], bool)
  head_on = bool(head.active)

  def light_poses(data) -> tuple[jax.Array, jax.Array]:
    """World positions and unit directions (L, 3) of the model lights (MuJoCo's mj_camlight)."""
    pos, dirs = [], []
    for i in lights:
      body = int(mj_model.light_bodyid[i])
      mode = int(mj_model.light_mode[i])
      if mode == int(mujoco.mjtCamLight.mjCAMLIGHT_TRACK):
        p, dv = data.xpos[body] + mj_model.light_pos0[i], jnp.asarray(mj_model.light_dir0[i])
      elif mode == int(mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM):
        p, dv = data.subtree_com[body] + mj_model.light_poscom0[i], jnp.asarray(
            mj_model.light_dir0[i])
      else:
        p = data.xpos[body] + data.xmat[body] @ mj_model.light_pos[i]
        dv = data.xmat[body] @ mj_model.light_dir[i]
        target = int(mj_model.light_targetbodyid[i])
        if mode == int(mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY) and target >= 0:
          dv = data.xpos[target] - p
        elif mode == int(mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODYCOM) and target >= 0:
          dv = data.subtree_com[target] - p
      pos.append(p)
      dirs.append(dv / jnp.linalg.norm(dv))
    if not lights:
      return jnp.zeros((0, 3)), jnp.zeros((0, 3))
    return jnp.stack(pos).astype(jnp.float32), jnp.stack(dirs).astype(jnp.float32)

  def object_poses(data) -> tuple[jax.Array, jax.Array, jax.Array]:
    """World position (N, 3), rotation (N, 3, 3) and size (N, 3) of every visible object."""
    pos = [data.geom_xpos[indices[geom_sel]], data.site_xpos[indices[site_sel]]]
    mat = [data.geom_xmat[indices[geom_sel]], data.site_xmat[indices[site_sel]]]
    size = [obj_size[geom_sel], obj_size[site_sel]]
    if tendon_sel.size:
      a = data.site_xpos[ends[tendon_sel, 0]]
      b = data.site_xpos[ends[tendon_sel, 1]]
      axis = b - a
      length = jnp.maximum(jnp.linalg.norm(axis, axis=-1), _EPS)
      pos.append(0.5 * (a + b))
      mat.append(jax.vmap(_frame_from_z)(axis / length[:, None]))
      width_t = obj_size[tendon_sel, 0]
      size.append(jnp.stack([width_t, 0.5 * length, jnp.zeros_like(length)], -1))
    pos = jnp.concatenate(pos)[pose_order].astype(jnp.float32)
    mat = jnp.concatenate(mat)[pose_order].astype(jnp.float32)
    size = jnp.concatenate(size)[pose_order].astype(jnp.float32)
    return pos, mat, size

  def intersect_all(origins, dirs, pos, mat, size) -> jax.Array:
    """Ray parameters (P, N) of rays (P, 3) origins / (P, 3) dirs against every object."""
    rel = origins[:, None, :] - pos[None]  # (P, N, 3)
    o_local = _rotate_inv(mat[None], rel)
    d_local = _rotate_inv(mat[None], dirs[:, None, :])
    ts = []
    for gtype, start, stop in groups:
      ts.append(_INTERSECT[gtype](o_local[:, start:stop], d_local[:, start:stop],
                                  size[None, start:stop]))
    return jnp.concatenate(ts, -1)

  def trace(data):
    """Camera rays and their nearest hit: (origin (3,), dirs (P, 3), obj (P,), t (P,), hit (P,))."""
    origin = data.cam_xpos[camera].astype(jnp.float32)
    cam_mat = data.cam_xmat[camera].astype(jnp.float32)
    dirs = cam_dirs @ cam_mat.T
    pos, mat, size = object_poses(data)
    if n_obj == 0:
      zeros = jnp.zeros(dirs.shape[0])
      return origin, dirs, (pos, mat, size), zeros.astype(jnp.int32), zeros, zeros > 1
    origins = jnp.broadcast_to(origin, dirs.shape)
    t_all = intersect_all(origins, dirs, pos, mat, size)
    depth_scale = cam_dirs[:, 2:3] * -1.0  # Depth along the view axis per unit ray length.
    depth = t_all * depth_scale
    t_all = jnp.where((depth >= znear) & (depth <= zfar), t_all, _NO_HIT)
    obj = jnp.argmin(t_all, -1)
    t = jnp.min(t_all, -1)
    return origin, dirs, (pos, mat, size), obj, t, t < _NO_HIT

  def segmentation(mjx_model, data) -> jax.Array:
    """Geom id per pixel (H, W) int32; -1 where the pixel shows skybox, a site or a tendon."""
    del mjx_model  # Every model constant was read in make_renderer.
    chex.assert_shape(data.cam_xpos, (mj_model.ncam, 3))
    _, _, _, obj, _, hit = trace(data)
    seg = jnp.where(hit, obj_segid[obj] if n_obj else -1, -1)
    return seg.reshape(height, width).astype(jnp.int32)

  def sky_color(dirs) -> jax.Array:
    """Builtin gradient skybox seen along unit world directions (P, 3) -> (P, 3)."""
    alpha = _sky_alpha(jnp.arcsin(jnp.clip(dirs[:, 2], -1.0, 1.0)))[:, None]
    base = jnp.floor(255.0 * (alpha * sky1 + (1.0 - alpha) * sky2)) / 255.0
    return (1.0 - sky_density) * base + sky_density * sky_mark

  def surface(origins, dirs, t, obj, poses):
    """Geometry of the nearest hits (P,): point, unit normal facing the ray, local point, texel."""
    pos, mat, size = poses
    point = origins + t[:, None] * dirs
    r_hit = mat[obj]  # (P, 3, 3)
    p_local = _rotate_inv(r_hit, point - pos[obj])
    normal = _rotate(r_hit, local_normal(obj_type[obj], p_local, size[obj]))
    facing = jnp.sum(normal * dirs, -1, keepdims=True)
    normal = jnp.where(facing > 0, -normal, normal)  # Planes are seen from both sides.
    # Procedural checker on textured planes, box-filtered over the pixel footprint.
    scale, offset = tex_scale[obj], tex_offset[obj]
    s = scale[:, 0] * (p_local[:, 0] + offset[:, 0])
    tt = scale[:, 1] * (offset[:, 1] - p_local[:, 1])
    footprint = t * pixel_angle / jnp.maximum(jnp.abs(facing[:, 0]), 0.05)
    sign = (_square_wave_filtered(s, jnp.abs(scale[:, 0]) * footprint) *
            _square_wave_filtered(tt, jnp.abs(scale[:, 1]) * footprint))[:, None]
    c1, c2 = checker1[obj], checker2[obj]
    texel = jnp.where(scale[:, :1] != 0, 0.5 * (c1 + c2) + 0.5 * (c1 - c2) * sign, 1.0)
    return point, normal, p_local, texel

  def vertices(point, p_local, obj, poses):
    """Points (3, P, 3) and weights (3, P, 1) at which lighting is evaluated and interpolated.

    Planes: the corners of the makePlane grid triangle that holds the hit (quad split along
    its (x0, y0)-(x1, y1) diagonal), barycentric weights. Other objects: the hit point itself.
    """
    pos, mat, _ = poses
    grid = plane_grid[obj]  # (P, 2, 5)
    x = p_local[:, :2]
    lo, in_lo, in_hi, hi, step = (grid[..., k] for k in range(5))
    inner0 = in_lo + jnp.floor((x - in_lo) / step) * step
    c0 = jnp.where(x < in_lo, lo, jnp.where(x >= in_hi, in_hi, inner0))
    c1 = jnp.where(x < in_lo, in_lo, jnp.where(x >= in_hi, hi, inner0 + step))
    uv = jnp.clip((x - c0) / jnp.maximum(c1 - c0, _EPS), 0.0, 1.0)
    u, v = uv[:, 0:1], uv[:, 1:2]
    corner_b = jnp.where(u >= v, jnp.stack([c1[:, 0], c0[:, 1]], -1),
                         jnp.stack([c0[:, 0], c1[:, 1]], -1))
    corners = jnp.stack([c0, corner_b, c1])  # (3, P, 2) local (x, y).
    corners = jnp.concatenate([corners, jnp.zeros_like(corners[..., :1])], -1)
    world = pos[obj] + _rotate(mat[obj][None], corners)
    weights = jnp.stack([1.0 - jnp.maximum(u, v), jnp.abs(u - v), jnp.minimum(u, v)])
    is_plane = (obj_type[obj] == PLANE)[:, None]
    points = jnp.where(is_plane[None], world, point[None])
    weights = jnp.where(is_plane[None], weights,
                        jnp.array([1.0, 0.0, 0.0])[:, None, None])
    return points, weights

  def light_terms(data, point, normal, eye, obj, rgba_scale):
    """Unclamped fixed-function colours per rendering pass at points (P, 3).

    Returns (main, shadowed): main = emission + headlight + lights without shadows; shadowed =
    one (P, 3) term per shadow-casting light, which MuJoCo adds in its own pass. Material colour
    is the object's rgba times rgba_scale (P, 1) (the reflectance, in the mirrored pass); the
    specular term is not scaled by rgba, as in OpenGL.
    """
    rgba = obj_rgb[obj] * rgba_scale
    spec_mat = obj_spec[obj][:, None]
    shininess = obj_shin[obj][:, None]
    view = eye - point
    view = view / jnp.maximum(jnp.linalg.norm(view, axis=-1, keepdims=True), _EPS)

    def lit(l_dir, amb, dif, spc, factor):
      n_dot_l = jnp.sum(normal * l_dir, -1, keepdims=True)
      half = l_dir + view
      half = half / jnp.maximum(jnp.linalg.norm(half, axis=-1, keepdims=True), _EPS)
      n_dot_h = jnp.maximum(jnp.sum(normal * half, -1, keepdims=True), 0.0)
      specular = jnp.where(n_dot_l > 0, n_dot_h ** shininess, 0.0) * spec_mat * spc
      return factor * ((amb + dif * jnp.maximum(n_dot_l, 0.0)) * rgba + specular)

    main = obj_emis[obj][:, None] * rgba
    if head_on:
      forward = -data.cam_xmat[camera][:, 2].astype(jnp.float32)
      main = main + lit(jnp.broadcast_to(-forward, point.shape), jnp.asarray(head.ambient),
                        jnp.asarray(head.diffuse), jnp.asarray(head.specular), 1.0)
    shadowed = []
    l_pos, l_dir = light_poses(data)
    for k in range(len(lights)):
      if l_directional[k]:
        to_light = jnp.broadcast_to(-l_dir[k], point.shape)
        factor = 1.0
      else:
        delta = l_pos[k] - point
        dist = jnp.linalg.norm(delta, axis=-1, keepdims=True)
        to_light = delta / jnp.maximum(dist, _EPS)
        cos_angle = jnp.sum(-to_light * l_dir[k], -1, keepdims=True)
        spot = jnp.where(cos_angle >= l_cos_cutoff[k],
                         jnp.maximum(cos_angle, 0.0) ** l_exponent[k], 0.0)
        att = l_att[k]
        factor = spot / (att[0] + att[1] * dist + att[2] * dist * dist)
      term = lit(to_light, l_amb[k], l_dif[k], l_spec[k], factor)
      if l_shadow[k]:
        shadowed.append(term)
      else:
        main = main + term
    return main, shadowed

  def shadow_visibility(data, point, normal, poses):
    """1.0 where each shadow-casting light reaches the point (P, 3) unoccluded: list of (P, 1)."""
    l_pos, l_dir = light_poses(data)
    out = []
    for k in range(len(lights)):
      if not l_shadow[k]:
        continue
      if not shadows:
        out.append(jnp.ones((point.shape[0], 1)))
        continue
      if l_directional[k]:
        to_light = jnp.broadcast_to(-l_dir[k], point.shape)
        dist = jnp.full((point.shape[0], 1), _NO_HIT)
      else:
        delta = l_pos[k] - point
        dist = jnp.linalg.norm(delta, axis=-1, keepdims=True)
        to_light = delta / jnp.maximum(dist, _EPS)
      t_shadow = jnp.min(intersect_all(point + _SHADOW_BIAS * normal, to_light, *poses), -1)
      out.append((t_shadow[:, None] >= dist).astype(jnp.float32))
    return out

  def rgb_float(mjx_model, data) -> jax.Array:
    """Colour image (H, W, 3) float32 in [0, 1] of one environment state.

    As MuJoCo's mjr_render: [mirrored scene in the reflective plane] + main pass (headlight and
    lights without shadows) + one additive pass per shadow-casting light, keeping unshadowed
    fragments. Each pass clamps its per-vertex colour to [0, 1] before the texture multiplies it.
    """
    del mjx_model  # Every model constant was read in make_renderer.
    chex.assert_shape(data.cam_xpos, (mj_model.ncam, 3))
    origin, dirs, poses, obj, t, hit = trace(data)
    if n_obj == 0:
      return sky_color(dirs).reshape(height, width, 3)
    origins = jnp.broadcast_to(origin, dirs.shape)
    t = jnp.where(hit, t, 0.0)
    point, normal, p_local, texel = surface(origins, dirs, t, obj, poses)
    points, weights = vertices(point, p_local, obj, poses)

    def gouraud(scale):
      """Per-pass colours interpolated from clamped vertex colours, times the texel."""
      per_vertex = [light_terms(data, points[k], normal, origin, obj, scale) for k in range(3)]
      main = sum(weights[k] * jnp.clip(per_vertex[k][0], 0.0, 1.0) for k in range(3))
      shadowed = [sum(weights[k] * jnp.clip(per_vertex[k][1][j], 0.0, 1.0) for k in range(3))
                  for j in range(len(per_vertex[0][1]))]
      return main * texel, [term * texel for term in shadowed]

    main, shadowed = gouraud(1.0)
    color = main
    for term, visible in zip(shadowed, shadow_visibility(data, point, normal, poses)):
      color = color + visible * term

    if any_reflective:
      # MuJoCo first draws the scene mirrored in the reflective plane (clipped to its front,
      # lights mirrored, no shadow passes, rgba scaled by reflectance); the plane adds on top.
      refl = reflectance[obj][:, None]
      mirror_dirs = dirs - 2.0 * jnp.sum(dirs * normal, -1, keepdims=True) * normal
      mirror_origins = point + _SHADOW_BIAS * normal
      t_all = intersect_all(mirror_origins, mirror_dirs, *poses)
      t_all = jnp.where(reflectance[None, :] > 0, _NO_HIT, t_all)  # Not the mirror itself.
      m_obj = jnp.argmin(t_all, -1)
      m_t = jnp.min(t_all, -1)
      m_hit = (m_t < _NO_HIT) & (refl[:, 0] > 0)
      m_point, m_normal, _, m_texel = surface(mirror_origins, mirror_dirs,
                                              jnp.where(m_hit, m_t, 0.0), m_obj, poses)
      # The mirrored camera sits at the reflection of the eye through the plane.
      plane_n = normal
      eye_mirror = origin - 2.0 * jnp.sum((origin - point) * plane_n, -1, keepdims=True) * plane_n
      m_main, m_shadowed = light_terms(data, m_point, m_normal, eye_mirror, m_obj, refl)
      mirrored = jnp.clip(m_main + sum(m_shadowed, jnp.zeros_like(m_main)), 0.0, 1.0) * m_texel
      color = color + jnp.where(m_hit[:, None], mirrored, 0.0)

    color = jnp.where(hit[:, None], jnp.clip(color, 0.0, 1.0), sky_color(dirs))
    return color.reshape(height, width, 3)

  def rgb(mjx_model, data) -> jax.Array:
    """Colour image (H, W, 3) uint8 of one environment state (OpenGL's rounding)."""
    return jnp.round(255.0 * rgb_float(mjx_model, data)).astype(jnp.uint8)

  return Renderer(rgb=rgb, rgb_float=rgb_float, segmentation=segmentation, height=height,
                  width=width)
