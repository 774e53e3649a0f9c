"""DRACO 3 model facts, MJX-vs-C parity, measurements vs independent references, PD standing in MJX."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_draco import robot


def _random_state(m, seed):
  rng = np.random.default_rng(seed)
  d = mujoco.MjData(m)
  d.qpos[:] = robot.nominal_qpos(m)
  d.qpos[7:] += rng.normal(0.0, 0.15, m.nq - 7)
  d.qpos[3:7] = rng.normal(size=4)
  d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
  d.qvel[:] = rng.normal(0.0, 0.5, m.nv)
  mujoco.mj_forward(m, d)
  return d


@pytest.fixture(scope="module")
def forward(draco):
  _, _, mx = draco
  return jax.jit(mjx.forward)


def test_model_facts(draco):
  m, idx, _ = draco
  assert abs(m.body_subtreemass[1] - 39.15) <= 0.01
  assert (m.nq, m.nv, m.nu) == (34, 33, 25)
  # The proximal knee joints carry no motor; the distal ones do.
  driven = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in m.actuator_trnid[:, 0]}
  assert "l_knee_fe_jp" not in driven and "l_knee_fe_jd" in driven
  assert m.neq == 2 and all(m.eq_type == mujoco.mjtEq.mjEQ_JOINT)
  # Only the two soles collide, through explicit pairs with the floor.
  assert (m.geom_contype == 0).all() and (m.geom_conaffinity == 0).all() and m.npair == 2
  sole = m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "l_foot")]
  np.testing.assert_allclose(2 * sole[:2], [0.22, 0.092], atol=1e-3)
  assert m.opt.timestep == pytest.approx(0.00175)
  # Reduced coordinates: T maps 31 velocities to 33 and satisfies the rolling-knee coupling.
  T = idx.reduced_T
  assert T.shape == (33, 31)
  nu = np.random.default_rng(0).normal(size=31)
  qd = T @ nu
  np.testing.assert_allclose(qd[idx.knee_jp_dof], qd[idx.knee_jd_dof])


def test_mass_adr_rebuilds_the_dense_inertia(draco):
  """idx.mass_adr (what robot.full_m gathers MuJoCo Warp's sparse M through) turns C MuJoCo's sparse M of a random
  state into the dense matrix of mj_fullM exactly, and covers every structural nonzero (both triangles)."""
  m, idx, _ = draco
  d = _random_state(m, 7)
  dense = np.where(idx.mass_adr >= 0, d.M[np.maximum(idx.mass_adr, 0)], 0.0)
  want = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, want)
  np.testing.assert_array_equal(dense, want)
  assert (idx.mass_adr >= 0).sum() == 2 * m.nM - m.nv  # the lower triangle mirrored, the diagonal once
  assert np.count_nonzero(want) > 2 * m.nv  # couplings beyond the diagonal are in it


def test_nominal_pose(draco):
  m, idx, _ = draco
  d = mujoco.MjData(m)
  d.qpos[:] = robot.nominal_qpos(m)
  mujoco.mj_forward(m, d)
  soles = d.site_xpos[idx.foot_site]
  np.testing.assert_allclose(soles[:, 2], 0.0, atol=1e-9)
  assert d.subtree_com[1][2] - soles[0, 2] == pytest.approx(0.69, abs=0.005)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mjx_dynamics_match_c(draco, forward, seed):
  m, idx, mx = draco
  d = _random_state(m, seed)
  dx = forward(mx, mjx.put_data(m, d))
  M = np.zeros((m.nv, m.nv))
  mujoco.mj_fullM(m, d, M)
  Mx = np.asarray(mjx.full_m(mx, dx))
  np.testing.assert_allclose(Mx, M, atol=2e-5 * np.abs(M).max())
  np.testing.assert_allclose(np.asarray(dx.qfrc_bias), d.qfrc_bias, atol=1e-3 * max(1.0, np.abs(d.qfrc_bias).max()))
  for b in (idx.foot_body[0], idx.foot_body[1], idx.torso_body):
    point = d.xipos[b]
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jp, jr, point, b)
    jpx, jrx = mjx.jac(mx, dx, jnp.asarray(point, dtype=jnp.float32), b)
    np.testing.assert_allclose(np.asarray(jpx).T, jp, atol=1e-5)
    np.testing.assert_allclose(np.asarray(jrx).T, jr, atol=1e-5)


def test_measurements_match_c_and_finite_differences(draco, forward):
  m, idx, mx = draco
  d = _random_state(m, 3)
  mujoco.mj_subtreeVel(m, d)
  dx = forward(mx, mjx.put_data(m, d))
  np.testing.assert_allclose(np.asarray(robot.com(mx, dx)), d.subtree_com[1], atol=5e-7)  # measured 1.1e-7
  np.testing.assert_allclose(np.asarray(robot.com_vel(mx, dx)), d.subtree_linvel[1], atol=3e-7)  # 4.9e-8
  np.testing.assert_allclose(np.asarray(robot.centroidal_momentum(mx, dx)), d.subtree_angmom[1], atol=2e-6)  # 3.5e-7

  # CoM velocity against a central finite difference of the CoM position along qvel.
  h = 1e-6
  def com_at(sign):
    d2 = mujoco.MjData(m)
    d2.qpos[:] = d.qpos
    mujoco.mj_integratePos(m, d2.qpos, d.qvel, sign * h)
    mujoco.mj_kinematics(m, d2)
    mujoco.mj_comPos(m, d2)
    return d2.subtree_com[1].copy()
  vc_fd = (com_at(1) - com_at(-1)) / (2 * h)
  np.testing.assert_allclose(np.asarray(robot.com_vel(mx, dx)), vc_fd, atol=3e-7)  # measured 4.9e-8

  # Momentum about a point: L_p = sum_b [spin_b + m_b (x_b - p) x v_b], built here from C MuJoCo's
  # per-body quantities and finite-difference body velocities (independent of robot.py's formula).
  p = np.array([0.1, -0.2, 0.0])
  def xipos_at(sign):
    d2 = mujoco.MjData(m)
    d2.qpos[:] = d.qpos
    mujoco.mj_integratePos(m, d2.qpos, d.qvel, sign * h)
    mujoco.mj_kinematics(m, d2)
    return d2.xipos.copy()
  vb = (xipos_at(1) - xipos_at(-1)) / (2 * h)
  L_ref = np.zeros(3)
  for b in range(1, m.nbody):
    R = d.ximat[b].reshape(3, 3)
    w = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, w, 0)
    L_ref += R @ (m.body_inertia[b] * (R.T @ w[:3])) + m.body_mass[b] * np.cross(d.xipos[b] - p, vb[b])
  L = np.asarray(robot.momentum_about(mx, dx, jnp.asarray(p, dtype=jnp.float32)))
  np.testing.assert_allclose(L, L_ref, atol=1e-5)  # measured 2.3e-6 (|L| 9.6)


def test_alip_state_and_euler(draco, forward):
  m, idx, mx = draco
  q = robot.nominal_qpos(m, yaw=0.7)
  d = mujoco.MjData(m)
  d.qpos[:] = q
  d.qvel[0] = 0.3  # base moving along world x
  mujoco.mj_forward(m, d)
  dx = forward(mx, mjx.put_data(m, d))
  np.testing.assert_allclose(np.asarray(robot.torso_euler(idx, dx)), [0.0, 0.0, 0.7], atol=1e-6)  # 1.2e-8
  p_st = d.site_xpos[idx.foot_site[1]]
  x4, extra = robot.alip_state(mx, dx, jnp.asarray(p_st, jnp.float32), jnp.float32(0.7), z_h=0.69)
  Rz = np.array([[np.cos(0.7), -np.sin(0.7), 0], [np.sin(0.7), np.cos(0.7), 0], [0, 0, 1]])
  r = Rz.T @ (d.subtree_com[1] - p_st)
  np.testing.assert_allclose(np.asarray(x4[:2]), r[:2], atol=1e-6)  # measured 5e-9
  assert float(extra[0]) == pytest.approx(r[2], abs=5e-7)  # measured 6.8e-8
  # Pure translation at 0.3 m/s along world x: L_y ~ m z_H v_x' in the rotated frame.
  v = Rz.T @ np.array([0.3, 0, 0])
  assert float(x4[3]) == pytest.approx(m.body_subtreemass[1] * 0.69 * v[0], rel=3e-6)  # measured 3.5e-7
  assert float(x4[2]) == pytest.approx(-m.body_subtreemass[1] * 0.69 * v[1], rel=3e-6)  # 1.8e-7


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_torso_euler_generic_orientation(draco, forward, seed):
  """Torso (roll, pitch, yaw) at random base orientations vs scipy's ZYX decomposition of C MuJoCo's frame."""
  from scipy.spatial.transform import Rotation  # pylint: disable=import-outside-toplevel

  m, idx, mx = draco
  d = _random_state(m, seed)
  dx = forward(mx, mjx.put_data(m, d))
  ref = Rotation.from_matrix(d.site_xmat[idx.torso_site].reshape(3, 3)).as_euler("ZYX")[::-1]
  assert np.abs(ref[:2]).min() > 0.3  # roll and pitch far from zero
  np.testing.assert_allclose(np.asarray(robot.torso_euler(idx, dx)), ref, atol=1e-6)  # measured 1.2e-7


@pytest.mark.slow
def test_pd_stands_two_seconds_in_mjx(draco):
  """Joint PD at the nominal crouch: stands 2 s in MJX, both knee equalities hold to 1e-4 rad."""
  m, idx, mx = draco
  q = robot.nominal_qpos(m)
  kp, kd = robot.pd_gains(idx)
  dx = robot.make_data(m, mx, q)

  def body(d, _):
    d = d.replace(ctrl=robot.joint_pd(idx, d, jnp.asarray(q), kp, kd))
    d = mjx.step(mx, d)
    return d, (robot.com(mx, d), robot.knee_error(idx, d), robot.foot_contacts(idx, d))

  steps = int(round(2.0 / m.opt.timestep))
  d, (c, ke, contact) = jax.jit(lambda d: jax.lax.scan(body, d, None, length=steps))(dx)
  c, ke, contact = np.asarray(c), np.asarray(ke), np.asarray(contact)
  assert np.isfinite(c).all()
  assert c[:, 2].min() > 0.6, "CoM dropped: the robot fell"
  assert np.abs(c[-1, :2] - c[0, :2]).max() < 0.05
  assert np.abs(ke).max() < 1e-4, f"knee equality error {np.abs(ke).max():.2e} rad"
  assert contact[-100:].all(), "both soles should stay on the floor"
