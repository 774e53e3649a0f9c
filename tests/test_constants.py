"""Documented numbers of the paper, the authors' rpc code and the robot, pinned as literals.

Tests that compute expected values from the same config cannot notice a changed constant; these
compare the defaults against the numbers in the documents, each with its source:
  [R] docs/REFERENCE.md (section: the paper's and the authors' numbers), [M] docs/MODEL.md (this project's
  model), [rpc] config/draco/pnc.yaml of the authors' code as quoted in [R].
"""

import math

import mujoco
import numpy as np
import pytest

from mjx_draco import alip, controller, mpc, swing, wbc

P = alip.AlipParams()
MPC = mpc.MpcConfig()
CTRL = controller.ControllerConfig()
WBC = wbc.WbcConfig()
SWING = swing.SwingConfig()


def test_alip_model_constants():
  assert P.t_s == 0.275  # [R 0], [rpc] alip_mpc_walking Ts
  assert P.z_h == 0.69  # [R 0] zH
  assert P.mass == pytest.approx(39.15342, abs=1e-9)  # [R 0] total_mass
  assert P.g == 9.81  # [R 0]
  assert P.width == 0.1  # [R 0] leg_width W
  # Derived numbers as printed in [R 0], [R 1.3] and [R 1.5]:
  assert P.omega == pytest.approx(3.771, abs=5e-4)  # sqrt(g / z_H)
  assert P.mzh == pytest.approx(27.02, abs=5e-3)  # m z_H [kg m]
  assert P.omega * P.t_s == pytest.approx(1.037, abs=5e-4)
  assert P.k == pytest.approx(101.9, abs=0.05)  # m z_H omega
  ratio = math.tanh(P.omega * P.t_s / 2) / (P.omega * P.t_s / 2)
  assert ratio == pytest.approx(0.919, abs=5e-4)  # step-average / end-of-step speed


def test_foot_box_and_state_box():
  # [R 2.1]: ufp_x_max 0.5 used as +-0.25, ufp_y_min 0.09, ufp_y_max 0.5.
  assert (alip.U_X_MAX, alip.U_Y_MIN, alip.U_Y_MAX) == (0.25, 0.09, 0.5)
  assert (MPC.u_x_max, MPC.u_y_min, MPC.u_y_max) == (0.25, 0.09, 0.5)
  # Kinematic box |x_c| <= u_x_max / 2 = 0.125, |y_c| <= y_mech_max 0.15 [R 2.1].
  assert (MPC.x_kin, MPC.y_kin) == (0.125, 0.15)
  assert MPC.mu_y == 0.6  # [R 2.1] mu_y 0.6 in both codes
  assert MPC.mu_x == 0.3  # project choice (comment in mpc.MpcConfig; rpc 0.2)


def test_mpc_horizon_weights_and_solver():
  assert (MPC.n_s, MPC.n_dt) == (4, 2)  # [R 0] step_horizon 4, intervals 2
  assert MPC.n_var == 8 and MPC.n_state_rows == 24  # [R 2.2] table: n 8, m 24 + 8
  assert MPC.q_diag == (1.0, 1.0, 1.0, 1.0)  # [R 2.1] running Q = I
  # [R 2.2] for Q = I, Q_f = 10 I: eig(H) in [1.5e3, 2.4e8] for N_s = 4. (rpc's q_term is
  # 10, 10, 10.1, 10.1 [R 2.1]; the project uses 10 I.)
  assert MPC.qf_diag == (10.0, 10.0, 10.0, 10.0)
  ev = np.linalg.eigvalsh(mpc.build_matrices(MPC).H)
  assert ev.min() == pytest.approx(1.5e3, rel=0.05) and ev.max() == pytest.approx(2.4e8, rel=0.05)
  # [R 3.2] default: 100 iterations, rho_bar = 1, alpha = 1.6; sigma 1e-6 [R 3.1].
  assert (MPC.iters, MPC.rho_bar, MPC.alpha, MPC.sigma) == (100, 1.0, 1.6, 1e-6)
  assert MPC.soft_weight == 1e5  # [R 2.3] default w = 1e5


def test_gait_timing_and_residual(draco):
  m, _, _ = draco
  assert m.opt.timestep == pytest.approx(0.00175, abs=1e-12)  # [R 0] servo_dt 1.75 ms
  assert CTRL.plan_every == 5  # [R 0] MPC_freq_ = 5 ticks: 8.75 ms, 114.3 Hz
  assert 1.0 / (CTRL.plan_every * m.opt.timestep) == pytest.approx(114.3, abs=0.05)
  assert CTRL.ds_ticks == 3  # [R 5.3] 3 control ticks of double support (alipIter = -3)
  assert (CTRL.fz_stance, CTRL.fz_double) == (600.0, 310.0)  # [R 4.4] F_z^max stance / DS
  assert CTRL.t_late == 0.05  # [R 5.3] forced switch at T_s + 0.05 s
  assert CTRL.residual_scale == (0.05, 0.05, 0.05)  # [R 6.3]: 5 cm, 5 cm, 0.05 rad
  assert SWING.apex == 0.05  # [R 5.1] swing_height 0.05 m
  assert SWING.T_s == 0.275  # the ALIP step time [R 0]
  assert SWING.freeze_frac == 0.2  # [R 5.2] freeze below 0.2 T_s
  assert SWING.v_max == 15.0  # [R 5.1] velocity clamp +-15 m/s


def test_wbc_contact_weights_and_gains():
  # Contact [R 4.4]: mu 0.4, half-length 0.08, half-width 0.04.
  assert (WBC.mu, WBC.foot_half_length, WBC.foot_half_width) == (0.4, 0.08, 0.04)
  # Task weights and gains [R 4.3] (alip_mpc_walking.task, sim_* gains).
  assert (WBC.w_com_z, WBC.kp_com_z, WBC.kd_com_z) == (9000.0, 1000.0, 50.0)
  assert WBC.w_torso == 7000.0
  assert WBC.kp_torso == (250.0, 250.0, 200.0) and WBC.kd_torso == (31.0, 31.0, 20.0)
  assert (WBC.w_stance_pos, WBC.w_stance_ori) == (9000.0, 7000.0)
  assert (WBC.w_swing_pos, WBC.w_swing_ori) == (8000.0, 6000.0)
  assert WBC.kp_foot_pos == (500.0, 500.0, 500.0) and WBC.kd_foot_pos == (25.0, 25.0, 100.0)
  assert (WBC.kp_foot_ori, WBC.kd_foot_ori) == (400.0, 40.0)
  assert WBC.w_upper == 500.0
  assert WBC.kp_upper == (100, 100, 100, 50, 40, 40, 100, 100, 100, 100, 50, 40, 40)
  assert WBC.kd_upper == (15, 15, 15, 7, 5, 5, 20, 15, 15, 15, 5, 4, 4)
  assert (WBC.w_com_xy, WBC.kp_com_xy, WBC.kd_com_xy) == (1000.0, 200.0, 10.0)  # [R 4.3] sim_weight
  assert WBC.lambda_qdd == 5e-6  # [R 4.3] lambda_qddot


# [R 4.5] URDF effort limits [N m] per actuated joint (arms, neck, legs); knee: [M] 2 x 81.7.
_EFFORT = {
    "neck_pitch": 8.8, "shoulder_fe": 18.0, "shoulder_aa": 18.0, "shoulder_ie": 18.0,
    "elbow_fe": 10.0, "wrist_ps": 12.0, "wrist_pitch": 8.8, "hip_ie": 44.0, "hip_aa": 56.0,
    "hip_fe": 59.6, "knee_fe_jd": 163.4, "ankle_fe": 44.0, "ankle_ie": 30.0,
}


def test_robot_mass_and_motor_limits(draco):
  m, _, _ = draco
  assert m.body_subtreemass[1] == pytest.approx(39.1534, abs=1e-3)  # [R 0], [M]: 39.15336 kg
  names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
  assert len(names) == 25  # [R 0] 25 torque motors
  for i, name in enumerate(names):
    joint = name[2:] if name[:2] in ("l_", "r_") else name
    np.testing.assert_allclose(m.actuator_ctrlrange[i], [-_EFFORT[joint], _EFFORT[joint]],
                               err_msg=name)


def test_qp_defaults_are_osqp():
  """[R 3.1]: OSQP's defaults alpha 1.6, sigma 1e-6 (and rho 0.1, the start of the adaptive rule)."""
  import inspect  # pylint: disable=import-outside-toplevel

  from mjx_draco import qp  # pylint: disable=import-outside-toplevel

  for fn in (qp.solve, qp.solve_factored):
    assert inspect.signature(fn).parameters["alpha"].default == 1.6
  for fn in (qp.solve, qp.factorize, qp.factorize_host):
    assert inspect.signature(fn).parameters["sigma"].default == 1e-6
  assert qp.RHO_INIT == 0.1 and qp.RHO_RANGE == (1e-6, 1e6) and qp.RHO_SEGMENT == 25


def test_task_ranges_and_reward_weights():
  """The MDP's numbers [R 6.4, 6.5]: command ranges, push magnitudes and the authors' reward weights and widths
  (the one documented departure: r_pi 20 times wider, [R 6.4])."""
  from mjx_draco import tasks

  t = tasks.TASKS
  assert t["forward"].vx == (-0.925, 0.925) and t["forward"].cmd_levels == 11 and t["forward"].cmd_change is None
  assert t["forward-changing"].vx == (-0.925, 0.925) and t["forward-changing"].cmd_change == (2.0, 5.0)
  assert t["lateral"].vy == (-0.83, 0.83) and t["turning"].yaw_rate == (-1.27, 1.27)
  assert t["push"].push and t["push"].vx == (-0.3, 0.3) and t["slope"].slope_deg == 11.5
  assert t["no-mpc"].prior == "none" and all(v.prior == "mpc" for k, v in t.items() if k != "no-mpc")
  assert tasks.PUSH_SHORT == (350.0, 0.0175) and tasks.PUSH_LONG == (35.0, 1.0)
  assert tasks.PERTURB == dict(cmd_onset=(0.0, 1.0), init_base_vel=0.1, init_yaw_rate=0.1, init_upper_q=0.1)
  hf = tasks.reward_config(t["forward"], "high")
  assert (hf.alive, hf.w_ly, hf.s_ly, hf.w_lx, hf.w_yaw, hf.s_yaw, hf.w_zh, hf.w_rp) == (0.3, 2.0, 0.1, 1.5, 1.0, 0.1,
                                                                                       1.0, 1.0)
  assert hf.s_lx == pytest.approx(math.sqrt(0.1))
  assert (hf.w_res_xy, hf.p_res_xy, hf.w_res_yaw, hf.p_res_yaw) == (1.0, 2.0, 3.0, 2.0)
  assert (hf.w_lx_sw, hf.s_lx_sw, hf.w_ly_sw, hf.s_ly_sw, hf.w_pi, hf.s_pi) == (0.01, 0.01, 0.005, 0.2, 0.04, 2.0)
  turn = tasks.reward_config(t["turning"], "high")
  assert (turn.alive, turn.w_yaw, turn.w_lx, turn.s_lx, turn.w_pi) == (2.0, 1.5, 0.6, 0.05, 0.1)
  assert turn.s_pi == pytest.approx(20.0 * math.sqrt(0.001))
  lf = tasks.reward_config(t["forward"], "low")
  assert (lf.w_ly, lf.w_lx, lf.w_lx_sym, lf.s_lx_sym, lf.w_res_xy, lf.p_res_xy, lf.w_res_yaw, lf.p_res_yaw) == (
      1.5, 0.0, 0.75, 0.01, 0.5, 1.0, 2.0, 1.0)
  assert (lf.w_lx_sw, lf.w_ly_sw, lf.w_pi) == (0.0, 0.0, 0.0)
  assert CTRL.residual_scale == (0.05, 0.05, 0.05) and CTRL.residual_box == "extended"  # [R 6.3]
