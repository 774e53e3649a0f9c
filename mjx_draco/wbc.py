"""Whole-body controller: weighted task-space inverse dynamics QP (IHWBC-style) for ONE env.

Decision variables x = [nu_dd (31); F_L (6); F_R (6)]: reduced accelerations (the rolling-knee
coupling q_jp = q_jd eliminated, qvel = T nu) and one wrench per sole in the sole's own axes,
ordered (tau_x, tau_y, tau_z, f_x, f_y, f_z). The problem has the same size in every contact
state: a swing foot only gets F_z^max = 0, which forces its whole wrench to zero.

  min  1/2 sum_t w_t |J_t nu_dd - a_t|^2 + 1/2 lambda nu_dd' M_r nu_dd + 1/2 F' Lambda F
  s.t. [M_r nu_dd + h_r - J_c' F]_{0:6} = 0                  (floating base, exact)
       0 <= cone rows(F_i) , f_z,i <= F_z^max,i               (Caron's wrench cone, 17 rows a foot)
       tau_min <= [M_r nu_dd + h_r - J_c' F]_{6:} <= tau_max  (motor limits)

Torques: tau = [M_r nu_dd + h_r - J_c' F]_{6:}; reduced coordinates 6..30 are exactly the 25
motors in actuator order (checked in Wbc.__init__). Forces are scaled (x holds F / force_scale) so that
a float32 ADMM sees numbers of similar size. Solved by the exact-equality ADMM of qp.py in its reduced-operator
form (qp.solve_reduced: per rho segment one 59 x 59 operator, then one matrix-vector product per iteration),
warm-started from the previous tick, in 2 segments with OSQP's adaptive-rho rule after each and the scalar
rho carried to the next tick (restarted, with the duals, at a contact switch), and a small rho on rows that
look inactive (Wbc.solve_qp). A solve whose primal residual stays above max_residual is flagged unconverged
and still applies its own torque (clipped to the motor limits); only a non-finite one falls back to the
previous torque. Against a float64 optimum this gives 0.002 N m median / 0.11 p95 torque error along a walk;
see tests/test_wbc.py and docs/PERF.md for the measured numbers.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_draco import geometry, qp, robot


@dataclasses.dataclass(frozen=True)
class WbcConfig:
  """Task weights, gains and QP settings (defaults: the authors' DRACO 3 simulation values)."""

  w_com_xy: float = 1000.0  # used only where refs.com_xy_on = 1 (standing); 0 in ALIP walking
  kp_com_xy: float = 200.0
  kd_com_xy: float = 10.0
  w_com_z: float = 9000.0
  kp_com_z: float = 1000.0
  kd_com_z: float = 50.0
  w_torso: float = 7000.0
  kp_torso: tuple = (250.0, 250.0, 200.0)
  kd_torso: tuple = (31.0, 31.0, 20.0)
  w_stance_pos: float = 9000.0
  w_stance_ori: float = 7000.0
  w_swing_pos: float = 8000.0
  w_swing_ori: float = 6000.0
  kp_foot_pos: tuple = (500.0, 500.0, 500.0)
  kd_foot_pos: tuple = (25.0, 25.0, 100.0)
  kp_foot_ori: float = 400.0
  kd_foot_ori: float = 40.0
  w_upper: float = 500.0
  kp_upper: tuple = (100.0, 100.0, 100.0, 50.0, 40.0, 40.0, 100.0, 100.0, 100.0, 100.0, 50.0, 40.0, 40.0)
  kd_upper: tuple = (15.0, 15.0, 15.0, 7.0, 5.0, 5.0, 20.0, 15.0, 15.0, 15.0, 5.0, 4.0, 4.0)
  w_leg_posture: float = 0.0  # optional weak leg joint posture task (null-space drift)
  lambda_qdd: float = 5e-6
  # Wrench regularisation (SI units). The sole-torque weight follows ALIP's zero-ankle-torque model
  # and, with the force weight, gives curvature to the flat directions of the QP (CoM-xy acceleration in
  # single support, internal forces in double support) so that a 50-iteration ADMM converges on them.
  lambda_torque: float = 1e-1  # on (tau_x, tau_y, tau_z)
  lambda_force: float = 1e-3  # on (f_x, f_y, f_z)
  mu: float = 0.4
  foot_half_length: float = 0.08
  foot_half_width: float = 0.04
  torque_limits: bool = True
  swing_base_free: bool = True  # zero the floating-base columns of the swing-foot Jacobians
  force_scale: float = 100.0
  cost_scale: float = 1e-3
  iters: int = 50
  rho: float = 5e-2  # initial rho of every tick
  alpha: float = 1.6
  sigma: float = 1e-6
  rho_eq_factor: float = 1e3  # rho multiplier of rows with lo == hi (OSQP's rule)
  # Adaptive rho: `iters` are run in `rho_segments` segments; after each one the scalar rho is updated by OSQP's
  # rule rho * sqrt(rel. primal / rel. dual residual), clipped to rho_range, and the reduced operator of
  # qp.solve_reduced is formed again (one 43 x 43 Cholesky). The rho after the last segment is carried to the next
  # tick in the warm start; a contact switch restarts it from `rho` and resets the duals. 1 = one segment a tick
  # (the opt-in fast setting, docs/PERF.md).
  rho_segments: int = 2
  # The ADMM loop's matrix-vector product (qp.solve_reduced): "dot" or "pallas"; "auto": "pallas" (one fused kernel
  # of all iterations; 2.4x faster WBC solve on an H100, docs/PERF.md) when jax's default backend is a GPU, else
  # "dot". The Pallas kernel has no reverse-mode rule: the differentiable env uses "dot".
  matvec: str = "auto"
  rho_range: tuple = (1e-3, 1e3)
  # Rows whose dual (warm start, then each segment's) is below active_dual and that are not violated by
  # more than active_violation get rho * rho_inactive_factor:
  # an inactive row then hardly stiffens K, which otherwise slows the flat directions by rho / curvature.
  rho_inactive_factor: float = 1e-2
  active_dual: float = 1e-5
  active_violation: float = 1e-4
  swing_wrench_penalty: float = 1e2  # extra quadratic weight on a swing foot's (scaled) wrench
  # A solve whose scaled primal residual exceeds this counts as unconverged; it still applies its own torque,
  # clipped to the motor limits, and its iterates stay the warm start (ADMM goes on converging over the next ticks).
  # Only a non-finite solve falls back to the previous torque.
  max_residual: float = 1.0


class WbcRefs(NamedTuple):
  """Task references for one tick (world frame)."""

  com_z: jnp.ndarray  # () desired CoM height (world)
  torso_R: jnp.ndarray  # (3, 3)
  torso_w: jnp.ndarray  # (3,) desired angular velocity
  foot_pos: jnp.ndarray  # (2, 3) [left, right]
  foot_vel: jnp.ndarray  # (2, 3)
  foot_acc: jnp.ndarray  # (2, 3)
  foot_R: jnp.ndarray  # (2, 3, 3)
  foot_w: jnp.ndarray  # (2, 3)
  swing: jnp.ndarray  # (2,) 1.0 where the foot swings (swing weights), 0.0 in stance
  fz_max: jnp.ndarray  # (2,) normal-force upper bound per foot (0 for a swing foot)
  upper_q: jnp.ndarray  # (13,) upper-body posture
  com_xy: jnp.ndarray  # (2,) desired CoM xy (used when com_xy_on)
  com_xy_on: jnp.ndarray  # () 1.0 to track com_xy (balance), 0.0 to leave it free (ALIP walking)


class WbcWarm(NamedTuple):
  """What one tick hands the next: the ADMM iterates, the scalar rho and the contact signature it was solved
  with (a contact switch restarts rho from cfg.rho)."""
  x: jnp.ndarray
  z: jnp.ndarray
  y: jnp.ndarray
  rho: jnp.ndarray
  signature: jnp.ndarray


class WbcOut(NamedTuple):
  """Solver output and diagnostics."""

  tau: jnp.ndarray  # (25,) motor torques
  forces: jnp.ndarray  # (2, 6) sole wrenches (local axes; tau then f)
  qdd: jnp.ndarray  # (nv,) commanded accelerations (full coordinates)
  warm: "WbcWarm"  # the next tick's warm start
  fallback: jnp.ndarray  # () bool, the previous torque was used (a non-finite solve)
  prim_res: jnp.ndarray
  dual_res: jnp.ndarray
  problem: "WbcQP"  # the QP that was solved (diagnostics, tests; dropped by XLA when unused)
  unconverged: jnp.ndarray  # () bool, finite but prim_res > max_residual
  torque_limited: jnp.ndarray  # () bool, a motor-limit row is active at the returned point
  contact_limited: jnp.ndarray  # () bool, a wrench-cone row of a loaded foot is active


class WbcQP(NamedTuple):
  """One tick's QP: min 1/2 x'Px + q'x s.t. E x = e, lo <= G x <= hi; tau = A_tau x + h_tau."""

  P: jnp.ndarray
  q: jnp.ndarray
  E: jnp.ndarray
  e: jnp.ndarray
  G: jnp.ndarray
  lo: jnp.ndarray
  hi: jnp.ndarray
  A_tau: jnp.ndarray
  h_tau: jnp.ndarray
  scale: jnp.ndarray  # (12,) x[nr:] * scale = sole wrenches in SI units
  rho: jnp.ndarray  # (m,) per-row ADMM step size


def cone_matrix(mu: float, X: float, Y: float) -> np.ndarray:
  """(17, 6) rows U with U w >= 0 for a rectangular sole wrench w = (tau, f) (Caron et al. 2015).

  Row 0 is f_z itself (its upper bound is F_z^max); the rest are friction pyramid (4), CoP (4)
  and yaw-torque (8) rows.
  """
  rows = [[0, 0, 0, 0, 0, 1]]
  for s in (1, -1):
    rows.append([0, 0, 0, s, 0, mu])
    rows.append([0, 0, 0, 0, s, mu])
  for s in (1, -1):
    rows.append([s, 0, 0, 0, 0, Y])
    rows.append([0, s, 0, 0, 0, X])
  # tau_z + mu (X+Y) f_z - |Y f_x - mu tau_x| - |X f_y - mu tau_y| >= 0 and the mirrored one.
  for sz in (1, -1):
    for a in (1, -1):
      for b in (1, -1):
        rows.append([a * sz * mu, b * sz * mu, sz, -a * Y, -b * X, mu * (X + Y)])
  return np.array(rows, dtype=float)


class Wbc:
  """Constants of the WBC (NumPy, built once) and its per-tick solve."""

  def __init__(self, m, idx: robot.Index, cfg: WbcConfig = WbcConfig()):
    self.cfg, self.idx = cfg, idx
    self.T = jnp.asarray(idx.reduced_T, jnp.float32)
    self.nr = idx.reduced_T.shape[1]
    if not np.array_equal(idx.act_reduced, np.arange(6, self.nr)):
      raise ValueError("WBC expects the motors to drive reduced coordinates 6..nr-1 in order")
    self.n = self.nr + 12
    U = cone_matrix(cfg.mu, cfg.foot_half_length, cfg.foot_half_width)
    self.cone = jnp.asarray(U, jnp.float32)
    self.n_cone = U.shape[0]
    self.foot_body = idx.foot_body
    self.torso_body = idx.torso_body
    # Reduced index of each upper-body and leg dof.
    keep = list(idx.reduced_keep)
    self.upper_r = np.array([keep.index(v) for v in idx.upper_dof])
    legs = [v for v in idx.leg_dof.ravel() if v in keep]
    self.leg_r = np.array([keep.index(v) for v in legs])
    self.leg_qadr = np.array([idx.qadr[n] for n in _dof_names(idx, legs)])
    self.tau_lo = jnp.asarray(idx.ctrl_lo, jnp.float32)
    self.tau_hi = jnp.asarray(idx.ctrl_hi, jnp.float32)
    self.wrench_scale = jnp.asarray(np.where(np.arange(6) < 3, cfg.force_scale / 10.0, cfg.force_scale), jnp.float32)

  # --------------------------------------------------------------------------- kinematics

  def _com_jac(self, mx: mjx.Model, d: mjx.Data) -> jnp.ndarray:
    """(3, nv) whole-body CoM Jacobian from cdof: each dof moves the CoM of its subtree."""
    body = np.asarray(mx.dof_bodyid)
    root = np.asarray(mx.body_rootid)[body]
    sub_com = d.subtree_com[body]
    ang, lin = d.cdof[:, :3], d.cdof[:, 3:]
    v = lin + jnp.cross(ang, sub_com - d.subtree_com[root])
    w = jnp.asarray(mx.body_subtreemass)[body] / mx.body_mass.sum()
    return (w[:, None] * v).T

  def _site_jac(self, mx, d, body, point):
    jp, jr = mjx.jac(mx, d, point, body)
    return jp.T, jr.T

  # --------------------------------------------------------------------------- solve

  def build_qp(self, mx: mjx.Model, d: mjx.Data, refs: WbcRefs, q_leg_nominal: jnp.ndarray | None = None) -> "WbcQP":
    """The QP of one tick (scaled variables, unit-norm rows) from the current state."""
    cfg, idx, T = self.cfg, self.idx, self.T
    M = robot.full_m(idx, mx, d)
    h = d.qfrc_bias - d.qfrc_passive
    Mr = T.T @ M @ T
    hr = T.T @ h
    qd = d.qvel
    nur = qd[idx.reduced_keep]

    tasks_J, tasks_a, tasks_w = [], [], []

    def add(J, a, w):
      tasks_J.append(J @ T)
      tasks_a.append(a)
      tasks_w.append(jnp.broadcast_to(jnp.asarray(w, jnp.float32), a.shape))

    # CoM: height always; xy only while balancing.
    Jc = self._com_jac(mx, d)
    c = robot.com(mx, d)
    cz = c[2]
    vc = Jc @ qd
    vz = vc[2]
    add(Jc[:2], cfg.kp_com_xy * (refs.com_xy - c[:2]) - cfg.kd_com_xy * vc[:2], refs.com_xy_on * cfg.w_com_xy)
    add(Jc[2:3], jnp.atleast_1d(cfg.kp_com_z * (refs.com_z - cz) - cfg.kd_com_z * vz), cfg.w_com_z)

    # Torso orientation (gains in the yaw frame of the torso).
    R = d.site_xmat[idx.torso_site].reshape(3, 3)
    _, Jr_t = self._site_jac(mx, d, self.torso_body, d.site_xpos[idx.torso_site])
    w_t = Jr_t @ qd
    Ry = geometry.rot_z(geometry.heading(R))
    e = Ry.T @ geometry.rot_log(refs.torso_R @ R.T)
    ew = Ry.T @ (refs.torso_w - w_t)
    a_t = Ry @ (jnp.asarray(cfg.kp_torso) * e + jnp.asarray(cfg.kd_torso) * ew)
    add(Jr_t, a_t, cfg.w_torso)

    # Feet.
    Jcs = []
    for i in range(2):
      p = d.site_xpos[idx.foot_site[i]]
      Rf = d.site_xmat[idx.foot_site[i]].reshape(3, 3)
      Jp, Jr = self._site_jac(mx, d, self.foot_body[i], p)
      Jcs.append(jnp.concatenate([Rf.T @ Jr, Rf.T @ Jp], 0))  # wrench (tau, f) in sole axes
      sw = refs.swing[i]
      if cfg.swing_base_free:
        mask = jnp.ones(Jp.shape[1]).at[:6].set(1.0 - sw)
        Jp_t, Jr_t2 = Jp * mask, Jr * mask
      else:
        Jp_t, Jr_t2 = Jp, Jr
      v = Jp @ qd
      w = Jr @ qd
      a_p = refs.foot_acc[i] + jnp.asarray(cfg.kp_foot_pos) * (refs.foot_pos[i] - p) \
          + jnp.asarray(cfg.kd_foot_pos) * (refs.foot_vel[i] - v)
      a_r = cfg.kp_foot_ori * geometry.rot_log(refs.foot_R[i] @ Rf.T) + cfg.kd_foot_ori * (refs.foot_w[i] - w)
      add(Jp_t, a_p, sw * cfg.w_swing_pos + (1 - sw) * cfg.w_stance_pos)
      add(Jr_t2, a_r, sw * cfg.w_swing_ori + (1 - sw) * cfg.w_stance_ori)

    # Upper body posture (joint space: rows of the identity in reduced coordinates).
    q_up = d.qpos[idx.upper_qadr]
    a_up = jnp.asarray(cfg.kp_upper) * (refs.upper_q - q_up) - jnp.asarray(cfg.kd_upper) * nur[self.upper_r]
    Sel = jnp.zeros((13, self.nr)).at[jnp.arange(13), self.upper_r].set(1.0)
    tasks_J.append(Sel)
    tasks_a.append(a_up)
    tasks_w.append(jnp.full(13, cfg.w_upper))
    if cfg.w_leg_posture > 0 and q_leg_nominal is not None:
      nl = self.leg_r.size
      SelL = jnp.zeros((nl, self.nr)).at[jnp.arange(nl), self.leg_r].set(1.0)
      tasks_J.append(SelL)
      tasks_a.append(40.0 * (q_leg_nominal - d.qpos[self.leg_qadr]) - 5.0 * nur[self.leg_r])
      tasks_w.append(jnp.full(nl, cfg.w_leg_posture))

    Jt = jnp.concatenate(tasks_J, 0)
    at = jnp.concatenate(tasks_a, 0)
    wt = jnp.concatenate(tasks_w, 0) * cfg.cost_scale

    # QP in scaled variables x = [nu_dd; F / s].
    s = jnp.tile(self.wrench_scale, 2)
    Jcr = jnp.concatenate(Jcs, 0) @ T  # (12, nr)
    JcrS = Jcr * s[:, None]  # generalized force = JcrS' x_F
    Pq = Jt.T @ (wt[:, None] * Jt) + cfg.lambda_qdd * cfg.cost_scale * Mr
    lam = jnp.tile(jnp.array([cfg.lambda_torque] * 3 + [cfg.lambda_force] * 3), 2) * cfg.cost_scale * s**2
    P = jnp.zeros((self.n, self.n)).at[:self.nr, :self.nr].set(Pq)
    # A swing foot's wrench is forced to zero by its bounds; a large penalty on it (which leaves the
    # optimum unchanged) makes ADMM reach that zero in a few iterations instead of many.
    off = jnp.repeat(jnp.where(refs.fz_max > 0, 0.0, cfg.swing_wrench_penalty), 6)
    P = P.at[self.nr:, self.nr:].set(jnp.diag(lam + off))
    qv = jnp.concatenate([-Jt.T @ (wt * at), jnp.zeros(12)])

    # Equality: floating-base rows of M_r nu_dd - J_c' F = -h_r.
    A = jnp.concatenate([Mr, -JcrS.T], 1)  # (nr, n): rows give tau - h_r
    E, e = A[:6], -hr[:6]
    # Inequalities: cone per foot, optional torque rows.
    cone = self.cone * self.wrench_scale[None, :]
    G = jnp.zeros((2 * self.n_cone, self.n))
    G = G.at[:self.n_cone, self.nr:self.nr + 6].set(cone)
    G = G.at[self.n_cone:, self.nr + 6:].set(cone)
    big = qp.INF
    lo = jnp.zeros(2 * self.n_cone)
    hi = jnp.full(2 * self.n_cone, big)
    hi = hi.at[0].set(refs.fz_max[0]).at[self.n_cone].set(refs.fz_max[1])
    if cfg.torque_limits:
      G = jnp.concatenate([G, A[6:]], 0)
      lo = jnp.concatenate([lo, self.tau_lo - hr[6:]])
      hi = jnp.concatenate([hi, self.tau_hi - hr[6:]])
    # Row scaling so that every inequality row has unit norm (ADMM conditioning).
    rn = jnp.linalg.norm(G, axis=1) + 1e-9
    G, lo, hi = G / rn[:, None], lo / rn, jnp.where(hi >= big, big, hi / rn)
    en = jnp.linalg.norm(E, axis=1) + 1e-9
    E, e = E / en[:, None], e / en

    rho = jnp.where(hi - lo < 1e-9, cfg.rho * cfg.rho_eq_factor, cfg.rho)
    return WbcQP(P, qv, E, e, G, lo, hi, A[6:], hr[6:], s, rho)

  def solve(self, mx: mjx.Model, d: mjx.Data, refs: WbcRefs, warm, tau_prev: jnp.ndarray,
            q_leg_nominal: jnp.ndarray | None = None) -> WbcOut:
    """One WBC tick: build the QP from the current state, solve it, map to torques."""
    cfg = self.cfg
    with jax.named_scope("wbc_build"):
      pb = self.build_qp(mx, d, refs, q_leg_nominal)
    with jax.named_scope("wbc_solve"):
      sol, rb = self.solve_qp_warm(pb, warm)
      x = sol.x
      tau, F, qdd = self.outputs(pb, x)
      finite = jnp.isfinite(x).all() & jnp.isfinite(tau).all() & jnp.isfinite(sol.z).all() & jnp.isfinite(sol.y).all()
      unconverged = finite & (sol.prim_res > cfg.max_residual)
      bad = ~finite
      tau = jnp.where(bad, tau_prev, jnp.clip(tau, self.tau_lo, self.tau_hi))
      new_warm = WbcWarm(jnp.where(bad, 0.0, x), jnp.where(bad, 0.0, sol.z), jnp.where(bad, 0.0, sol.y),
                         jnp.where(bad, cfg.rho, rb), self.contact_signature(pb))
      torque_lim, cone_lim = self.limits(pb, sol)
    return WbcOut(tau, F, qdd, new_warm, bad, sol.prim_res, sol.dual_res, pb, unconverged, torque_lim, cone_lim)

  def contact_signature(self, pb: "WbcQP"):
    """(2,) scaled F_z^max rows of the two feet: they change exactly at contact switches."""
    return pb.hi[jnp.array([0, self.n_cone])]

  def limits(self, pb: "WbcQP", sol: qp.QPSolution):
    """(torque-limited, contact-limited) flags of a solution: some motor row, or some cone row of a loaded
    foot (friction, CoP, yaw torque, f_z >= 0 or f_z <= F_z^max), sits at its bound with a nonzero dual."""
    at = ((sol.z <= pb.lo) | (sol.z >= pb.hi)) & (jnp.abs(sol.y) > self.cfg.active_dual)
    nc = self.n_cone
    loaded = jnp.repeat(pb.hi[jnp.array([0, nc])] > 0, nc)
    cone = (at[:2 * nc] & loaded).any()
    torque = at[2 * nc:].any() if self.cfg.torque_limits else jnp.array(False)
    return torque, cone

  def solve_qp(self, pb: "WbcQP", warm) -> qp.QPSolution:
    """ADMM on one tick's QP: `iters` iterations in `rho_segments` segments with adaptive rho (see WbcConfig).

    warm: a WbcWarm (WbcOut.warm of the previous tick, or init_warm()); its rho is replaced by cfg.rho, and its
    duals reset, after a contact switch.
    """
    return self.solve_qp_warm(pb, warm)[0]

  def solve_qp_warm(self, pb: "WbcQP", warm):
    """(solution, rho_bar for the next tick): solve_qp plus the carried scalar rho."""
    cfg = self.cfg
    nseg = max(1, min(cfg.rho_segments, cfg.iters))
    seg = [cfg.iters // nseg + (1 if k < cfg.iters % nseg else 0) for k in range(nseg)]
    base = pb.rho / cfg.rho  # per-row multipliers (equality-like rows)
    warm = WbcWarm(*warm)
    # A contact switch (F_z^max of a foot changed) changes the active set: start again from cfg.rho, and from the
    # duals of no active set (y = 0, z = the projection of G x).
    same = jnp.all(jnp.abs(self.contact_signature(pb) - warm.signature) < 1e-6)
    rb = jnp.where(same, jnp.clip(jnp.asarray(warm.rho, pb.P.dtype), *cfg.rho_range), jnp.asarray(cfg.rho, pb.P.dtype))
    z_sw = jnp.clip(geometry.mm(pb.G, warm.x), pb.lo, pb.hi)
    w = (warm.x, jnp.where(same, warm.z, z_sw), jnp.where(same, warm.y, 0.0))
    sol = None
    for it in seg:
      gx = geometry.mm(pb.G, w[0])
      violated = (gx < pb.lo - cfg.active_violation) | (gx > pb.hi + cfg.active_violation)
      act = (jnp.abs(w[2]) > cfg.active_dual) | violated
      rho = rb * base * jnp.where(act | (base > 1.0), 1.0, cfg.rho_inactive_factor)
      sol = qp.solve_reduced(pb.P, pb.q, pb.G, pb.lo, pb.hi, pb.E, pb.e, rho=rho, sigma=cfg.sigma, alpha=cfg.alpha,
                             iters=it, warm=w, matvec=resolve_matvec(cfg.matvec))
      w = (sol.x, sol.z, sol.y)
      rb = self._rho_update(pb, sol, rb)  # after every segment, the last one's for the next tick
    return sol, rb

  def _rho_update(self, pb: "WbcQP", sol: qp.QPSolution, rb):
    """OSQP's rule rho * sqrt(rel. primal / rel. dual residual), clipped; no gradient flows through it."""
    cfg = self.cfg
    sol = jax.lax.stop_gradient(sol)
    rb = jax.lax.stop_gradient(rb)
    gx = geometry.mm(pb.G, sol.x)
    px = geometry.mm(pb.P, sol.x)
    gty = geometry.mm(pb.G.T, sol.y)
    tiny = 1e-9
    rp = jnp.max(jnp.abs(gx - sol.z)) / (jnp.maximum(jnp.max(jnp.abs(gx)), jnp.max(jnp.abs(sol.z))) + tiny)
    rd = sol.dual_res / (jnp.maximum(jnp.maximum(jnp.max(jnp.abs(px)), jnp.max(jnp.abs(gty))),
                                     jnp.max(jnp.abs(pb.q))) + tiny)
    rb_new = jnp.clip(rb * jnp.sqrt(rp / (rd + 1e-12)), *cfg.rho_range)
    return jax.lax.stop_gradient(jnp.where(jnp.isfinite(rb_new), rb_new, rb))

  def outputs(self, pb: "WbcQP", x: jnp.ndarray):
    """(tau (25,), sole wrenches (2, 6), full-coordinate accelerations (nv,)) from a QP solution x."""
    tau = pb.A_tau @ x + pb.h_tau
    F = (x[self.nr:] * pb.scale).reshape(2, 6)
    return tau, F, self.T @ x[:self.nr]

  def init_warm(self) -> WbcWarm:
    """Zero warm start of the right size (a signature no contact state has, so rho starts at cfg.rho)."""
    m_rows = 2 * self.n_cone + (self.nr - 6 if self.cfg.torque_limits else 0)
    z = jnp.zeros(m_rows)
    return WbcWarm(jnp.zeros(self.n), z, z, jnp.asarray(self.cfg.rho, jnp.float32), jnp.full(2, -1.0, jnp.float32))


def resolve_matvec(matvec: str) -> str:
  """WbcConfig.matvec with "auto" resolved for the backend that traces the solve."""
  if matvec == "auto":
    return "pallas" if jax.default_backend() == "gpu" else "dot"
  return matvec


def _dof_names(idx: robot.Index, dofs):
  inv = {v: k for k, v in idx.vadr.items()}
  return [inv[v] for v in dofs]
