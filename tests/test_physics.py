"""robot.physics_step: the same trajectory as mjx.step, with kinematics fresh for the new state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjx_draco import robot


@pytest.mark.slow
def test_physics_step_matches_mjx_step_and_is_fresh(draco):
  m, idx, mx = draco
  q0 = robot.nominal_qpos(m)
  d0 = robot.make_data(m, mx, q0)
  kp, kd = robot.pd_gains(idx)
  q_des = jnp.asarray(q0)
  # A torque pattern that makes the robot move (so that a one-step lag is visible).
  bias = 20.0 * jnp.sin(jnp.arange(idx.nu, dtype=jnp.float32))

  def run(step):
    def body(d, _):
      d = d.replace(ctrl=robot.joint_pd(idx, d, q_des, kp, kd) + bias)
      return step(mx, d), None
    return jax.lax.scan(body, d0, None, length=40)[0]

  a, b = jax.jit(lambda: (run(mjx.step), run(robot.physics_step)))()
  # Same operations in the same order: the trajectories agree to float32 rounding.
  np.testing.assert_allclose(np.asarray(b.qpos), np.asarray(a.qpos), atol=1e-6)
  np.testing.assert_allclose(np.asarray(b.qvel), np.asarray(a.qvel), atol=2e-5)
  fresh = jax.jit(mjx.forward)(mx, b)
  for name in ("xpos", "site_xpos", "cdof", "subtree_com"):
    err_split = np.abs(np.asarray(getattr(b, name)) - np.asarray(getattr(fresh, name))).max()
    err_step = np.abs(np.asarray(getattr(a, name)) - np.asarray(getattr(fresh, name))).max()
    assert err_split < 1e-5, (name, err_split)
    assert err_step > 20 * max(err_split, 1e-6), (name, err_step, err_split)  # mjx.step lags a step
  np.testing.assert_allclose(np.asarray(mjx.full_m(mx, b)), np.asarray(mjx.full_m(mx, fresh)), atol=1e-4)
  np.testing.assert_allclose(np.asarray(b.qfrc_bias), np.asarray(fresh.qfrc_bias), atol=1e-3)


@pytest.mark.slow
def test_delayed_step_reads_the_state_it_started_from_and_fresh_step_catches_up(draco):
  """ControllerConfig.delayed_sensing's two steps: step_delayed's view is a consistent state (its kinematics, inertia
  and bias are mjx.forward's at its own qpos/qvel: the state the step started from), while the data it steps on
  lag theirs; step_fresh, from such lagging data, moves as mjx.step does and returns the new state's own kinematics."""
  m, idx, mx = draco
  q0 = robot.nominal_qpos(m)
  d0 = robot.make_data(m, mx, q0)
  kp, kd = robot.pd_gains(idx)
  bias = 20.0 * jnp.sin(jnp.arange(idx.nu, dtype=jnp.float32))

  def run():
    def body(d, _):
      d = d.replace(ctrl=robot.joint_pd(idx, d, jnp.asarray(q0), kp, kd) + bias)
      return robot.step_delayed(mx, d)[0], None
    d = jax.lax.scan(body, d0, None, length=30)[0]  # moving, kinematics lagging
    nxt, view = robot.step_delayed(mx, d)
    return d, nxt, view, robot.step_fresh(mx, d), mjx.step(mx, d)

  d, nxt, view, fr, ref = jax.jit(run)()
  fwd = jax.jit(mjx.forward)
  f_view, f_nxt, f_fr = fwd(mx, view), fwd(mx, nxt), fwd(mx, fr)
  np.testing.assert_array_equal(np.asarray(view.qpos), np.asarray(d.qpos))  # one tick late
  for name in ("xpos", "site_xpos", "cdof", "subtree_com"):
    err_view = np.abs(np.asarray(getattr(view, name)) - np.asarray(getattr(f_view, name))).max()
    err_lag = np.abs(np.asarray(getattr(nxt, name)) - np.asarray(getattr(f_nxt, name))).max()
    err_fr = np.abs(np.asarray(getattr(fr, name)) - np.asarray(getattr(f_fr, name))).max()
    assert err_view < 1e-5 and err_fr < 1e-5, (name, err_view, err_fr)
    assert err_lag > 20 * max(err_view, 1e-6), (name, err_lag, err_view)
  np.testing.assert_allclose(np.asarray(mjx.full_m(mx, view)), np.asarray(mjx.full_m(mx, f_view)), atol=1e-4)
  np.testing.assert_allclose(np.asarray(view.qfrc_bias), np.asarray(f_view.qfrc_bias), atol=1e-3)
  np.testing.assert_allclose(np.asarray(fr.qpos), np.asarray(ref.qpos), atol=1e-6)
  np.testing.assert_allclose(np.asarray(fr.qvel), np.asarray(ref.qvel), atol=2e-5)
