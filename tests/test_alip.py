"""Unit tests of the ALIP model (closed-form flow, orbit, one-step-ahead, yaw)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from mjx_draco import alip, geometry, mpc

P = alip.AlipParams()


def test_params_defaults():
  assert P.mass == pytest.approx(39.15342)
  assert P.omega == pytest.approx(3.771, abs=1e-3)
  assert P.k == pytest.approx(101.9, abs=0.1)


@pytest.mark.parametrize("t", [0.0, 0.05, 0.1375, 0.275, 0.6])
def test_expm_matches_scipy(t):
  a = np.asarray(alip.a_matrix(P), np.float64)
  ref = scipy.linalg.expm(a * t)
  got32 = np.asarray(alip.expm_a(P, t))
  np.testing.assert_allclose(got32, ref, rtol=2e-6, atol=1e-6 * np.abs(ref).max())
  with jax.enable_x64(True):
    a64 = np.asarray(jnp.asarray(alip.a_matrix(P), jnp.float64))
    got64 = np.asarray(alip.expm_a(P, jnp.float64(t)))
  np.testing.assert_allclose(got64, scipy.linalg.expm(a64 * t), rtol=1e-12,
                             atol=1e-12 * np.abs(ref).max())


def test_impact_and_flow():
  x = jnp.array([0.05, -0.02, 3.0, 10.0])
  xp = alip.impact(x, jnp.array([0.2, 0.1]))
  np.testing.assert_allclose(xp, [-0.15, -0.12, 3.0, 10.0], atol=1e-6)
  np.testing.assert_allclose(alip.impact(x, jnp.array([0.2, 0.1])),
                             x + alip.b_matrix() @ jnp.array([0.2, 0.1]), atol=1e-7)
  # Semigroup property of the flow.
  np.testing.assert_allclose(alip.flow(P, alip.flow(P, x, 0.1), 0.15),
                             alip.flow(P, x, 0.25), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("sigma0", [1.0, -1.0])
@pytest.mark.parametrize("ly_des", [-20.0, 0.0, 12.0, 25.0])
def test_periodic_orbit_closes(sigma0, ly_des):
  with jax.enable_x64(True):
    e0 = alip.desired_end_state(P, 0, sigma0, ly_des)  # end of the current step
    x = e0
    for n in (1, 2):
      u = alip.one_step_ahead(P, x, 0.0, alip.stance_sign(sigma0, n - 1),
                              ly_des, clip=False)
      s_prev = float(alip.stance_sign(sigma0, n - 1))
      # Orbit footstep: stride 2 x_c^des, lateral step width W toward the swing side.
      np.testing.assert_allclose(u, [2 * alip.xc_des(P, ly_des), s_prev * P.width],
                                 atol=1e-10)
      x = alip.step_to_step(P, x, u)
      np.testing.assert_allclose(x, alip.desired_end_state(P, n, sigma0, ly_des),
                                 atol=1e-9)
    np.testing.assert_allclose(x, e0, atol=1e-9)  # back to the start after 2 steps
  # Sign convention: right stance ends with the CoM left of the foot, moving left.
  e = alip.desired_end_state(P, 0, 1.0, 0.0)
  assert e[1] > 0 and e[2] < 0


def test_orbit_numbers():
  # Step-average speed 0.919 v_x^des (docs/REFERENCE.md §1.5).
  ly = 20.0
  v_end = ly / P.mzh
  v_avg = 2 * float(alip.xc_des(P, ly)) / P.t_s
  assert v_avg / v_end == pytest.approx(0.919, abs=1e-3)
  assert alip.ly_from_speed(P, v_end) == pytest.approx(ly, rel=1e-6)
  assert alip.lx_offset_from_speed(P, 0.3) == pytest.approx(-0.3 * P.mzh, rel=1e-6)


def test_one_step_ahead_equals_unconstrained_1step_mpc():
  cfg = mpc.MpcConfig(n_s=1, qf_diag=(0.0, 0.0, 1.0, 1.0), soft_weight=None)
  mats = mpc.build_matrices(cfg)
  rng = np.random.default_rng(0)
  inp = mpc.sample_inputs(rng, 50, cfg)
  with jax.enable_x64(True):
    for i in range(50):
      x, t_r, s0 = inp["x_cm"][i], inp["t_r"][i], inp["sigma0"][i]
      ly, lxo = inp["ly_des"][i], inp["lx_offset"][i]
      x_hat = mpc._expm_np(P, t_r) @ x  # pylint: disable=protected-access
      e_des = np.asarray(alip.desired_end_state(P, 1, s0, ly, lxo))
      q = 2 * mats.gam_e.T @ (mats.qbar * (mats.phi_e @ x_hat - e_des))
      u_mpc = np.linalg.solve(mats.H, -q)
      u_osa = np.asarray(alip.one_step_ahead(P, x, t_r, s0, ly, lxo, clip=False))
      np.testing.assert_allclose(u_osa, u_mpc, atol=1e-10, rtol=1e-9)


def test_one_step_ahead_clip_to_foot_box():
  x = jnp.array([0.3, 0.0, 0.0, 60.0])  # far too fast: stride clipped
  u = alip.one_step_ahead(P, x, 0.1, 1.0, 0.0)
  assert float(u[0]) == pytest.approx(alip.U_X_MAX)
  assert alip.U_Y_MIN - 1e-7 <= float(u[1]) <= alip.U_Y_MAX + 1e-7
  # Left stance: lateral placement must be to the right (negative), no cross-over.
  u = alip.clip_to_foot_box(jnp.array([0.0, 0.3]), -1.0)
  np.testing.assert_allclose(u, [0.0, -alip.U_Y_MIN], atol=1e-7)
  u = alip.clip_to_foot_box(jnp.array([-0.4, -0.7]), -1.0)
  np.testing.assert_allclose(u, [-alip.U_X_MAX, -alip.U_Y_MAX], atol=1e-7)


def test_yaw_and_rotation():
  gamma = alip.yaw_per_step(P, 1.27)
  assert float(gamma) == pytest.approx(0.349, abs=1e-3)  # 20 deg / step
  r = alip.mpc_rotation(P, 0.3, 1.27)
  np.testing.assert_allclose(r, geometry.rot_z(0.3 + 1.27 * P.t_s), atol=1e-7)
  np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
  np.testing.assert_allclose(geometry.rot_z(np.pi / 2) @ jnp.array([1.0, 0, 0]),
                             [0, 1, 0], atol=1e-6)


def test_turning_guard():
  p_st = jnp.array([1.0, 2.0, 0.0])
  yaw = 0.5
  r = geometry.rot_z(yaw)
  # Right stance (sigma=+1): target too far right in the stance-foot frame.
  tgt = p_st + r @ jnp.array([0.1, 0.02, 0.0])
  g = alip.turning_guard(tgt, p_st, yaw, 1.0)
  np.testing.assert_allclose(r.T @ (g - p_st), [0.1, alip.U_Y_MIN, 0.0], atol=1e-6)
  # A safe target is unchanged; inactive guard is identity.
  ok = p_st + r @ jnp.array([0.1, 0.2, 0.0])
  np.testing.assert_allclose(alip.turning_guard(ok, p_st, yaw, 1.0), ok, atol=1e-6)
  np.testing.assert_allclose(alip.turning_guard(tgt, p_st, yaw, 1.0, active=False),
                             tgt, atol=0)
  # Left stance mirrors it.
  tgt = p_st + r @ jnp.array([0.0, -0.01, 0.0])
  g = alip.turning_guard(tgt, p_st, yaw, -1.0)
  np.testing.assert_allclose(r.T @ (g - p_st), [0.0, -alip.U_Y_MIN, 0.0], atol=1e-6)
  # ... and leaves a safe left-stance target (well to the right) alone.
  ok = p_st + r @ jnp.array([0.05, -0.3, 0.0])
  np.testing.assert_allclose(alip.turning_guard(ok, p_st, yaw, -1.0), ok, atol=1e-6)
