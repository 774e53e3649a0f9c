"""Tests for mjx_draco.swing: boundary conditions, C² replanning, freeze, z profile, yaw wrap, vmap, τ→0."""

import mjx_draco.compat  # noqa: F401,I001

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_draco import swing

CFG = swing.SwingConfig()
T = CFG.T_s
P_LIFT = np.array([0.0, 0.10, 0.0])
TARGET = np.array([0.30, 0.12, 0.0])


@pytest.fixture(autouse=True)
def _x64():
  """Run every test in float64 so finite differences are meaningful."""
  with jax.enable_x64(True):
    yield


@functools.partial(jax.jit, static_argnums=2)
def _eval_grid(state: swing.SwingState, ts: jax.Array, cfg: swing.SwingConfig) -> swing.SwingRef:
  """Evaluate one state at many times."""
  return jax.vmap(swing.evaluate, in_axes=(None, 0, None))(state, ts, cfg)


def _start(cfg=CFG, p=P_LIFT, target=TARGET, yaw0=0.1, yaw1=0.4):
  """Nominal swing state in float64."""
  return swing.start(jnp.asarray(p, jnp.float64), yaw0, jnp.asarray(target, jnp.float64), yaw1, cfg)


def _np(ref):
  """SwingRef -> tuple of numpy arrays."""
  return tuple(np.asarray(x) for x in ref)


def test_boundary_conditions():
  """Starts at lift-off at rest, reaches the apex at mid-swing, ends at target at rest (xy) with ż = v_td."""
  st = _start()
  r0, rm, r1 = (_np(swing.evaluate(st, t, CFG)) for t in (0.0, T / 2, T))
  np.testing.assert_allclose(r0[0], P_LIFT, atol=1e-12)
  np.testing.assert_allclose(r0[1], 0.0, atol=1e-12)
  np.testing.assert_allclose(r0[2], 0.0, atol=1e-9)
  np.testing.assert_allclose([r0[3], r0[4]], [0.1, 0.0], atol=1e-12)
  np.testing.assert_allclose(rm[0][2], max(P_LIFT[2], TARGET[2]) + CFG.apex, atol=1e-12)
  np.testing.assert_allclose(rm[1][2], 0.0, atol=1e-10)
  np.testing.assert_allclose(r1[0], TARGET, atol=1e-12)
  np.testing.assert_allclose(r1[1][:2], 0.0, atol=1e-10)
  np.testing.assert_allclose(r1[2][:2], 0.0, atol=1e-8)
  np.testing.assert_allclose(r1[1][2], CFG.v_td, atol=1e-10)
  np.testing.assert_allclose([r1[3], r1[4], r1[5]], [0.4, 0.0, 0.0], atol=1e-8)
  # Past the end: hold xy/yaw at the target with zero rates.
  r2 = _np(swing.evaluate(st, T + 0.03, CFG))
  np.testing.assert_allclose(r2[0][:2], TARGET[:2], atol=1e-12)
  np.testing.assert_array_equal(r2[1][:2], 0.0)
  np.testing.assert_array_equal(r2[2][:2], 0.0)
  assert float(r2[4]) == 0.0 and float(r2[5]) == 0.0


@pytest.mark.parametrize("z0,zf", [(0.0, 0.0), (0.0, 0.06), (0.06, 0.0), (-0.08, 0.08), (0.08, -0.08)])
def test_z_profile_shape(z0, zf):
  """Rise and fall are monotone, the apex is max(z0, zf) + apex, and z never dips below lift-off early."""
  st = _start(p=[0.0, 0.1, z0], target=[0.2, 0.1, zf])
  ts = jnp.linspace(0.0, T, 1101)
  z = np.asarray(_eval_grid(st, ts, CFG).pos[:, 2])
  apex = max(z0, zf) + CFG.apex
  assert z.max() <= apex + 1e-12
  mid = 550
  np.testing.assert_allclose(z[mid], apex, atol=1e-12)
  assert np.all(np.diff(z[: mid + 1]) >= -1e-12) and np.all(np.diff(z[mid:]) <= 1e-12)
  assert z.min() >= min(z0, zf) - 1e-12


def test_z_matches_finite_differences_and_late_touchdown():
  """ż, z̈ agree with finite differences of z; ż(0)=z̈(0)=0; late foot descends at v_td to z_f - late_depth."""
  st = _start(target=[0.3, 0.12, 0.03])
  h = 1e-5
  ts = jnp.concatenate([jnp.linspace(h, T - h, 201), jnp.linspace(T + h, T + 0.3, 50)])
  ref, ref_p, ref_m = (_eval_grid(st, ts + d, CFG) for d in (0.0, h, -h))
  z, dz, ddz = (np.asarray(x[:, 2]) for x in (ref.pos, ref.vel, ref.acc))
  zp, zm = np.asarray(ref_p.pos[:, 2]), np.asarray(ref_m.pos[:, 2])
  floor = 0.03 - CFG.late_depth
  smooth = np.asarray(ts) < T + (0.03 - floor) / -CFG.v_td - 2 * h  # away from the floor kink
  np.testing.assert_allclose(((zp - zm) / (2 * h))[smooth], dz[smooth], atol=1.5e-7)  # measured 2.8e-8
  np.testing.assert_allclose(((zp - 2 * z + zm) / h**2)[smooth], ddz[smooth], atol=5e-3)  # 2.8e-3
  r0 = _np(swing.evaluate(st, 0.0, CFG))
  assert abs(r0[1][2]) < 1e-12 and abs(r0[2][2]) < 1e-9
  rT = _np(swing.evaluate(st, T, CFG))
  np.testing.assert_allclose(rT[1][2], CFG.v_td, atol=1e-10)
  np.testing.assert_allclose(rT[2][2], 0.0, atol=1e-8)  # C² into the late descent
  r_late = _np(swing.evaluate(st, T + 0.05, CFG))
  np.testing.assert_allclose(r_late[0][2], 0.03 + CFG.v_td * 0.05, atol=1e-12)
  np.testing.assert_allclose(r_late[1][2], CFG.v_td, atol=1e-12)
  r_floor = _np(swing.evaluate(st, T + 1.0, CFG))
  np.testing.assert_allclose(r_floor[0][2], floor, atol=1e-12)
  assert r_floor[1][2] == 0.0 and r_floor[2][2] == 0.0
  assert np.all(z[np.asarray(ts) > T] >= floor - 1e-12)


@pytest.mark.parametrize("t_r", [0.01, 0.05, 0.11, 0.17, 0.215])
def test_replan_continuity_c2(t_r):
  """Across a replan, (p, ṗ, p̈) and yaw rates are continuous; finite differences across t_r agree."""
  st = _start()
  new = swing.replan(st, t_r, jnp.array([0.38, 0.05, 0.0]), -0.2, CFG)
  assert float(new.t_replan) == pytest.approx(t_r)
  before, after = _np(swing.evaluate(st, t_r, CFG)), _np(swing.evaluate(new, t_r, CFG))
  for b, a in zip(before, after):
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
  h = 1e-6  # the jerk jumps at t_r, so the central 2nd difference is off by O(h * jerk jump)
  pm = np.asarray(swing.evaluate(st, t_r - h, CFG).pos)  # old segment
  p0 = np.asarray(swing.evaluate(new, t_r, CFG).pos)
  pp = np.asarray(swing.evaluate(new, t_r + h, CFG).pos)  # new segment
  np.testing.assert_allclose((pp - pm) / (2 * h), after[1], atol=1e-8)  # measured 1.9e-9
  np.testing.assert_allclose((pp - 2 * p0 + pm) / h**2, after[2], atol=1.5e-2)  # measured 3.7e-3
  ym = float(swing.evaluate(st, t_r - h, CFG).yaw)
  yp = float(swing.evaluate(new, t_r + h, CFG).yaw)
  np.testing.assert_allclose((yp - ym) / (2 * h), after[4], atol=7e-8)  # measured 1.4e-8
  end = _np(swing.evaluate(new, T, CFG))
  np.testing.assert_allclose(end[0][:2], [0.38, 0.05], atol=1e-12)
  np.testing.assert_allclose(end[1][:2], 0.0, atol=1e-9)
  np.testing.assert_allclose(end[3], -0.2, atol=1e-10)


def test_many_replans_are_c1_against_finite_differences():
  """A 114 Hz sequence of random replans: reported velocity/acceleration match FD of the position."""
  rng = np.random.default_rng(0)
  cfg = dataclasses.replace(CFG, v_max=np.inf, a_max=np.inf)  # late random retargets exceed any clamp
  st = _start(cfg)
  dt, h = 0.00875, 1e-6
  segments = []
  t = 0.0
  for _ in range(31):
    segments.append((t, st))
    t += dt
    target = TARGET + np.r_[rng.normal(0.0, 0.03, 2), 0.0]
    st = swing.replan(st, t, jnp.asarray(target), 0.4 + rng.normal(0.0, 0.1), cfg)
  segments.append((t, st))
  pos_of = lambda tq: np.asarray(swing.evaluate(next(s for t0, s in reversed(segments) if t0 <= tq), tq, cfg).pos)  # noqa: E731
  for tq in np.arange(dt, T, dt)[:-1]:  # every replan instant (the frozen ones included)
    ref = _np(swing.evaluate(next(s for t0, s in reversed(segments) if t0 <= tq + 1e-12), tq, cfg))
    fd_v = (pos_of(tq + h) - pos_of(tq - h)) / (2 * h)
    fd_a = (pos_of(tq + h) - 2 * pos_of(tq) + pos_of(tq - h)) / h**2
    np.testing.assert_allclose(fd_v, ref[1], atol=1e-8)  # measured 1.4e-9
    np.testing.assert_allclose(fd_a, ref[2], atol=2e-2)  # measured 5.4e-3 (FD roundoff at h = 1e-6)


def test_rpc_profile_jumps_on_replan_and_matches_formula():
  """rpc's cosine/quadratic profile: boundary values, ż(T_s) = -4h/T_s, and the xy jump on retarget."""
  p0, pf = jnp.array([0.0, 0.1, 0.0]), jnp.array([0.3, 0.12, 0.0])
  pos0, vel0, _ = swing.rpc_swing(p0, pf, 0.0, T, 0.05)
  posm, _, _ = swing.rpc_swing(p0, pf, T / 2, T, 0.05)
  pos1, vel1, _ = swing.rpc_swing(p0, pf, T, T, 0.05)
  np.testing.assert_allclose(pos0, p0, atol=1e-12)
  np.testing.assert_allclose(posm[2], 0.05, atol=1e-12)
  np.testing.assert_allclose(pos1, pf, atol=1e-12)
  np.testing.assert_allclose(vel1[2], -4 * 0.05 / T, atol=1e-10)
  np.testing.assert_allclose(vel0[:2], 0.0, atol=1e-12)  # rpc lifts off at +4h/T_s
  h, tq = 1e-5, 0.1
  fd = (swing.rpc_swing(p0, pf, tq + h, T, 0.05)[0] - swing.rpc_swing(p0, pf, tq - h, T, 0.05)[0]) / (2 * h)
  np.testing.assert_allclose(fd, swing.rpc_swing(p0, pf, tq, T, 0.05)[1], atol=1e-6)
  jump = (
      swing.rpc_swing(p0, pf + jnp.array([0.05, 0.0, 0.0]), 0.2, T, 0.05)[0] - swing.rpc_swing(p0, pf, 0.2, T, 0.05)[0]
  )
  assert float(jump[0]) > 0.03  # rpc's commanded position jumps (the paper's motivation for r_pi)


def test_freeze_window_ignores_replans():
  """Replans inside the freeze window (and after T_s) leave the state unchanged."""
  st = swing.replan(_start(), 0.1, jnp.array([0.33, 0.1, 0.0]), 0.3, CFG)
  for t in (T - 0.5 * CFG.freeze_frac * T, T - 1e-6, T, T + 0.02):
    assert bool(swing.is_frozen(st, t, CFG))
    new = swing.replan(st, t, jnp.array([0.5, -0.2, 0.0]), -1.0, CFG)
    for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(st)):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  t_ok = T - 1.01 * CFG.freeze_frac * T
  assert not bool(swing.is_frozen(st, t_ok, CFG))
  new = swing.replan(st, t_ok, jnp.array([0.5, -0.2, 0.0]), -1.0, CFG)
  np.testing.assert_allclose(np.asarray(new.target[:2]), [0.5, -0.2])


def test_target_jump_clamp():
  """max_target_jump / max_yaw_jump limit the per-replan change of the target."""
  cfg = dataclasses.replace(CFG, max_target_jump=0.02, max_yaw_jump=0.1)
  st = _start(cfg)
  new = swing.replan(st, 0.05, jnp.asarray(TARGET) + jnp.array([0.3, 0.4, 0.0]), 1.4, cfg)
  d = np.asarray(new.target[:2]) - TARGET[:2]
  np.testing.assert_allclose(d, [0.012, 0.016], atol=1e-12)
  np.testing.assert_allclose(float(new.target[2]), 0.5, atol=1e-12)
  same = swing.replan(st, 0.05, jnp.asarray(TARGET), 0.4, cfg)  # zero change: no NaN
  np.testing.assert_allclose(np.asarray(same.target), [*TARGET[:2], 0.4], atol=1e-12)


def test_yaw_wraps_short_way():
  """Yaw from 3.0 to -3.0 rad passes through pi (not through 0), with a positive rate."""
  st = swing.start(jnp.asarray(P_LIFT), 3.0, jnp.asarray(TARGET), -3.0, CFG)
  ref = _eval_grid(st, jnp.linspace(0.0, T, 101), CFG)
  yaw, rate = np.asarray(ref.yaw), np.asarray(ref.yaw_rate)
  assert np.all(np.abs(yaw) >= 3.0 - 1e-9) and np.all(rate >= -1e-9)
  assert np.all((yaw >= -np.pi) & (yaw < np.pi))
  np.testing.assert_allclose(yaw[-1], -3.0, atol=1e-9)
  np.testing.assert_allclose(np.asarray(ref.yaw_rate)[[0, -1]], 0.0, atol=1e-9)
  # A replan across the ±pi seam also takes the short way.
  new = swing.replan(st, 0.1, jnp.asarray(TARGET), 3.1, CFG)
  assert abs(float(new.target[2]) - float(st.target[2])) < 0.2
  assert abs(float(swing.evaluate(new, T, CFG).yaw) - 3.1) < 1e-9


def test_vmap_matches_per_env_and_jit():
  """jit(vmap) over envs equals a per-env loop (start, replan, evaluate)."""
  rng = np.random.default_rng(1)
  n = 6
  p = jnp.asarray(rng.uniform(-0.2, 0.2, (n, 3)))
  tg = jnp.asarray(rng.uniform(-0.3, 0.3, (n, 3)))
  tg2 = jnp.asarray(rng.uniform(-0.3, 0.3, (n, 3)))
  y0, y1, y2 = (jnp.asarray(rng.uniform(-3.1, 3.1, n)) for _ in range(3))
  t_r = jnp.asarray(rng.uniform(0.0, 0.25, n))
  t_q = jnp.asarray(rng.uniform(0.0, 0.35, n))

  def one(p, tg, tg2, y0, y1, y2, t_r, t_q):
    st = swing.start(p, y0, tg, y1, CFG)
    return swing.evaluate(swing.replan(st, t_r, tg2, y2, CFG), t_q, CFG)

  batched = jax.jit(jax.vmap(one))(p, tg, tg2, y0, y1, y2, t_r, t_q)
  for i in range(n):
    single = one(p[i], tg[i], tg2[i], y0[i], y1[i], y2[i], t_r[i], t_q[i])
    for b, s in zip(batched, single):
      np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_no_nan_as_tau_to_zero(dtype):
  """No NaN/inf from replans right at (or past) the end, even with the freeze window disabled; grads finite."""
  dt = jnp.dtype(dtype)
  cfg = dataclasses.replace(CFG, freeze_frac=0.0)
  st = swing.start(jnp.asarray(P_LIFT, dt), 0.0, jnp.asarray(TARGET, dt), 0.5, cfg)

  def f(target, t_r, t_q):
    new = swing.replan(st, t_r, target, 1.0, cfg)
    ref = swing.evaluate(new, t_q, cfg)
    return jnp.sum(ref.pos) + jnp.sum(ref.vel) + jnp.sum(ref.acc) + ref.yaw + ref.yaw_rate + ref.yaw_acc

  val_grad = jax.jit(jax.value_and_grad(f))
  for t_r in (T - 1e-4, T - 1e-7, T, T + 0.01):
    for t_q in (t_r, t_r + 1e-8, T, T + 0.05):
      v, g = val_grad(jnp.asarray([0.4, 0.0, 0.0], dt), jnp.asarray(t_r, dt), jnp.asarray(t_q, dt))
      assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))
      ref = swing.evaluate(swing.replan(st, t_r, jnp.asarray([0.4, 0.0, 0.0], dt), 1.0, cfg), t_q, cfg)
      assert np.all(np.abs(np.asarray(ref.acc)) <= cfg.a_max) and np.all(np.abs(np.asarray(ref.vel)) <= cfg.v_max)


@pytest.mark.parametrize("frac, follows", [(0.0, True), (0.3, True), (0.49, True), (0.52, False), (0.7, False)])
def test_landing_height_follows_the_plan_only_while_rising(frac, follows):
  """replan(z_f=...) moves the touchdown height only before mid-swing (t < T_s / 2), the apex only at t <= 0."""
  st = _start()
  new = swing.replan(st, frac * T, jnp.asarray(TARGET), 0.4, CFG, z_f=0.02)
  assert float(new.z_f) == pytest.approx(0.02 if follows else 0.0, abs=1e-15)
  assert float(new.z_apex) == pytest.approx(0.02 + CFG.apex if frac <= 0.0 else CFG.apex, abs=1e-15)
