"""ADMM QP solver vs a float64 OSQP reference on random instances."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval.reference import reference_solve
from mjx_draco import qp

INF = qp.INF
N_INST = 120
ITERS = 2000  # generic random QPs with a fixed scalar rho need many iterations
RHO = 3.0


def _random_qps(rng, count, n=8, m=16, p_eq=0, soft=False, eq_rows=0):
  """Random QPs with active constraints around a feasible point (optionally soft/infeasible).

  eq_rows: the first eq_rows rows of C get l = u (equality rows inside C).
  """
  out = []
  for _ in range(count):
    a = rng.normal(size=(n, n))
    P = a.T @ a / n + 0.5 * np.eye(n)
    q = rng.normal(size=n) * 5.0  # unconstrained optimum far outside: active rows
    C = rng.normal(size=(m, n))
    x0 = rng.normal(size=n) * 0.3
    cx = C @ x0
    l = cx - rng.uniform(0.05, 1.0, m)
    u = cx + rng.uniform(0.05, 1.0, m)
    r = rng.uniform(size=m)
    l = np.where(r < 0.2, -INF, l)  # one-sided rows
    u = np.where((r >= 0.2) & (r < 0.4), INF, u)
    l[:eq_rows] = u[:eq_rows] = cx[:eq_rows]
    w = np.full(m, np.inf)
    if soft:
      # Rows 0..k-1 and k..2k-1 share C but have disjoint intervals: infeasible if hard.
      k = m // 4
      w[:2 * k] = rng.uniform(10.0, 100.0, 2 * k)
      C[k:2 * k] = C[:k]
      cx = C @ x0
      l[:k], u[:k] = cx[:k] + 0.2, cx[:k] + 0.5
      l[k:2 * k], u[k:2 * k] = cx[k:2 * k] - 0.5, cx[k:2 * k] - 0.2
    E = rng.normal(size=(p_eq, n))
    out.append((P, q, C, l, u, w, E, E @ x0))
  return [np.array(v) for v in zip(*out)]


def _reference(P, q, C, l, u, w=None, E=None, e=None):
  """OSQP float64 solutions; asserts status == solved."""
  xs = []
  for i in range(P.shape[0]):
    x, status = reference_solve(
        P[i], q[i], C[i], l[i], u[i],
        soft_weight=None if w is None else w[i],
        E=None if E is None else E[i], e=None if e is None else e[i])
    assert status == "solved", status
    xs.append(x)
  return np.array(xs)


def _soft_objective(P, q, C, l, u, w, x):
  """1/2 x'Px + q'x + sum 1/2 w dist^2 over soft rows (float64)."""
  cx = np.einsum("bij,bj->bi", C, x)
  d = np.maximum(l - cx, 0) + np.maximum(cx - u, 0)
  pen = 0.0 if w is None else 0.5 * np.sum(np.where(np.isinf(w), 0, w) * d**2, 1)
  hard = np.ones_like(d, bool) if w is None else np.isinf(w)
  obj = 0.5 * np.einsum("bi,bij,bj->b", x, P, x) + np.einsum("bi,bi->b", q, x)
  return obj + pen, np.max(np.where(hard, d, 0.0), 1)


def _check(name, data, ref, sol, w=None, *, x_tol, p95_tol, gap_tol, viol_tol):
  """Compare x, objective and violation of ADMM vs reference and print stats.

  The bounds passed by the tests sit 3-4x above the values measured on CPU (in comments).
  """
  P, q, C, l, u = data
  x = np.asarray(sol.x, np.float64)
  err = np.abs(x - ref).max(1)
  f_a, v_a = _soft_objective(P, q, C, l, u, w, x)
  f_r, v_r = _soft_objective(P, q, C, l, u, w, ref)
  gap = np.abs(f_a - f_r) / (1.0 + np.abs(f_r))
  print(f"\n[{name}] n={len(x)}  |x-x_ref|_inf p95 {np.percentile(err, 95):.2e} "
        f"max {err.max():.2e}  obj gap max {gap.max():.2e}  hard viol max "
        f"{v_a.max():.2e} (ref {v_r.max():.2e})  prim {np.max(sol.prim_res):.1e} "
        f"dual {np.max(sol.dual_res):.1e}")
  assert np.all(np.isfinite(x))
  assert np.percentile(err, 95) < p95_tol
  assert err.max() < x_tol
  assert gap.max() < gap_tol
  assert v_a.max() < viol_tol


@functools.cache
def _batched_solver(iters, soft, eq, method="chol"):
  """One compiled vmapped qp.solve per option combination."""
  def one(P, q, C, l, u, w, E, e):
    return qp.solve(P, q, C, l, u, iters=iters, rho=RHO,
                    soft_weight=w if soft else None,
                    E=E if eq else None, e=e if eq else None, method=method)
  return jax.jit(jax.vmap(one))


def _run(data, iters=ITERS, soft=False, eq=False, method="chol"):
  f = _batched_solver(iters, soft, eq, method)
  return f(*(jnp.asarray(a, jnp.float32) for a in data))


@pytest.fixture(scope="module")
def plain_set():
  data = _random_qps(np.random.default_rng(0), N_INST)
  return data, _reference(*data[:5])


def test_feasible_active(plain_set):
  data, ref = plain_set
  P, q, C, l, u = data[:5]
  cx = np.einsum("bij,bj->bi", C, ref)
  active = (np.abs(cx - l) < 1e-6) | (np.abs(cx - u) < 1e-6)
  assert active.any(1).mean() > 0.9  # almost every instance has active rows
  # measured: |dx| p95 2.7e-6, max 8.3e-5, objective gap 2.1e-5, violation 6.8e-5
  _check("feasible", (P, q, C, l, u), ref, _run(data), p95_tol=1e-5, x_tol=3e-4, gap_tol=8e-5,
         viol_tol=2.5e-4)


def test_inverse_factor_matches_cholesky(plain_set):
  data, _ = plain_set
  a = _run(data, iters=200)
  b = _run(data, iters=200, method="inv")
  np.testing.assert_allclose(a.x, b.x, atol=2e-5)  # measured 4.4e-6


def test_infeasible_soft_rows():
  data = _random_qps(np.random.default_rng(1), N_INST, soft=True)
  P, q, C, l, u, w = data[:6]
  hard_status = [reference_solve(P[i], q[i], C[i], l[i], u[i])[1]
                 for i in range(5)]
  assert all("infeasible" in s for s in hard_status), hard_status
  ref = _reference(P, q, C, l, u, w)
  # measured: p95 2.5e-6, max 3.9e-6, gap 9.1e-6, hard-row violation 3.4e-6
  _check("infeasible+soft", (P, q, C, l, u), ref, _run(data, soft=True), w=w, p95_tol=1e-5,
         x_tol=1.5e-5, gap_tol=3e-5, viol_tol=1.2e-5)


def test_exact_equality():
  data = _random_qps(np.random.default_rng(2), N_INST, p_eq=3)
  P, q, C, l, u, _, E, e = data
  ref = _reference(P, q, C, l, u, E=E, e=e)
  sol = _run(data, eq=True)
  # measured: p95 1.0e-6, max 3.7e-6, gap 5.2e-6, violation 1.3e-6
  _check("equality", (P, q, C, l, u), ref, sol, p95_tol=4e-6, x_tol=1.5e-5, gap_tol=2e-5,
         viol_tol=5e-6)
  eq_res = np.abs(np.einsum("bij,bj->bi", E, np.asarray(sol.x)) - e).max()
  assert eq_res < 5e-6, eq_res  # measured 1.3e-6
  # nu is the equality multiplier: KKT stationarity holds.
  assert np.max(sol.dual_res) < 1e-4  # measured 1.8e-5


def test_exact_equality_wbc_size():
  """n=43 variables, 6 equality rows, 50 inequality rows (WBC-shaped)."""
  data = _random_qps(np.random.default_rng(3), 100, n=43, m=50, p_eq=6)
  P, q, C, l, u, _, E, e = data
  ref = _reference(P, q, C, l, u, E=E, e=e)
  # measured: p95 2.2e-5, max 7.4e-5, gap 2.8e-5, violation 2.3e-5
  _check("equality n=43", (P, q, C, l, u), ref, _run(data, iters=500, eq=True),
         x_tol=3e-4, p95_tol=8e-5, gap_tol=1e-4, viol_tol=8e-5)


def test_warm_start_and_residuals(plain_set):
  data, ref = plain_set
  d = [jnp.asarray(a[0], jnp.float32) for a in data]
  P, q, C, l, u = d[:5]
  run = jax.jit(lambda w, iters: qp.solve(P, q, C, l, u, iters=iters, rho=RHO,
                                          warm=w), static_argnums=1)
  cold = (jnp.zeros(8), jnp.zeros(16), jnp.zeros(16))
  s1 = run(cold, 50)
  s2 = run(s1[:3], 50)
  s3 = run(cold, 100)
  # Warm-starting 50 + 50 iterations equals 100 cold iterations (same ADMM state).
  np.testing.assert_allclose(s2.x, s3.x, atol=1e-6)  # measured: identical
  assert float(s2.prim_res) <= float(s1.prim_res) + 1e-6
  assert s1.x.shape == (8,) and s1.z.shape == (16,) and s1.y.shape == (16,)
  assert s1.nu.shape == (0,)


def test_batched_equals_unbatched(plain_set):
  data, _ = plain_set
  batched = _run(data, iters=300)
  one = jax.jit(lambda *a: qp.solve(*a, iters=300, rho=RHO))
  for i in range(3):
    s = one(*(jnp.asarray(a[i], jnp.float32) for a in data[:5]))
    np.testing.assert_allclose(s.x, batched.x[i], rtol=1e-5, atol=1e-6)


def test_gradient_through_unrolled_loop(plain_set):
  data, _ = plain_set
  P, q, C, l, u = (jnp.asarray(a[0], jnp.float32) for a in data[:5])

  @jax.jit
  def f(qv):
    return jnp.sum(qp.solve(P, qv, C, l, u, iters=300, rho=RHO).x ** 2)

  g = jax.jit(jax.grad(f))(q)
  assert np.all(np.isfinite(g))
  h = 1e-2
  for j in range(3):
    d = jnp.zeros_like(q).at[j].set(h)
    fd = (f(q + d) - f(q - d)) / (2 * h)
    # measured relative differences 1.4e-4 .. 3.9e-4 (float32 central differences, h = 1e-2)
    assert abs(float(fd) - float(g[j])) < 2e-3 * (1 + abs(float(g[j]))), (fd, g[j])


def _rel_err(x, ref):
  """max |x - x_ref| / max |x_ref| per instance."""
  return np.abs(np.asarray(x, np.float64) - ref).max(1) / np.abs(ref).max(1)


@pytest.mark.parametrize("case, size, bounds", [
    # (n, m, p) and (p95, max) bounds on the relative error, ~3-4x the measured values below.
    ("mpc", dict(n=8, m=32), (1e-4, 1.2e-2)),
    ("wbc_E", dict(n=43, m=53, p_eq=6), (2e-5, 6e-4)),
    ("wbc_rows", dict(n=43, m=59, eq_rows=6), (4e-4, 2e-3)),
])
def test_default_adaptive_rho_converges(case, size, bounds):
  """qp.solve with its defaults (no rho, no iters: adaptive rho) converges on generic QPs.

  60 random well-conditioned float32 QPs per size (P = A'A/n + 0.5 I, active rows, one-sided
  rows), relative error max|x - x_ref| / max|x_ref| against float64 OSQP (eps 1e-9), measured
  (median / p95 / max, and how many of 60 exceed 1e-2):

  | size | old default (rho 0.1 fixed) 50 it | rho 0.1, 2000 it | adaptive, 500 it (new default) |
  |---|---|---|---|
  | MPC n=8, m=32 | 1.2e-1 / 4.4e-1 / 5.1e-1, 60 | 7.5e-7 / 2.2e-2 / 6.0e-2, 5 | 4.3e-7 / 2.7e-5 / 3.6e-3, 0 |
  | WBC n=43, m=53 + E (6) | 6.9e-2 / 1.8e-1 / 2.2e-1, 60 | 2.2e-6 / 1.2e-4 / 3.9e-3, 0 | 1.9e-6 / 4.1e-6 / 1.6e-4, 0 |
  | WBC n=43, m=59 (6 l=u) | 9.1e-2 / 1.8e-1 / 2.6e-1, 60 | 2.1e-6 / 1.4e-4 / 3.6e-3, 0 | 3.2e-5 / 9.9e-5 / 5.2e-4, 0 |

  Adaptive at 200 / 300 iterations: MPC max 2.0e-2 / 1.1e-2, WBC-E max 1.1e-3 / 6.9e-4. The
  l = u rows get 1e2 rho (OSQP: 1e3, which in float32 leaves a floor of ~3e-4 median).
  """
  seed = {"mpc": 100, "wbc_E": 101, "wbc_rows": 102}[case]
  data = _random_qps(np.random.default_rng(seed), 60, **size)
  P, q, C, l, u, _, E, e = data
  eq = size.get("p_eq", 0) > 0
  ref = _reference(P, q, C, l, u, E=E if eq else None, e=e if eq else None)

  def one(P, q, C, l, u, E, e):
    return qp.solve(P, q, C, l, u, E=E if eq else None, e=e if eq else None)

  sol = jax.jit(jax.vmap(one))(*(jnp.asarray(a, jnp.float32) for a in (P, q, C, l, u, E, e)))
  err = _rel_err(sol.x, ref)
  print(f"\n[adaptive rho, {case}] rel. error median {np.median(err):.1e} "
        f"p95 {np.percentile(err, 95):.1e} max {err.max():.1e}")
  assert np.percentile(err, 95) < bounds[0]
  assert err.max() < bounds[1]


def test_explicit_rho_is_one_fixed_factorisation(plain_set):
  """With rho given, solve = factorize + solve_factored (the MPC/WBC path), bit for bit."""
  data, _ = plain_set
  P, q, C, l, u = (jnp.asarray(a[0], jnp.float32) for a in data[:5])
  rho = jnp.linspace(0.5, 2.0, C.shape[0])
  args = (P, q, C, l, u, rho)
  a = jax.jit(lambda P, q, C, l, u, r: qp.solve(P, q, C, l, u, iters=37, rho=r, alpha=1.3,
                                                 sigma=1e-4))(*args)
  b = jax.jit(lambda P, q, C, l, u, r: qp.solve_factored(
      qp.factorize(P, C, r, 1e-4), q, l, u, iters=37, alpha=1.3))(*args)
  for x, y in zip(a, b):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  # and without iters: the old default of 50 iterations
  c = jax.jit(lambda P, q, C, l, u, r: qp.solve(P, q, C, l, u, rho=r))(*args)
  d = jax.jit(lambda P, q, C, l, u, r: qp.solve_factored(qp.factorize(P, C, r), q, l, u,
                                                          iters=50))(*args)
  np.testing.assert_array_equal(np.asarray(c.x), np.asarray(d.x))


# ---------------------------------------------------------------------------
# The ADMM iteration itself, against an independent NumPy implementation of OSQP's
# Algorithm 1 (Stellato et al. 2020) in its KKT form, float64. Any change to how
# alpha, sigma, rho (per row), the soft-row prox, warm starts or the equality rows
# enter the iteration shows up in the iterates after a few steps.


def _np_admm(P, q, C, l, u, rho, sigma, alpha, iters, x, z, y, w=None, E=None, e=None):
  """OSQP Alg. 1: solve the KKT system for (x~, nu), z~ = z + (nu - y) / rho, relax, project."""
  n, m = P.shape[0], C.shape[0]
  p = 0 if E is None else E.shape[0]
  rho = np.broadcast_to(rho, (m,)).astype(float)
  nu_eq = np.zeros(p)
  for _ in range(iters):
    # [P + sigma I, C', E'; C, -R^-1, 0; E, 0, 0] [x~; nu; mu] = [sigma x - q; z - y / rho; e]
    K = np.zeros((n + m + p, n + m + p))
    K[:n, :n] = P + sigma * np.eye(n)
    K[:n, n:n + m] = C.T
    K[n:n + m, :n] = C
    K[n:n + m, n:n + m] = -np.diag(1.0 / rho)
    rhs = np.concatenate([sigma * x - q, z - y / rho, np.zeros(p)])
    if p:
      K[:n, n + m:] = E.T
      K[n + m:, :n] = E
      rhs[n + m:] = e
    sol = np.linalg.solve(K, rhs)
    xt, nu, nu_eq = sol[:n], sol[n:n + m], sol[n + m:]
    zt = z + (nu - y) / rho
    x_new = alpha * xt + (1 - alpha) * x
    v = alpha * zt + (1 - alpha) * z + y / rho
    proj = np.clip(v, l, u)
    if w is not None:  # prox of 1/2 w dist^2: argmin_z w/2 dist^2(z) + rho/2 (z - v)^2
      wf = np.where(np.isinf(w), 1e300, w)
      proj = np.where(np.isinf(w), proj, (wf * proj + rho * v) / (wf + rho))
    y = y + rho * (alpha * zt + (1 - alpha) * z - proj)
    x, z = x_new, proj
  prim = np.abs(C @ x - z).max()
  grad = P @ x + q + C.T @ y
  if p:
    prim = max(prim, np.abs(E @ x - e).max())
    grad = grad + E.T @ nu_eq
  return x, z, y, nu_eq, prim, np.abs(grad).max()


def _iterate_problem(seed, soft=False, p_eq=0):
  data = _random_qps(np.random.default_rng(seed), 1, soft=soft, p_eq=p_eq)
  P, q, C, l, u, w, E, e = (a[0] for a in data)
  rng = np.random.default_rng(seed + 100)
  warm = (rng.normal(size=8) * 0.2, rng.normal(size=16) * 0.2, rng.normal(size=16) * 0.5)
  rho = rng.uniform(0.3, 3.0, 16)  # per row: a swapped or scalarised rho changes the iterates
  return P, q, C, l, u, w, E, e, warm, rho


@pytest.mark.parametrize("variant, alpha, sigma", [
    ("hard", 1.6, 1e-6), ("hard", 1.0, 1e-6), ("hard", 1.3, 0.3), ("soft", 1.6, 1e-6),
    ("soft", 1.3, 0.3), ("equality", 1.6, 1e-6), ("equality", 1.3, 0.3)])
def test_iterates_match_numpy_osqp(variant, alpha, sigma):
  P, q, C, l, u, w, E, e, warm, rho = _iterate_problem(
      7, soft=variant == "soft", p_eq=3 if variant == "equality" else 0)
  w = w if variant == "soft" else None
  E, e = (E, e) if variant == "equality" else (None, None)
  with jax.enable_x64(True):
    for iters in (2, 12):
      ref = _np_admm(P, q, C, l, u, rho, sigma, alpha, iters, *warm, w=w, E=E, e=e)
      for method in ("chol", "inv"):
        got = qp.solve(P, q, C, l, u, iters=iters, rho=rho, alpha=alpha, sigma=sigma,
                       soft_weight=w, E=E, e=e, warm=warm, method=method)
        names = ("x", "z", "y", "nu", "prim_res", "dual_res")
        for name, a, b in zip(names, (got.x, got.z, got.y, got.nu, got.prim_res, got.dual_res), ref):
          np.testing.assert_allclose(np.asarray(a), b, rtol=1e-9, atol=1e-10,
                                     err_msg=f"{variant} {method} it={iters} {name}")
      # The host factorisation (MPC path) runs the same iteration.
      f = qp.factorize_host(P, C, rho, sigma, E, dtype=jnp.float64)
      got = qp.solve_factored(f, q, l, u, iters=iters, alpha=alpha, soft_weight=w, e=e, warm=warm)
      np.testing.assert_allclose(np.asarray(got.x), ref[0], rtol=1e-9, atol=1e-10)
      np.testing.assert_allclose(np.asarray(got.y), ref[2], rtol=1e-9, atol=1e-10)


def test_settings_matter():
  """The test above can fail: alpha, sigma and rho each change the 3-iteration iterate."""
  P, q, C, l, u, _, _, _, warm, rho = _iterate_problem(7)
  base = _np_admm(P, q, C, l, u, rho, 1e-6, 1.6, 3, *warm)[0]
  for other in (_np_admm(P, q, C, l, u, rho, 1e-6, 1.5, 3, *warm)[0],
                _np_admm(P, q, C, l, u, rho, 1e-4, 1.6, 3, *warm)[0],
                _np_admm(P, q, C, l, u, rho[::-1], 1e-6, 1.6, 3, *warm)[0]):
    assert np.abs(other - base).max() > 1e-6


def test_adaptive_schedule_matches_numpy():
  """Default (adaptive) solve: segments of 25 iterations, rho_bar from OSQP's rule between them.

  Reference: per-row rho = rho_bar (1e2 rho_bar on l = u rows, 1e-6 on free rows), rho_bar
  starts at 0.1 and becomes rho_bar sqrt((r_p / max(|Cx|, |z|)) / (r_d / max(|Px|, |C'y|, |q|))),
  clipped to [1e-6, 1e6], after every segment but the last (docs/REFERENCE.md §3.1).
  """
  P, q, C, l, u, _, _, _, _, _ = _iterate_problem(8)
  l[0] = u[0] = 0.5 * (np.clip(l[0], -1, 1) + np.clip(u[0], -1, 1))  # an equality row
  l[1], u[1] = -INF, INF
  m = C.shape[0]
  x, z, y = np.zeros(8), np.zeros(m), np.zeros(m)
  rho_bar = 0.1
  nseg = 3
  for k in range(nseg):
    rho = np.where(np.abs(u - l) < 1e-6, 1e2 * rho_bar, rho_bar)
    rho = np.where((l <= -INF) & (u >= INF), 1e-6, rho)
    x, z, y, _, prim, dual = _np_admm(P, q, C, l, u, rho, 1e-6, 1.6, 25, x, z, y)
    if k < nseg - 1:
      rp = prim / max(np.abs(C @ x).max(), np.abs(z).max())
      rd = dual / max(np.abs(P @ x).max(), np.abs(C.T @ y).max(), np.abs(q).max())
      rho_bar = float(np.clip(rho_bar * np.sqrt(rp / rd), 1e-6, 1e6))
  with jax.enable_x64(True):
    got = qp.solve(P, q, C, l, u, iters=25 * nseg)
  np.testing.assert_allclose(np.asarray(got.x), x, rtol=1e-8, atol=1e-9)
  np.testing.assert_allclose(np.asarray(got.y), y, rtol=1e-8, atol=1e-9)
  assert abs(rho_bar - 0.1) > 1e-3  # rho did adapt


def test_reduced_pallas_kernel_matches_matmul_and_osqp():
  """solve_reduced with matvec="pallas" (the one-kernel ADMM loop, interpreted on CPU; compiled with
  Triton on a GPU) vs the same iterations as matmuls, and both vs float64 OSQP, on WBC-sized QPs with
  exact equalities and soft rows (n=43, m=50 padded to 64 in the kernel, 6 equality rows)."""
  data = _random_qps(np.random.default_rng(4), 16, n=43, m=50, p_eq=6, soft=True)
  P, q, C, l, u, w, E, e = data
  ref = np.array([reference_solve(P[i], q[i], C[i], l[i], u[i], soft_weight=w[i], E=E[i], e=e[i])[0]
                  for i in range(len(P))])

  def solver(matvec):
    return jax.jit(jax.vmap(lambda *a: qp.solve_reduced(*a[:5], a[6], a[7], rho=RHO, iters=500,
                                                       soft_weight=a[5], matvec=matvec)))

  args = [jnp.asarray(a, jnp.float32) for a in data]
  dot, pallas = solver("dot")(*args), solver("pallas")(*args)
  # measured (CPU, float32): max |dx| 4.8e-6, |dz| 3.1e-5, |dy| 1.2e-5 (|x| up to 5.5, |z| 28, |y| 21)
  for a, b, tol in ((dot.x, pallas.x, 3e-5), (dot.z, pallas.z, 2e-4), (dot.y, pallas.y, 1e-4)):
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=tol)
  # measured: p95 5.4e-5, max 5.5e-5, gap 5.3e-6, violation 5.2e-6
  _check("reduced pallas", (P, q, C, l, u), ref, pallas, w, x_tol=2e-4, p95_tol=2e-4, gap_tol=2e-5, viol_tol=2e-5)
