"""Closed-loop integration on CPU: the MPC+WBC baseline in MJX, and plan() on its own.

One compiled batched rollout covers in-place stepping, forward, lateral and turning walking and
sloped floors (commands and floors are per-env inputs); the low-frequency mode is a second
compile. The checks are of behaviour (speeds, which foot moves, where the stance foot is, how long
double support lasts), with bounds set from what the controller measurably does.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from eval import rollout
from mjx_draco import alip, controller, geometry, mpc, robot, swing

SECONDS = 5.5
DT = 0.00175  # control tick (MJCF timestep) [s], draco3-facts
T_S = 0.275  # step time [s] (rpc Ts)
DS_TICKS = 3  # double-support ticks of the paper's controller (rpc alipIter = -3)
T_LATE = 0.05

# env: (vx, vy, yaw_rate, slope deg, slope direction deg)
CASES = {
    "in place": (0.0, 0.0, 0.0, 0.0, 0.0),
    "forward": (0.3, 0.0, 0.0, 0.0, 0.0),
    "left": (0.0, 0.2, 0.0, 0.0, 0.0),
    "turn": (0.0, 0.0, 0.5, 0.0, 0.0),
    "uphill 10": (0.2, 0.0, 0.0, 10.0, 0.0),
    "downhill 10": (0.2, 0.0, 0.0, -10.0, 0.0),
    "lateral 10": (0.2, 0.0, 0.0, 10.0, 90.0),
}
NAMES = list(CASES)


def _slope(name):
  return rollout.floor_slope(*CASES[name][3:])


@pytest.fixture(scope="module")
def walk():
  """One compiled rollout, one env per case."""
  args = rollout.parse_args(["--envs", str(len(CASES)), "--seconds", str(SECONDS), "--stance", "right",
                             "--trace-envs", str(len(CASES))])
  n = int(np.ceil(SECONDS / (5 * DT)))
  cmds = np.stack([np.broadcast_to(np.array(c[:3], np.float32), (n, 3)) for c in CASES.values()])
  slopes = [c[3:] for c in CASES.values()]
  res, _, _ = rollout.rollout(args, cmds, slopes=slopes)
  return res


def _env(walk, name):
  return NAMES.index(name)


@pytest.mark.slow
def test_walks_and_tracks_commands(walk):
  assert not any(walk["fell"]), dict(zip(NAMES, walk["fell"]))
  assert min(walk["time_alive_s"]) >= SECONDS - 0.01
  vx, vy, wz = (np.array(walk[k]) for k in ("mean_vx", "mean_vy", "mean_yaw_rate"))
  print("\n" + "\n".join(f"{n}: vx {a:.3f} vy {b:.3f} wz {c:.3f}" for n, a, b, c in zip(NAMES, vx, vy, wz)))
  e = {n: i for i, n in enumerate(NAMES)}
  assert abs(vx[e["in place"]]) < 0.03 and abs(vy[e["in place"]]) < 0.03
  # Forward: the MPC's L_y target is an end-of-step velocity; the step average is about 0.9 of it.
  assert 0.24 <= vx[e["forward"]] <= 0.30, vx[e["forward"]]
  assert abs(vy[e["forward"]]) < 0.03
  assert 0.14 <= vy[e["left"]] <= 0.22, vy[e["left"]]  # measured 0.17 for 0.2
  assert abs(vx[e["left"]]) < 0.03
  assert 0.45 <= wz[e["turn"]] <= 0.6, wz[e["turn"]]  # measured 0.53 for 0.5
  for n in ("uphill 10", "downhill 10", "lateral 10"):
    assert 0.14 <= vx[e[n]] <= 0.21, (n, vx[e[n]])  # measured 0.17-0.18 for 0.2
  assert max(walk["qp_fallbacks"]) == 0


@pytest.mark.slow
def test_double_support_is_three_ticks(walk):
  """The paper's controller: 3 ticks of double support per step (was 4-8 when plans waited for a
  control-step boundary)."""
  for n, ds in zip(NAMES, walk["ds_ticks"]):
    assert len(ds) >= 10, (n, len(ds))
    assert set(ds) == {DS_TICKS}, (n, sorted(set(ds)))


@pytest.mark.slow
def test_step_timing(walk):
  for n, steps in zip(NAMES, walk["footsteps"]):
    t = np.array([s[0] for s in steps])
    dt = np.diff(t)
    # Touchdown is accepted after half the swing and forced at T_s + t_late, plus the double support.
    assert dt.min() >= 0.5 * T_S + DS_TICKS * DT - DT, (n, dt.min())
    assert dt.max() <= T_S + T_LATE + (DS_TICKS + 1) * DT, (n, dt.max())
    # Steady steps land by contact, within a few ticks of T_s (a late touchdown descends slowly).
    assert np.median(dt) <= T_S + (DS_TICKS + 6) * DT, (n, np.median(dt))


@pytest.mark.slow
def test_one_foot_moves_per_step_and_stance_foot_holds(walk):
  """Between touchdowns only the swing foot moves; the stance foot stays put (no slip); the foot
  that lands is the one that was swinging, on the side its stance sign says."""
  tr = walk["traces"]
  t = np.array(tr["t"])
  for e, n in enumerate(NAMES):
    feet = np.array(tr["feet"][e])  # (n_plan, 2, 3) [left, right]
    stance = np.array(tr["stance"][e])
    steps = walk["footsteps"][e]
    td = np.array([s[0] for s in steps])
    for k in range(1, len(td) - 1):
      w = (t > td[k] + 0.02) & (t < td[k + 1] - 0.01)  # single support of step k
      if w.sum() < 5:
        continue
      st = np.unique(stance[w])
      assert st.size == 1, (n, k, st)
      i_st = 1 if st[0] > 0 else 0
      side = steps[k][4]
      assert (i_st == 1) == (side == "right"), (n, k, side, st)
      drift = np.abs(feet[w, i_st] - feet[w][0, i_st]).max()
      assert drift < 0.004, (n, k, drift)
      if n != "in place" and n != "turn":
        travel = np.abs(feet[w, 1 - i_st, :2] - feet[w][0, 1 - i_st, :2]).max()
        assert travel > 0.02, (n, k, travel)


@pytest.mark.slow
def test_stance_foot_on_the_ground_and_com_height_on_slopes(walk):
  """On slopes the stance sole lies on the plane (it is only a stance foot after real contact), and
  the CoM is held z_H above the plane under it (docs/REFERENCE.md §2.5, §7)."""
  tr = walk["traces"]
  for n in ("forward", "uphill 10", "downhill 10", "lateral 10"):
    e = NAMES.index(n)
    kx, ky = _slope(n)
    feet = np.array(tr["feet"][e])
    stance = np.array(tr["stance"][e])
    t = np.array(tr["t"])
    w = t > 0.5
    i_st = np.where(stance[w] > 0, 1, 0)
    p = feet[w][np.arange(w.sum()), i_st]
    gap = p[:, 2] - (kx * p[:, 0] + ky * p[:, 1])
    print(f"\n{n}: stance sole above the plane: max {gap.max() * 1e3:.2f} mm, min {gap.min() * 1e3:.2f} mm")
    assert np.abs(gap).max() < 0.003, (n, gap.max(), gap.min())
    com = np.array(tr["com"][e])[w]
    h = com[:, 2] - (kx * com[:, 0] + ky * com[:, 1])
    print(f"{n}: CoM above the plane: mean {h.mean():.4f} m")
    assert abs(h.mean() - 0.69) < 0.005, (n, h.mean())


@pytest.mark.slow
def test_low_frequency_mode_plans_once_per_step():
  """--once-per-step: the target is fixed for the whole step, and the robot still walks."""
  args = rollout.parse_args(["--envs", "1", "--seconds", "4", "--vx", "0.3", "--stance", "right",
                             "--once-per-step"])
  res, _, _ = rollout.rollout(args)
  assert res["fell"] == [False]
  assert 0.2 <= res["mean_vx"][0] <= 0.32, res["mean_vx"]
  t = np.array(res["traces"]["t"])
  target = np.array(res["traces"]["target"][0])
  td = np.array([s[0] for s in res["footsteps"][0]])
  changes = 0
  for a, b in zip(td[:-1], td[1:]):
    w = (t > a + 0.02) & (t < b - 0.005)
    spread = np.abs(target[w] - target[w][0]).max()
    assert spread < 1e-6, spread
    changes += 1
  assert changes >= 8


@pytest.mark.slow
def test_balance_survives_push():
  """Stage 1: double-support balance for 3 s with a 20 N x 0.2 s forward push on the torso."""
  args = rollout.parse_args(["--stand", "--envs", "1", "--seconds", "3", "--push", "20,0.2,0,1.0"])
  res, _, _ = rollout.rollout(args)
  assert res["fell"] == [False] and res["steps"] == [0] and res["qp_fallbacks"] == [0]
  com = np.array(res["traces"]["com"][0])
  assert com[:, 2].min() > 0.66
  assert np.abs(com[-1, :2] - com[0, :2]).max() < 0.03, "the CoM should return over the feet"
  vel = np.array(res["traces"]["com_vel"][0])
  t = np.array(res["traces"]["t"])
  assert vel[(t > 1.0) & (t < 1.3), 0].max() > 0.01, "the push should be felt"


# ----------------------------------------------------------------------------- plan() alone


@pytest.fixture(scope="module")
def planner(draco):
  """A state in single support (right stance) at the nominal crouch, and a jitted plan()."""
  m, idx, mx = draco
  ctrl = controller.Controller(m, idx)
  d = robot.make_data(m, mx, robot.nominal_qpos(m))
  s = ctrl.init(mx, d, stance0=1.0)
  s = s._replace(walking=jnp.array(True), yaw_mpc=jnp.float32(0.3), yaw0=jnp.float32(0.3))
  cmd = controller.Command(jnp.float32(0.3), jnp.float32(0.0), jnp.float32(0.0))

  @jax.jit
  def plan(s, residual, t_step, vx=jnp.float32(0.3), vy=jnp.float32(0.0)):
    return ctrl.plan(mx, d, s._replace(t_step=t_step), cmd._replace(vx=vx, vy=vy), residual)

  @jax.jit
  def plan_none(s, action):
    return ctrl.plan(mx, d, s, cmd, action, prior="none")

  return ctrl, s, plan, plan_none


def test_residual_moves_the_footstep_in_the_mpc_frame(planner):
  ctrl, s, plan, _ = planner
  t = jnp.float32(0.1)
  base = plan(s, jnp.zeros(3), t)
  r = jnp.array([0.4, 0.6, -0.5])
  moved = plan(s, r, t)
  # 5 cm / 5 cm / 0.05 rad per unit action (rpc _normalise_action), in axes Rz(yaw_mpc = 0.3).
  c, sn = np.cos(0.3), np.sin(0.3)
  d_mpc = np.array([0.4 * 0.05, 0.6 * 0.05])
  expect = np.array([c * d_mpc[0] - sn * d_mpc[1], sn * d_mpc[0] + c * d_mpc[1]])
  np.testing.assert_allclose(np.asarray(moved.target[:2] - base.target[:2]), expect, atol=2e-6)
  np.testing.assert_allclose(float(moved.target_yaw - base.target_yaw), -0.5 * 0.05, atol=2e-6)
  np.testing.assert_allclose(np.asarray(moved.action - base.action), [0.02, 0.03, -0.025], atol=2e-6)
  # The swing follows the new target.
  np.testing.assert_allclose(np.asarray(moved.sw.target[:2]), np.asarray(moved.target[:2]), atol=1e-6)
  # A large residual counts as +-1 (5 cm).
  big = plan(s, jnp.array([100.0, -100.0, 0.0]), t)
  np.testing.assert_allclose(np.asarray(big.action[:2] - base.action[:2]), [0.05, -0.05], atol=2e-6)
  # Commanded 2 m/s to the left from right stance, the MPC puts the left foot 0.138 m to the left: an
  # inward residual of 5 cm would cross the foot box's inner edge sigma u_y >= 0.09 m (rpc ufp_y_min),
  # so it moves the foot by 4.8 cm only; an outward one moves it by the full 5 cm.
  lat = plan(s, jnp.zeros(3), t, jnp.float32(0.0), jnp.float32(2.0))
  inward = plan(s, jnp.array([0.0, -1.0, 0.0]), t, jnp.float32(0.0), jnp.float32(2.0))
  outward = plan(s, jnp.array([0.0, 1.0, 0.0]), t, jnp.float32(0.0), jnp.float32(2.0))
  assert 0.13 < float(lat.action[1]) < 0.14, float(lat.action[1])
  np.testing.assert_allclose(float(inward.action[1]), 0.09, atol=1e-6)
  np.testing.assert_allclose(float(outward.action[1] - lat.action[1]), 0.05, atol=2e-6)


def test_residual_lengthens_a_step_the_mpc_saturates(planner, draco):
  """Moving forward at 1.2 m/s under a 0.9 m/s command, the MPC footstep sits on its box edge u_x = 0.25 m:
  by default (residual_box "extended") a +x residual still lengthens the step by its full 5 cm; clipped
  back into the MPC's own box ("mpc") it has no effect."""
  _, s, _, _ = planner
  m, idx, mx = draco
  dx = mjx.make_data(m, impl="jax")
  qvel = jnp.zeros(m.nv).at[0].set(1.2)
  d = jax.jit(mjx.forward)(mx, dx.replace(qpos=jnp.asarray(robot.nominal_qpos(m), dx.qpos.dtype), qvel=qvel))
  cmd = controller.Command(jnp.float32(0.9), jnp.float32(0.0), jnp.float32(0.0))
  s = s._replace(t_step=jnp.float32(0.1), yaw_mpc=jnp.float32(0.0), yaw0=jnp.float32(0.0))
  plans = {}
  for box in ("extended", "mpc"):
    ctrl = controller.Controller(m, idx, controller.ControllerConfig(residual_box=box))
    plans[box] = jax.jit(lambda s, r, ctrl=ctrl: ctrl.plan(mx, d, s, cmd, r))
  base = plans["extended"](s, jnp.zeros(3))
  np.testing.assert_allclose(float(base.mpc_u[0]), 0.25, atol=1e-6)  # the MPC saturates
  np.testing.assert_allclose(float(base.action[0]), 0.25, atol=2e-6)
  np.testing.assert_allclose(float(plans["extended"](s, jnp.array([1.0, 0.0, 0.0])).action[0]), 0.30, atol=2e-6)
  np.testing.assert_allclose(float(plans["extended"](s, jnp.array([-1.0, 0.0, 0.0])).action[0]), 0.20, atol=2e-6)
  np.testing.assert_allclose(float(plans["mpc"](s, jnp.array([1.0, 0.0, 0.0])).action[0]), 0.25, atol=2e-6)
  with pytest.raises(ValueError, match="residual_box"):
    controller.ControllerConfig(residual_box="wide")


def test_t_extra_makes_the_mpc_expect_a_later_touchdown(planner, draco):
  """t_extra > 0: the MPC models each step as T_s + t_extra long (the touchdown lag and the double support the
  ALIP model leaves out), so moving forward it expects more momentum at the impact and puts the next foot
  further ahead, moving backward further behind; the swing keeps T_s. Its answer is that of an ALIP-MPC of step
  time T_s + t_extra built apart, asked at the remaining time T_s + t_extra - t_step."""
  ctrl0, s, _, _ = planner
  m, idx, mx = draco
  e, t = 0.03, 0.1
  ctrl = controller.Controller(m, idx, controller.ControllerConfig(t_extra=e))
  assert ctrl.cfg.swing_cfg.T_s == T_S and ctrl.cfg.t_s == T_S and ctrl.mpc.cfg.alip.t_s == pytest.approx(T_S + e)
  ref = mpc.make_mpc(dataclasses.replace(ctrl0.cfg.mpc_cfg, alip=alip.AlipParams(t_s=T_S + e)))
  s = s._replace(t_step=jnp.float32(t), yaw_mpc=jnp.float32(0.0), yaw0=jnp.float32(0.0))
  dx = mjx.make_data(m, impl="jax")
  q0 = jnp.asarray(robot.nominal_qpos(m), dx.qpos.dtype)

  @jax.jit
  def plans(v):
    d = mjx.forward(mx, dx.replace(qpos=q0, qvel=jnp.zeros(m.nv).at[0].set(v)))
    cmd = controller.Command(v, jnp.float32(0.0), jnp.float32(0.0))
    x4, _, p_st = ctrl0.alip_state(mx, d, s)
    want = ref.solve(x4, T_S + e - t, s.stance, alip.ly_from_speed(ctrl0.ap, v), 0.0, p_st=p_st, psi0=0.0)
    return ctrl0.plan(mx, d, s, cmd).mpc_u, ctrl.plan(mx, d, s, cmd).mpc_u, want.u_fp

  for v, sign in ((0.4, 1.0), (-0.4, -1.0)):
    base, later, want = (np.asarray(u) for u in plans(jnp.float32(v)))
    assert sign * (later[0] - base[0]) > 0.005, (v, base, later)
    np.testing.assert_allclose(later, want, atol=1e-5)
  for bad in (-0.01, T_S):
    with pytest.raises(ValueError, match="t_extra"):
      controller.ControllerConfig(t_extra=bad)


def test_t_extra_speed_shifts_the_remaining_time_with_the_forward_command(planner, draco):
  """t_extra_speed = (k, v0): above the command v0 the MPC is asked k (v_cmd - v0) later in the step (its model step
  unchanged), so moving at +0.4 m/s it expects more momentum and puts the foot further ahead; below v0 (here
  backward) nothing changes. Its answer equals the authors' MPC asked at T_s - t_step + k (v_cmd - v0)."""
  ctrl0, s, _, _ = planner
  m, idx, mx = draco
  k, v0, t = 0.1, 0.2, 0.1
  ctrl = controller.Controller(m, idx, controller.ControllerConfig(t_extra_speed=(k, v0)))
  assert ctrl.mpc.cfg.alip.t_s == pytest.approx(T_S)
  s = s._replace(t_step=jnp.float32(t), yaw_mpc=jnp.float32(0.0), yaw0=jnp.float32(0.0))
  dx = mjx.make_data(m, impl="jax")
  q0 = jnp.asarray(robot.nominal_qpos(m), dx.qpos.dtype)

  @jax.jit
  def plans(v, t_r):
    d = mjx.forward(mx, dx.replace(qpos=q0, qvel=jnp.zeros(m.nv).at[0].set(v)))
    cmd = controller.Command(v, jnp.float32(0.0), jnp.float32(0.0))
    x4, _, p_st = ctrl0.alip_state(mx, d, s)
    want = ctrl0.mpc.solve(x4, t_r, s.stance, alip.ly_from_speed(ctrl0.ap, v), 0.0, p_st=p_st, psi0=0.0)
    return ctrl0.plan(mx, d, s, cmd).mpc_u, ctrl.plan(mx, d, s, cmd).mpc_u, want.u_fp

  base, later, want = (np.asarray(u) for u in plans(jnp.float32(0.4), jnp.float32(T_S - t + k * (0.4 - v0))))
  assert later[0] - base[0] > 0.005, (base, later)
  np.testing.assert_allclose(later, want, atol=1e-5)
  base, same, _ = (np.asarray(u) for u in plans(jnp.float32(-0.4), jnp.float32(T_S - t)))
  np.testing.assert_allclose(same, base, atol=1e-6)
  for bad in ((-0.01, 0.0), (0.1,), (T_S, 0.0)):
    with pytest.raises(ValueError, match="t_extra_speed"):
      controller.ControllerConfig(t_extra_speed=bad)


def test_plan_in_freeze_window_reports_what_the_swing_follows(planner):
  ctrl, s, plan, _ = planner
  early = plan(s, jnp.zeros(3), jnp.float32(0.05))
  t_frozen = jnp.float32(0.9 * T_S)  # remaining 0.1 T_s < freeze_frac 0.2 T_s
  late = plan(early._replace(t_step=t_frozen), jnp.array([1.0, 1.0, 1.0]), t_frozen)
  np.testing.assert_allclose(np.asarray(late.sw.target), np.asarray(early.sw.target), atol=1e-7)
  np.testing.assert_allclose(np.asarray(late.target), np.asarray(early.target), atol=1e-7)
  np.testing.assert_allclose(np.asarray(late.action), np.asarray(early.action), atol=1e-6)


def test_no_prior_action_is_the_footstep(planner):
  """prior='none' (RL only): u_x = a_x 0.25, sigma u_y = 0.295 + a_y 0.205, yaw = yaw_mpc + 0.35 a_yaw."""
  ctrl, s, _, plan_none = planner
  out = plan_none(s, jnp.array([0.4, -0.2, 0.5]))
  np.testing.assert_allclose(np.asarray(out.action), [0.1, 0.295 - 0.041, 0.175], atol=2e-6)
  centre = plan_none(s, jnp.zeros(3))
  np.testing.assert_allclose(np.asarray(centre.action), [0.0, 0.295, 0.0], atol=2e-6)


def test_step_time_and_com_height_have_one_source():
  cfg = controller.ControllerConfig(mpc_cfg=mpc.MpcConfig(alip=alip.AlipParams(t_s=0.3, z_h=0.7)))
  assert cfg.t_s == 0.3 and cfg.swing_cfg.T_s == 0.3 and cfg.z_h == 0.7
  default = controller.ControllerConfig()
  assert default.t_s == T_S and default.swing_cfg.T_s == T_S and default.z_h == 0.69
  with pytest.raises(ValueError, match="step time"):
    controller.ControllerConfig(swing_cfg=dataclasses.replace(swing.SwingConfig(), T_s=0.25))


def test_plane_rotation_and_its_gradient():
  for k in [(0.0, 0.0), (0.2, 0.0), (0.0, -0.3), (0.15, 0.1)]:
    R = np.asarray(geometry.plane_rotation(jnp.asarray(k)))
    n = np.array([-k[0], -k[1], 1.0]) / np.sqrt(1 + k[0] ** 2 + k[1] ** 2)
    np.testing.assert_allclose(R[:, 2], n, atol=1e-6)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(R[2, :2], -R[:2, 2], atol=1e-6)  # a pure tilt: no rotation about z
  g = jax.grad(lambda k: geometry.plane_rotation(k)[0, 2])(jnp.zeros(2))
  assert np.isfinite(np.asarray(g)).all()
  np.testing.assert_allclose(np.asarray(g), [-1.0, 0.0], atol=1e-6)  # d n_x / d k_x = -1 at 0


@pytest.mark.slow
def test_delayed_sensing_walks_as_the_default_does(draco):
  """ControllerConfig.delayed_sensing (ticks 2-5 of a control step read the state one tick old): the MPC alone still
  walks forward within the default's bounds and turns, with no WBC fallback (2.5 s, CPU), and control_step still
  returns data whose kinematics are their own state's (the last tick is made fresh), as the env's measurement
  needs."""
  m, idx, mx = draco
  ctrl = controller.Controller(m, idx, controller.ControllerConfig(delayed_sensing=True))
  d = robot.make_data(m, mx, robot.nominal_qpos(m))
  s = ctrl.init(mx, d, 1.0)
  cmd = controller.Command(jnp.float32(0.3), jnp.float32(0.0), jnp.float32(0.0))
  step = jax.jit(lambda d, s: ctrl.control_step(mx, d, s, cmd)[:2])
  for _ in range(20):  # past the 0.1 s balance: stepping
    d, s = step(d, s)
  fwd = jax.jit(mjx.forward)(mx, d)
  for name in ("site_xpos", "subtree_com", "cdof"):
    err = np.abs(np.asarray(getattr(d, name)) - np.asarray(getattr(fwd, name))).max()
    assert err < 1e-5, (name, err)

  seconds, cases = 2.5, [(0.3, 0.0, 0.0), (0.0, 0.0, 0.5)]
  args = rollout.parse_args(["--envs", str(len(cases)), "--seconds", str(seconds), "--stance", "right",
                             "--ctrl", "delayed_sensing=true"])
  n = int(np.ceil(seconds / (5 * DT)))
  cmds = np.stack([np.broadcast_to(np.array(c, np.float32), (n, 3)) for c in cases])
  res, _, _ = rollout.rollout(args, cmds)
  assert not any(res["fell"]) and max(res["qp_fallbacks"]) == 0, res["fell"]
  vx, vy, wz = (np.array(res[k]) for k in ("mean_vx", "mean_vy", "mean_yaw_rate"))
  print(f"\ndelayed sensing: vx {vx.round(3)}, vy {vy.round(3)}, yaw rate {wz.round(3)}")
  assert 0.20 <= vx[0] <= 0.30 and abs(vy[0]) < 0.03, (vx, vy)  # the default's bound over 5.5 s: 0.24-0.30
  assert 0.40 <= wz[1] <= 0.6 and abs(vx[1]) < 0.03, (wz, vx)
