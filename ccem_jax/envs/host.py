"""MuJoCo's C physics inside compiled code: the `physics='host'` option of the MJX backend.

`HostPhysics.jax_step` is dm_control's `physics.step(n_sub_steps)` called back from a jitted (and vmapped)
function through `jax.pure_callback`; rendering, rewards and observations stay on the device, on an
mjx.Data whose read fields (`FIELDS`) the callback refreshes. The physics state travels as MuJoCo's float64
integration state (`mjSTATE_INTEGRATION`: time, qpos, qvel, act, warm start, ctrl, applied forces,
mocap) viewed as uint32 (JAX runs in float32), so the physics is MuJoCo's own, bit for bit.

Why: on the H100 one MJX physics step costs about 3 ms at batch 1, the latency of its solver's loops
(BUILD_NOTES.md "GPU, session 4"), while a training run of 1 to 5 seeds steps batches of 1 to 5; MuJoCo's
C step of these models takes microseconds. The price is one device-host round trip per control step and
a host loop over the batch, so it suits small batches.
"""
from __future__ import annotations

import mujoco
import numpy as np

import jax
import jax.numpy as jnp

# mjData fields the renderer, rewards and observations read; refreshed (as float32) after every step.
# The others keep their reset values: the float64 state in EnvState.host is the physics state.
FIELDS = ('time', 'qpos', 'qvel', 'xpos', 'xmat', 'geom_xpos', 'geom_xmat', 'cam_xpos', 'cam_xmat',
          'site_xpos', 'site_xmat', 'subtree_com', 'sensordata', 'mocap_pos')
SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# Warnings after which MuJoCo's C step resets the state itself (dm_control raises PhysicsError instead).
_BAD = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC)


class HostPhysics:
  """dm_control's legacy `physics.step(n)` on batches of float64 integration states, on the host."""

  def __init__(self, mj_model: mujoco.MjModel, n_sub_steps: int, field_shapes: dict):
    """field_shapes: FIELDS -> the shape of that field in one env's mjx.Data (e.g. xmat (nbody, 3, 3))."""
    self.model = mj_model
    self.data = mujoco.MjData(mj_model)
    self.n = n_sub_steps
    self.state_size = mujoco.mj_stateSize(mj_model, SPEC)
    self.field_shapes = {f: tuple(field_shapes[f]) for f in FIELDS}

  def step(self, state: np.ndarray, ctrl: np.ndarray, repeats: int = 1) -> tuple[np.ndarray, dict]:
    """`repeats` control steps with the same ctrl.

    Args:
      state: (..., S) float64 integration states.
      ctrl: (..., nu) controls.
      repeats: control steps (dm_control `physics.step(n_sub_steps)` calls), e.g. the action repeat.
    Returns:
      (..., S) states after the last step and {field: (..., repeats, *shape) float32} after each step.
      A world whose state is not finite, or whose step raised one of MuJoCo's bad-state warnings (after
      which MuJoCo resets it), gets a NaN state and NaN fields from then on: it stays NaN, as under MJX,
      and the env marks it invalid.
    """
    m, d = self.model, self.data
    lead = state.shape[:-1]
    state = np.ascontiguousarray(state, np.float64).reshape(-1, self.state_size)
    ctrl = np.asarray(ctrl, np.float64).reshape(state.shape[0], -1)
    out = np.empty_like(state)
    fields = {f: np.full((state.shape[0], repeats) + s, np.nan, np.float32)
              for f, s in self.field_shapes.items()}
    for i in range(state.shape[0]):
      out[i] = np.nan
      if not np.all(np.isfinite(state[i])):
        continue
      mujoco.mj_setState(m, d, state[i], SPEC)
      d.ctrl[:] = ctrl[i]
      for w in _BAD:
        d.warning[int(w)].number = 0
      mujoco.mj_step1(m, d)  # the derived fields dm_control holds between steps (deterministic)
      for r in range(repeats):
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:  # dm_control's legacy physics.step
          mujoco.mj_step2(m, d)
          if self.n > 1:
            mujoco.mj_step(m, d, self.n - 1)
        else:
          mujoco.mj_step(m, d, self.n)
        mujoco.mj_step1(m, d)
        if any(d.warning[int(w)].number for w in _BAD):
          break
        for f in FIELDS:
          fields[f][i, r] = np.reshape(getattr(d, f), self.field_shapes[f])
      else:
        mujoco.mj_getState(m, d, out[i], SPEC)
    return out.reshape(lead + (-1,)), {f: v.reshape(lead + v.shape[1:]) for f, v in fields.items()}

  def initial_state(self, qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray, mocap_pos: np.ndarray,
                    mocap_quat: np.ndarray) -> np.ndarray:
    """(..., S) float64 integration states of forwarded reset poses (time 0, ctrl 0, no warm start)."""
    m, d = self.model, self.data
    lead = qpos.shape[:-1]
    worlds = int(np.prod(lead, dtype=int))
    flat = lambda x, size: np.asarray(x, np.float64).reshape((worlds, size))
    qpos, qvel, act = flat(qpos, m.nq), flat(qvel, m.nv), flat(act, m.na)
    mocap_pos, mocap_quat = flat(mocap_pos, 3 * m.nmocap), flat(mocap_quat, 4 * m.nmocap)
    out = np.empty((qpos.shape[0], self.state_size))
    for i in range(qpos.shape[0]):
      mujoco.mj_resetData(m, d)
      d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
      if m.na:
        d.act[:] = act[i]
      if m.nmocap:
        d.mocap_pos[:] = mocap_pos[i].reshape(-1, 3)
        d.mocap_quat[:] = mocap_quat[i].reshape(-1, 4)
      mujoco.mj_getState(m, d, out[i], SPEC)
    return out.reshape(lead + (-1,))

  # ---------------------------------------------------------------- jittable, one env (vmap for more)
  def jax_initial_state(self, d) -> jax.Array:
    """(2S,) uint32: the float64 integration state of one env's mjx.Data `d` (after reset)."""
    shape = jax.ShapeDtypeStruct((2 * self.state_size,), jnp.uint32)

    def host(qpos, qvel, act, mocap_pos, mocap_quat):
      state = self.initial_state(np.asarray(qpos), np.asarray(qvel), np.asarray(act),
                                 np.asarray(mocap_pos), np.asarray(mocap_quat))
      return np.ascontiguousarray(state).view(np.uint32)

    return jax.pure_callback(host, shape, d.qpos, d.qvel, d.act, d.mocap_pos.reshape(-1),
                             d.mocap_quat.reshape(-1), vmap_method='broadcast_all')

  def jax_step(self, bits: jax.Array, d, repeats: int = 1):
    """`repeats` control steps of one env (jittable; vmap for a batch).

    Args:
      bits: (2S,) uint32, the float64 state.
      d: the env's mjx.Data with ctrl set.
      repeats: control steps, in one device-host round trip.
    Returns:
      (bits, fields): the state after the last step and {field: (repeats, *shape) float32}.
    """
    shapes = (jax.ShapeDtypeStruct(bits.shape, jnp.uint32),
              {f: jax.ShapeDtypeStruct((repeats,) + s, jnp.float32) for f, s in self.field_shapes.items()})

    def host(bits, ctrl):
      state, fields = self.step(np.ascontiguousarray(bits).view(np.float64), np.asarray(ctrl), repeats)
      return np.ascontiguousarray(state).view(np.uint32), fields

    return jax.pure_callback(host, shapes, bits, d.ctrl, vmap_method='broadcast_all')
