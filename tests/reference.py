"""Float64 OSQP references for the tests (host only; osqp is a test dependency, not the library's).

`reference_solve` solves one QP  min 1/2 x'Px + q'x  s.t.  l <= Cx <= u  (soft rows via slacks,
optional E x = e) by OSQP at eps 1e-9 with polishing; `reference_plan` solves a batch of ALIP-MPC
QPs with it (the float64 QP data comes from `mpc.AlipMpc` in x64 mode).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import osqp
import scipy.sparse as sp

from mjx_draco import mpc
from mjx_draco import qp


def reference_solve(
    P: np.ndarray, q: np.ndarray, C: np.ndarray, l: np.ndarray, u: np.ndarray,
    *, soft_weight: np.ndarray | float | None = None,
    E: np.ndarray | None = None, e: np.ndarray | None = None,
    eps: float = 1e-9,
) -> tuple[np.ndarray, str]:
  """Float64 reference by OSQP (eps 1e-9, polish); soft rows via slacks."""
  P = np.asarray(P, np.float64)
  q = np.asarray(q, np.float64)
  C = np.asarray(C, np.float64)
  l = np.asarray(l, np.float64)
  u = np.asarray(u, np.float64)
  n, m = P.shape[0], C.shape[0]
  w = np.full(m, np.inf) if soft_weight is None else np.broadcast_to(
      np.asarray(soft_weight, np.float64), (m,))
  soft = np.isfinite(w)
  ns = int(soft.sum())
  # 1/2 w dist^2(Cx, [l, u]) = min_s 1/2 w s^2  s.t.  l <= Cx - s <= u.
  P2 = np.zeros((n + ns, n + ns))
  P2[:n, :n] = P
  P2[n:, n:] = np.diag(w[soft])
  S = np.zeros((m, ns))
  S[np.flatnonzero(soft), np.arange(ns)] = -1.0
  A, lo, hi = np.concatenate([C, S], 1), l, u
  if E is not None:
    E = np.asarray(E, np.float64)
    e = np.asarray(e, np.float64)
    A = np.concatenate([A, np.pad(E, ((0, 0), (0, ns)))])
    lo, hi = np.concatenate([lo, e]), np.concatenate([hi, e])
  lo = np.where(lo <= -qp.INF, -np.inf, lo)
  hi = np.where(hi >= qp.INF, np.inf, hi)
  solver = osqp.OSQP()
  solver.setup(sp.triu(sp.csc_matrix(P2), format="csc"),
               np.concatenate([q, np.zeros(ns)]), sp.csc_matrix(A), lo, hi,
               eps_abs=eps, eps_rel=eps, polishing=True, max_iter=1_000_000,
               verbose=False)
  res = solver.solve(raise_error=False)
  return np.asarray(res.x[:n]), str(res.info.status)


def reference_plan(cfg: mpc.MpcConfig, inputs: dict[str, np.ndarray],
                   soft: bool = True,
                   eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray, dict]:
  """Float64 OSQP solution U (n, 2 Ns), solved flags (n,), float64 QP data."""
  with jax.enable_x64(True):
    m64 = mpc.AlipMpc(cfg, jnp.float64)
    f = jax.vmap(lambda x, t, s, ly, lx, kx, ky: m64.qp_data(x, t, s, ly, lx,
                                                             kx, ky))
    q, l, u = (np.asarray(a) for a in f(*(np.asarray(inputs[k], np.float64)
                                          for k in ("x_cm", "t_r", "sigma0",
                                                    "ly_des", "lx_offset",
                                                    "k_x", "k_y"))))
  w = np.full(m64.mats.C.shape[0], np.inf)
  if soft and cfg.soft_weight is not None:
    w[:cfg.n_state_rows] = cfg.soft_weight
  H, C = m64.mats.H, m64.mats.C
  U, ok = [], []
  for i in range(q.shape[0]):
    x, status = reference_solve(H, q[i], C, l[i], u[i], soft_weight=w, eps=eps)
    U.append(x if x is not None and status == "solved" else np.full(H.shape[0], np.nan))
    ok.append(status == "solved")
  return np.array(U), np.array(ok), dict(H=H, C=C, q=q, l=l, u=u, w=w)
