"""eval.bench.backends: its metrics against C MuJoCo's own numbers and against synthetic trajectories whose answer is
known (fast: C MuJoCo and NumPy only), and one short MJX rollout against C MuJoCo (slow: one compile)."""

import mujoco
import numpy as np
import pytest

from eval.bench import backends, backends_report


@pytest.fixture(scope="module")
def rob():
  return backends.Robot(seed=3)


def test_equality_residual_is_mujocos_constraint_violation(rob):
  """The knee equalities' residual equals C MuJoCo's efc_pos of its equality rows on perturbed states (MuJoCo's own
  evaluation of the same constraint), and is zero at the nominal crouch."""
  m, d = rob.m, mujoco.MjData(rob.m)
  assert len(rob.eqs) == 2  # the two knees' rolling-contact couplings
  np.testing.assert_allclose(rob.eq_residual(rob.q0), 0.0, atol=1e-12)
  qpos, _ = rob.states(5)
  for q in qpos:
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    eq_rows = d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    np.testing.assert_allclose(rob.eq_residual(q), d.efc_pos[:d.nefc][eq_rows], atol=1e-12)
    assert np.abs(rob.eq_residual(q)).max() > 1e-3  # the states do pull the coupling apart


def test_equality_residual_with_a_full_polynomial():
  """The same against MuJoCo with every coefficient of the couplings' polynomial nonzero (DRACO's are 0, 1, 0, 0, 0)."""
  r = backends.Robot(seed=4)
  m, d = r.m, mujoco.MjData(r.m)
  for i in range(m.neq):
    m.eq_data[i, :5] = (0.01, 0.9, 0.3, -0.4, 0.5)
  qpos, _ = r.states(4)
  qpos[:, 7:] += 0.3  # far enough from the references that the cubic and quartic terms count
  for q in qpos:
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    eq_rows = d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    np.testing.assert_allclose(r.eq_residual(q), d.efc_pos[:d.nefc][eq_rows], atol=1e-12)


def test_pd_law_in_numpy_matches_the_jax_law(rob):
  """The C reference's torques (numpy) are robot.joint_pd's (what MJX steps) on the same perturbed states."""
  import jax.numpy as jnp

  from mjx_draco import robot

  qpos, qvel = rob.states(3)

  class D:  # robot.joint_pd reads qpos and qvel only
    def __init__(self, q, v):
      self.qpos, self.qvel = jnp.asarray(q), jnp.asarray(v)

  for q, v in zip(qpos, qvel):
    want = np.asarray(robot.joint_pd(rob.idx, D(q, v), jnp.asarray(rob.q0), jnp.asarray(rob.kp), jnp.asarray(rob.kd)))
    np.testing.assert_allclose(rob.tau_np(q, v), want, rtol=1e-5, atol=1e-3)
  assert np.abs(rob.tau_np(qpos[0], qvel[0])).max() > 1.0  # the law acts


def test_compare_reports_known_errors(rob):
  """compare() on trajectories with a known difference: the same trajectory gives zero errors and full contact
  agreement; one lowered 2 cm from tick 30 gives 20 mm base error from there, the same joint error as before, and
  deeper penetration than C's own by about 2 cm."""
  qpos, qvel = rob.states(2)
  ref = backends.c_rollout(rob, qpos, qvel, 60)
  same = backends.compare(rob, ref, ref.copy())
  assert same["qpos"]["base_max_m"] == 0.0 and same["qpos"]["joints_max_rad"] == 0.0
  assert same["contacts"]["count_agree"] == 1.0 and same["finite"]
  assert same["contacts"]["c_mean_count"] > 0  # the feet touch the floor within 60 ticks
  low = ref.copy()
  low[:, 29:, 2] -= 0.02
  c = backends.compare(rob, ref, low)
  assert c["qpos"]["at"]["10"]["base_m"] == 0.0
  assert c["qpos"]["at"]["50"]["base_m"] == pytest.approx(0.02, abs=1e-9)
  assert c["qpos"]["joints_max_rad"] == 0.0
  one = ref.copy()  # one env of two off by 3 cm: the max sees it, the median of the two envs' maxima is its half
  one[0, :, 2] -= 0.03
  q = backends.compare(rob, ref, one)["qpos"]
  assert (q["base_max_m"], q["base_median_m"]) == pytest.approx((0.03, 0.015), abs=1e-9)
  assert c["contacts"]["depth_max_m"] == pytest.approx(c["contacts"]["c_depth_max_m"] + 0.02, abs=2e-3)
  assert c["contacts"]["count_agree"] < 1.0
  j = ref.copy()
  j[:, :, rob.idx.act_qadr[4]] += 0.01
  assert backends.compare(rob, ref, j)["qpos"]["joints_max_rad"] == pytest.approx(0.01, abs=1e-9)
  ramp = ref.copy()  # a base error growing by 0.1 mm a tick: the error reported at tick t is t x 0.1 mm
  ramp[:, :, 0] += 1e-4 * np.arange(1, 61)
  ramp[:, :, rob.idx.act_qadr[2]] += 2e-4 * np.arange(1, 61)  # and a joint's by 0.2 mrad a tick
  at = backends.compare(rob, ref, ramp)["qpos"]["at"]
  assert (at["10"]["base_m"], at["50"]["base_m"]) == pytest.approx((1e-3, 5e-3), abs=1e-9)
  assert (at["10"]["joints_rad"], at["50"]["joints_rad"]) == pytest.approx((2e-3, 1e-2), abs=1e-9)


def test_settled_equality_leaves_the_first_half_out(rob):
  """The settled equality violation reads the second half of the ticks only: a violation in the first 29 of 60 ticks
  counts in the max and not in the settled max, one at tick 31 in both; C's columns read the reference."""
  qpos, qvel = rob.states(1)
  ref = backends.c_rollout(rob, qpos, qvel, 60)
  a1 = rob.m.jnt_qposadr[rob.eqs[0][0]]
  early, late = ref.copy(), ref.copy()
  early[:, :29, a1] += 0.2
  late[:, 30, a1] += 0.2
  e, lt = (backends.compare(rob, ref, x)["equality"] for x in (early, late))
  c_max, c_settled = e["c_max_rad"], e["c_settled_max_rad"]
  assert e["max_rad"] > 0.15 and e["settled_max_rad"] == pytest.approx(c_settled, abs=1e-12)
  assert lt["settled_max_rad"] > 0.15 and c_settled < 0.05 and c_max >= c_settled
  assert backends._eq_max(rob, ref[:, 30:]) == pytest.approx(c_settled, abs=1e-15)


# A check record of known values and the report JSON around per-implementation records (the report tests' data).
_CHECK = dict(qpos=dict(at={"10": dict(base_m=1e-4, joints_rad=1e-3)}, base_max_m=2.5e-3, joints_max_rad=6e-3,
                        base_median_m=1e-3, joints_median_rad=2e-3),
              equality=dict(max_rad=0.06, c_max_rad=0.06, settled_max_rad=1e-3, c_settled_max_rad=9e-4),
              contacts=dict(count_agree=0.97, mean_count=5.5, c_mean_count=5.4, depth_max_m=0.01, c_depth_max_m=0.011),
              finite=True)


def _report(impls: dict) -> dict:
  return dict(meta=dict(device_kind="cpu", backend="cpu", jax_version="0", mujoco_version="0",
                        args=dict(check_envs=8, check_ticks=400, repeats=3, ticks=10)), impls=impls)


def test_report_shows_what_ran_and_why_not():
  """backends_report: a measured implementation's numbers and an unavailable one's reason, nothing made up."""
  data = _report(dict(jax=dict(status="ok", check=_CHECK,
                               speed=dict(physics=dict(batch=8, rl_steps_per_s=1850.0, standing=8))),
                      warp=dict(status="unavailable: warp-lang is not installed"),
                      fast=dict(status="ok", speed=dict(physics=dict(batch=8, rl_steps_per_s=900.0, standing=7,
                                                                     compile_s=12.34)))))
  head = backends_report.headline(data)
  assert "jax: base within 2.5 mm of C MuJoCo, contacts agree 0.97, physics 1.9 k RL steps/s at 8 envs" in head
  assert "warp: unavailable: warp-lang is not installed" in head
  md = backends_report.markdown(data)
  assert "| base position error at tick 10 [mm] | 0.1 | unavailable: warp-lang is not installed | not measured |" in md
  assert "| knee equality violation, settled max [rad] | 0.001 | unavailable" in md and "| 0.0009 |" in md
  assert ("| `physics` stage, RL steps/s | 1.9 k (8 envs, 8 standing) | not measured | 900 (8 envs, 7 standing) | |"
          in md)
  assert "| `physics` stage, compilation [s] | not measured | not measured | 12.3 | |" in md
  assert "fast: not checked, physics 900 RL steps/s at 8 envs" in head  # an implementation timed but not checked


def test_report_of_a_checked_implementation_without_speed():
  """An implementation that ran its check but no speed stage (--no-speed) next to a timed one: one column each,
  its speed rows read not measured."""
  data = _report(dict(jax=dict(status="ok", check=_CHECK),
                      warp=dict(status="ok", check=_CHECK, speed=dict(full=dict(batch=8, rl_steps_per_s=2000.0,
                                                                                standing=8, compile_s=3.0)))))
  md = backends_report.markdown(data)
  assert "| | jax | warp | C MuJoCo |\n|---|---|---|---|\n" in md
  assert "| `full` stage, RL steps/s | not measured | 2.0 k (8 envs, 8 standing) | |" in md
  assert "| `full` stage, compilation [s] | not measured | 3.0 | |" in md
  head = backends_report.headline(data)
  assert "jax: base within 2.5 mm of C MuJoCo, contacts agree 0.97, speed not measured" in head


def test_backends_rejects_bad_arguments():
  for argv, msg in ((["--impls", "jax,cuda"], r"--impls: unknown \['cuda'\]"), (["--ticks", "0"], "--ticks must be"),
                    (["--check-envs", "0"], "--check-envs must be"), (["--envs", "0"], "--envs must be >= 1"),
                    (["--stages", "physics,wbc"], "--stages: choose from physics, full"),
                    (["--ticks", "12"], "multiple of 5"), (["--variant", "default+seg"], "unknown token 'seg'")):
    with pytest.raises(SystemExit, match=msg):
      backends.parse_args(argv)
  assert backends.parse_args(["--variant", "default+delayed_sensing=true"]).variant == "default+delayed_sensing=true"


@pytest.mark.slow
def test_mjx_rollout_follows_c_mujoco_tick_by_tick():
  """mjx_rollout (the JAX implementation, one jitted tick per host call) from the same states as C MuJoCo: the state
  after tick t is C's after tick t (float32 against float64: measured 9e-8 after the first tick and 2e-7 over 12,
  where one tick of offset would be 7e-3 rad), every tick a new state, none left at zero."""
  rob = backends.Robot(seed=5)  # its own states, whatever the other tests drew
  qpos, qvel = rob.states(2)
  ticks = 12
  ref = backends.c_rollout(rob, qpos, qvel, ticks)
  got = backends.mjx_rollout(rob, "jax", qpos, qvel, ticks)
  assert got.shape == ref.shape == (2, ticks, rob.m.nq)
  assert np.abs(got[:, 0] - ref[:, 0]).max() < 1e-6
  assert np.abs(got[:, :, :3] - ref[:, :, :3]).max() < 1e-6  # the base [m]
  assert np.abs(got - ref).max() < 2e-6
  assert np.abs(got[:, :, 2]).min() > 0.5  # the base stays up: no output left at zero
  assert np.all(np.abs(np.diff(got[:, :, 7:], axis=1)).max(axis=-1) > 0)  # the joints move every tick
