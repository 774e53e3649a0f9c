"""ALIP-MPC (condensed QP + float32 ADMM) vs a float64 OSQP reference.

Bounds sit a few times above the values measured on CPU (jax 0.10.2), so that a 10x regression
fails: first-footstep error vs OSQP, feasible set p95 0.0064 mm / max 0.0084 mm, infeasible (soft)
set p95 0.0066 / max 0.0117 mm, hard rows p95 0.0052 / max 0.75 mm (one outlier); cost gap with
u_1 fixed -1.5e-6 .. 1.9e-6 (infeasible -6.7e-7 .. 6.9e-6); projected-plan gap p95 3.6e-6;
state-violation difference 2.1e-6 m; foot-box violation 1.1e-8 m; periodic-orbit footstep 1.5e-8 m;
batched vs unbatched 6e-8; Jacobian float64 vs central differences 2.2e-11, float32 vs float64 3.7e-7.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval.reference import reference_plan, reference_solve
from mjx_draco import alip, geometry, mpc, qp

CFG = mpc.MpcConfig()
P = CFG.alip
KEYS = mpc.INPUT_KEYS  # positional order of AlipMpc.solve


@pytest.fixture(scope="module")
def planner():
  return mpc.make_mpc(CFG)


@pytest.fixture(scope="module")
def solve_batched(planner):
  return jax.jit(jax.vmap(planner.solve))


def _args(inputs, dtype=jnp.float32):
  return [jnp.asarray(inputs[k], dtype) for k in KEYS]


def _subset(inputs, mask):
  return {k: v[mask] for k, v in inputs.items()}


def _select(rng, count, want_feasible, noise):
  """Random MPC problems whose HARD version is feasible (or infeasible), with references."""
  inp = mpc.sample_inputs(rng, count, CFG, noise=noise, slope=0.1)
  _, hard_ok, _ = reference_plan(CFG, inp, soft=False, eps=1e-6)
  sub = _subset(inp, hard_ok == want_feasible)
  u_ref, ok, data = reference_plan(CFG, sub)  # soft QP = what the MPC solves
  assert ok.all()
  assert len(u_ref) >= 100, len(u_ref)
  return sub, u_ref, data


@pytest.fixture(scope="module")
def feasible_set():
  return _select(np.random.default_rng(10), 190, True, (0.03, 0.02, 3.0, 4.0))


@pytest.fixture(scope="module")
def infeasible_set():
  return _select(np.random.default_rng(11), 260, False, (0.06, 0.04, 6.0, 8.0))


def _footstep_errors_mm(out, u_ref):
  return np.abs(np.asarray(out.u_fp, np.float64) - u_ref[:, :2]).max(1) * 1e3


def _project_plan(U, sigma0):
  """Clip every step of plans U (n, 2 Ns) to its foot box."""
  U = np.array(U, np.float64)
  for n in range(CFG.n_s):
    s = sigma0 * (-1.0) ** n
    U[:, 2 * n] = np.clip(U[:, 2 * n], -CFG.u_x_max, CFG.u_x_max)
    U[:, 2 * n + 1] = s * np.clip(s * U[:, 2 * n + 1], CFG.u_y_min, CFG.u_y_max)
  return U


def _fixed_u1_eval(inp, data, u_fp, u_ref):
  """Cost gap of the receding-horizon decision: fix u_1 = u_fp, re-optimise the tail exactly.

  Only u_1 is applied; on infeasible soft QPs the ADMM tail u_2.. converges slowly
  (flat directions), so the full-plan cost is not a measure of the footstep.
  """
  u_fp = np.asarray(u_fp, np.float64)
  e_fix = np.eye(CFG.n_var)[:2]
  tails = []
  for i in range(len(u_fp)):
    x, status = reference_solve(data["H"], data["q"][i], data["C"], data["l"][i],
                                   data["u"][i], soft_weight=data["w"], E=e_fix,
                                   e=u_fp[i])
    assert status == "solved"
    tails.append(x)
  ev_a = mpc.evaluate_plan(CFG, inp, np.array(tails))
  ev_r = mpc.evaluate_plan(CFG, inp, u_ref)
  return (ev_a["cost"] - ev_r["cost"]) / (1.0 + ev_r["cost"]), ev_a, ev_r


def test_condensed_matrices():
  mats = mpc.build_matrices(CFG)
  assert mats.H.shape == (8, 8) and mats.C.shape == (32, 8)
  np.testing.assert_allclose(mats.H, mats.H.T, rtol=1e-12)
  ev = np.linalg.eigvalsh(mats.H)
  assert 1e3 < ev.min() < 2e3 and 1e8 < ev.max() < 4e8  # docs/REFERENCE.md §2.2
  # Condensed prediction equals stepping the ALIP model sample by sample.
  rng = np.random.default_rng(0)
  x_hat, U = rng.normal(size=4) * [0.05, 0.05, 3, 5], rng.normal(size=8) * 0.1
  E = mats.phi_e @ x_hat + mats.gam_e @ U
  Y = mats.phi_y @ x_hat + mats.gam_y @ U
  x, ys, es = x_hat, [], []
  for n in range(CFG.n_s):
    x = x + np.array([-U[2 * n], -U[2 * n + 1], 0, 0])
    for i in range(CFG.n_dt + 1):
      ys.append(mpc._expm_np(P, i * P.t_s / CFG.n_dt) @ x)  # pylint: disable=protected-access
    x = mpc._expm_np(P, P.t_s) @ x  # pylint: disable=protected-access
    es.append(x)
  np.testing.assert_allclose(E, np.concatenate(es), rtol=1e-9, atol=1e-9)
  np.testing.assert_allclose(Y, np.concatenate(ys), rtol=1e-9, atol=1e-9)


def test_bounds_slope_and_stance(planner):
  x_hat = jnp.zeros(4)
  l, u = planner.bounds(x_hat, 1.0, k_x=0.2)
  n_st = CFG.n_state_rows
  hi_x = min(CFG.x_kin, (CFG.mu_x - 0.2) * P.z_h / 1.04)
  np.testing.assert_allclose(u[0:n_st:2], hi_x, rtol=1e-5)
  np.testing.assert_allclose(l[0:n_st:2], -CFG.x_kin, rtol=1e-5)
  # Foot box alternates with the stance side: right stance places the left foot (+y).
  np.testing.assert_allclose(l[n_st + 1::2], [0.09, -0.5, 0.09, -0.5], rtol=1e-6)
  np.testing.assert_allclose(u[n_st + 1::2], [0.5, -0.09, 0.5, -0.09], rtol=1e-6)


def test_feasible_vs_reference(solve_batched, feasible_set):
  inp, u_ref, data = feasible_set
  out = solve_batched(*_args(inp))
  err = _footstep_errors_mm(out, u_ref)
  # The reference has active constraints in most instances.
  cu = u_ref @ data["C"].T
  active = ((np.abs(cu - data["l"]) < 1e-6) | (np.abs(cu - data["u"]) < 1e-6)
            | (cu < data["l"]) | (cu > data["u"]))
  frac_active = active.any(1).mean()
  ev_p = mpc.evaluate_plan(CFG, inp, _project_plan(out.U, inp["sigma0"]))
  gap, ev_a, ev_r = _fixed_u1_eval(inp, data, out.u_fp, u_ref)
  plan_gap = (ev_p["cost"] - ev_r["cost"]) / (1.0 + ev_r["cost"])
  print(f"\n[mpc feasible, {len(err)} inst, {frac_active:.0%} with active rows, "
        f"{CFG.iters} it float32] u_fp error p95 {np.percentile(err, 95):.4f} mm, "
        f"max {err.max():.4f} mm; cost rel. gap (u_1 fixed) max {gap.max():.1e}, "
        f"whole projected plan p95 {np.percentile(plan_gap, 95):.1e}")
  assert not np.asarray(out.fallback).any()
  assert frac_active > 0.85  # measured 96 %
  assert np.percentile(err, 95) < 0.02 and err.max() < 0.03  # mm; measured 0.0064 / 0.0084
  assert gap.min() > -5e-6 and gap.max() < 6e-6  # measured -1.5e-6 / 1.9e-6
  assert np.percentile(np.abs(plan_gap), 95) < 1e-5  # measured 3.6e-6
  assert np.abs(ev_a["state_viol"] - ev_r["state_viol"]).max() < 6e-6  # m; measured 2.1e-6


def test_hard_variant_feasible(feasible_set):
  cfg = mpc.MpcConfig(soft_weight=None)
  inp, _, _ = feasible_set
  u_ref, ok, _ = reference_plan(cfg, inp)
  assert ok.all()
  out = jax.jit(jax.vmap(mpc.make_mpc(cfg).solve))(*_args(inp))
  err = _footstep_errors_mm(out, u_ref)
  print(f"\n[mpc hard rows, feasible] u_fp error p95 {np.percentile(err, 95):.4f} mm, "
        f"max {err.max():.4f} mm")
  assert np.percentile(err, 95) < 0.02 and err.max() < 2.0  # mm; measured 0.0052 / 0.75


def test_infeasible_soft_vs_reference(solve_batched, infeasible_set):
  inp, u_ref, data = infeasible_set
  out = solve_batched(*_args(inp))
  err = _footstep_errors_mm(out, u_ref)
  gap, ev_a, ev_r = _fixed_u1_eval(inp, data, out.u_fp, u_ref)
  print(f"\n[mpc infeasible (soft rows), {len(err)} inst, {CFG.iters} it float32] "
        f"u_fp error p95 {np.percentile(err, 95):.4f} mm, max {err.max():.4f} mm; "
        f"cost rel. gap (u_1 fixed) max {gap.max():.1e}; state viol ref max "
        f"{ev_r['state_viol'].max():.3f} m")
  assert ev_r["state_viol"].min() > 0  # really infeasible as hard constraints
  assert not np.asarray(out.fallback).any()
  assert np.percentile(err, 95) < 0.02 and err.max() < 0.04  # mm; measured 0.0066 / 0.0117
  assert gap.min() > -3e-6 and gap.max() < 2e-5  # measured -6.7e-7 / 6.9e-6
  assert np.abs(ev_a["state_viol"] - ev_r["state_viol"]).max() < 6e-6  # m; measured 1.8e-6
  assert ev_a["foot_viol"].max() < 5e-8  # m; measured 6e-9


@pytest.mark.parametrize("sigma0", [1.0, -1.0])
def test_orbit_footstep(solve_batched, sigma0):
  ly = np.array([-20.0, -5.0, 0.0, 10.0, 20.0])
  t_r = np.array([0.0, 0.05, 0.1, 0.2, 0.275])
  with jax.enable_x64(True):
    e0 = np.asarray(alip.desired_end_state(P, 0, sigma0, ly))
  x = np.stack([mpc._expm_np(P, -t) @ e for t, e in zip(t_r, e0)])  # pylint: disable=protected-access
  n = len(ly)
  inp = dict(x_cm=x, t_r=t_r, sigma0=np.full(n, sigma0), ly_des=ly,
             lx_offset=np.zeros(n), yaw_rate=np.zeros(n), k_x=np.zeros(n),
             k_y=np.zeros(n))
  out = solve_batched(*_args(inp))
  expect = np.stack([2 * np.asarray(alip.xc_des(P, ly)), sigma0 * P.width * np.ones(n)], 1)
  np.testing.assert_allclose(out.u_fp, expect, atol=2e-7)  # measured 1.5e-8


def test_batched_equals_unbatched(planner, solve_batched, feasible_set):
  inp, _, _ = feasible_set
  b = solve_batched(*_args(inp))
  one = jax.jit(planner.solve)
  for i in range(4):
    o = one(*(a[i] for a in _args(inp)))
    np.testing.assert_allclose(o.u_fp, b.u_fp[i], rtol=0, atol=3e-7)  # measured 6e-8
    np.testing.assert_allclose(o.p_target, b.p_target[i], rtol=0, atol=3e-7)


def test_world_target_and_yaw(planner):
  x = jnp.array([0.02, 0.03, -3.0, 8.0])
  p_st = jnp.array([1.0, -2.0, 0.3])
  o = jax.jit(planner.solve)(x, 0.1, 1.0, 8.0, 0.0, 1.27, 0.1, -0.05,
                             p_st=p_st, psi0=0.4)
  yaw = 0.4 + 1.27 * P.t_s
  assert float(o.yaw) == pytest.approx(yaw, abs=1e-6)
  u = np.asarray(o.u_fp)
  local = np.array([u[0], u[1], 0.1 * u[0] - 0.05 * u[1]])
  np.testing.assert_allclose(o.p_target, p_st + np.asarray(geometry.rot_z(yaw)) @ local,
                             atol=1e-6)
  assert 0.09 - 1e-6 <= u[1] <= 0.5 + 1e-6 and abs(u[0]) <= 0.25 + 1e-6


def test_fallback_and_warm_start(planner, feasible_set):
  inp, u_ref, _ = feasible_set
  args = [a[0] for a in _args(inp)]
  solve = jax.jit(planner.solve)
  cold = solve(*args)
  # Warm start from the converged solution: a few iterations suffice.
  warm = jax.jit(lambda w: planner.solve(*args, warm=w, iters=5))(cold.sol)
  np.testing.assert_allclose(warm.u_fp, u_ref[0, :2], atol=1e-5)
  # A non-finite QP result falls back to the one-step-ahead footstep and flags it.
  bad = cold.sol._replace(x=cold.sol.x.at[0].set(jnp.nan))
  fb = jax.jit(lambda w: planner.solve(*args, warm=w))(bad)
  assert bool(fb.fallback) and not bool(cold.fallback)
  np.testing.assert_allclose(fb.u_fp, planner.one_step_ahead(*args[:5]), atol=1e-6)
  assert np.all(np.isfinite(fb.p_target))


def test_shift_warm(planner):
  sol = qp.QPSolution(x=jnp.arange(8.0), z=jnp.arange(32.0), y=-jnp.arange(32.0),
                      prim_res=jnp.zeros(()), dual_res=jnp.zeros(()), nu=jnp.zeros(0))
  w = planner.shift_warm(sol)
  np.testing.assert_array_equal(w.x, [2, 3, 4, 5, 6, 7, 6, 7])
  n_st = CFG.n_state_rows
  np.testing.assert_array_equal(w.z[:n_st], np.r_[6:24, 18:24])
  np.testing.assert_array_equal(w.z[n_st:], [26, 27, 28, 29, 30, 31, 30, 31])
  np.testing.assert_array_equal(w.y, -np.asarray(w.z))


def test_gradient_wrt_alip_state(planner, feasible_set):
  inp, _, _ = feasible_set
  sub = {k: v[:6] for k, v in inp.items()}
  fwd = lambda m: (lambda x, *a: m.solve(x, *a).u_fp)  # noqa: E731
  jac32 = jax.jit(jax.vmap(jax.jacrev(fwd(planner))))(*_args(sub))
  assert np.all(np.isfinite(jac32))
  with jax.enable_x64(True):
    m64 = mpc.make_mpc(CFG, jnp.float64)
    a64 = _args(sub, jnp.float64)
    jac64 = np.asarray(jax.jit(jax.vmap(jax.jacrev(fwd(m64))))(*a64))
    f64 = jax.jit(jax.vmap(fwd(m64)))
    fd = np.zeros_like(jac64)
    for j, h in enumerate([1e-6, 1e-6, 1e-4, 1e-4]):
      d = jnp.zeros(4).at[j].set(h)
      fd[:, :, j] = (np.asarray(f64(a64[0] + d, *a64[1:]))
                     - np.asarray(f64(a64[0] - d, *a64[1:]))) / (2 * h)
  np.testing.assert_allclose(jac64, fd, rtol=0, atol=2e-10)  # measured 2.2e-11
  np.testing.assert_allclose(jac32, jac64, rtol=0, atol=1.5e-6)  # measured 3.7e-7
  assert np.abs(jac64).max() > 0.5  # u_fp does depend on the state
