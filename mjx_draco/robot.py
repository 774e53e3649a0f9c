"""DRACO 3: model loading, named indices (built once), nominal pose, and single-env measurements.

Every measurement takes an `mjx.Data` of ONE environment (after `mjx.forward` or `physics_step`, so
that kinematics, `cvel` and `sensordata` are current for its qpos/qvel) and is pure JAX; batch with
`jax.vmap`.

Conventions:
  * world z up; stance sign sigma = +1 right foot in stance, -1 left foot in stance;
  * Euler angles are (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x'');
  * the ALIP frame is the stance contact point with axes rotated by Rz(yaw_mpc).
"""

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import forward as fwd  # the stage functions of mjx.step (physics_step)
from mujoco.mjx._src import sensor as mjx_sensor
from mujoco.mjx._src import solver as mjx_solver

from mjx_draco import geometry


def model_path() -> pathlib.Path:
  """The DRACO 3 MJCF: the copy a non-editable install ships as package data (mjx_draco/assets/, mapped from the
  top-level assets/ in pyproject.toml), else assets/draco3.xml of the source tree (a checkout, an editable install)."""
  here = pathlib.Path(__file__).resolve().parent
  installed = here / "assets" / "draco3.xml"
  return installed if installed.exists() else here.parent / "assets" / "draco3.xml"


XML_PATH = model_path()

SIDES = ("l", "r")
LEG_JOINTS = ("hip_ie", "hip_aa", "hip_fe", "knee_fe_jp", "knee_fe_jd", "ankle_fe", "ankle_ie")
ARM_JOINTS = ("shoulder_fe", "shoulder_aa", "shoulder_ie", "elbow_fe", "wrist_ps", "wrist_pitch")
# Upper-body posture task joints (arms + neck), 13.
UPPER_BODY_JOINTS = tuple(f"l_{j}" for j in ARM_JOINTS) + ("neck_pitch",) + tuple(f"r_{j}" for j in ARM_JOINTS)
# Nominal crouch: hip_fe = -a, knee_jp = knee_jd = a, ankle_fe = -a gives a CoM 0.69 m above the
# soles at a = 0.655 rad; arms at shoulder_aa = +-0.523, elbows -1.57 (the authors' posture).
NOMINAL_BEND = 0.655
NOMINAL_ARMS = {"l_shoulder_aa": 0.523, "r_shoulder_aa": -0.523, "l_elbow_fe": -1.57, "r_elbow_fe": -1.57}


def load_model(path: str | pathlib.Path = XML_PATH) -> mujoco.MjModel:
  """Load the DRACO 3 MJCF (C MuJoCo)."""
  path = pathlib.Path(path)
  if not path.exists():
    raise FileNotFoundError(f"DRACO 3 model not found at {path}")
  return mujoco.MjModel.from_xml_path(str(path))


def set_solver(m: mujoco.MjModel, iterations: int | None = None, ls_iterations: int | None = None) -> mujoco.MjModel:
  """Override the constraint solver's Newton and line-search iterations in place (None: keep the model's)."""
  if iterations is not None:
    m.opt.iterations = iterations
  if ls_iterations is not None:
    m.opt.ls_iterations = ls_iterations
  return m


# MuJoCo Warp's fixed buffers (impl="warp"): contacts per env (C MuJoCo finds 8 in the double-support crouch; at
# Warp's default of 6 it overflows on this robot and drops contacts) and constraint rows per env (4 per pyramidal
# contact, the knee equalities, joint limits)
WARP_CONTACTS_PER_ENV = 24
WARP_NJMAX = 160
WARP_ITERATION_WARNINGS = (1 << 9) | (1 << 10)  # mujoco_warp's OverflowType.ITERATIONS | LS_ITERATIONS


def put_model(m: mujoco.MjModel, impl: str = "jax") -> mjx.Model:
  """Put the model on the default device for MJX: its JAX implementation (the default, and the one gradients need)
  or MuJoCo Warp ("warp": needs warp-lang; eval.bench measures it). Warp prints a warning from the device at every
  step whose solver stops at its iteration limit; this model runs a fixed few iterations by design (as the JAX
  implementation does), so those two warnings are off and the buffer overflows (contacts, constraint rows) stay on."""
  mx = mjx.put_model(m, impl=impl)
  if mx.impl == mjx.Impl.WARP:
    opt = mx.opt._impl  # pylint: disable=protected-access
    quiet = int(opt.warn_overflow) & ~(WARP_ITERATION_WARNINGS)
    mx = mx.replace(opt=mx.opt.replace(_impl=opt.replace(warn_overflow=quiet)))
  return mx


def _make_data(m: mujoco.MjModel, mx: mjx.Model, n_envs: int) -> mjx.Data:
  """mjx.make_data in mx's implementation; on MuJoCo Warp with its buffers sized for a batch of n_envs."""
  sizes = dict(naconmax=WARP_CONTACTS_PER_ENV * n_envs, njmax=WARP_NJMAX) if mx.impl == mjx.Impl.WARP else {}
  return mjx.make_data(m, impl=mx.impl, **sizes)


def warp_available() -> str:
  """'' when MuJoCo Warp can run here (warp-lang imports), else why not."""
  try:
    import warp  # noqa: F401  pylint: disable=import-outside-toplevel,unused-import
  except ImportError as e:
    return f"MuJoCo Warp needs warp-lang (pip install warp-lang): {e}"
  return ""


def _warp_shared_fields() -> frozenset:
  try:
    from mujoco.mjx.warp import types as warp_types  # pylint: disable=import-outside-toplevel
  except ImportError:  # an MJX without the Warp bridge: no data of that layout can exist
    return frozenset()
  return frozenset(warp_types.DATA_NON_VMAP)


# MuJoCo Warp's Data fields that have no env axis: the contact buffer of the whole batch (naconmax entries, each
# with its world id), its counters and the buffer sizes. A batch's reset, selection or slice leaves them as they are.
WARP_SHARED = _warp_shared_fields()


def shared_leaf(path) -> bool:
  """Whether the pytree path ends in one of MuJoCo Warp's batch-wide Data fields (WARP_SHARED)."""
  key = path[-1] if path else None
  return isinstance(key, jax.tree_util.GetAttrKey) and key.name in WARP_SHARED


def map_envs(fn, *trees, keep: int = -1):
  """tree_map of fn over the leaves that have an env (or policy) axis; MuJoCo Warp's batch-wide Data fields
  (`shared_leaf`) come from trees[keep] unchanged. For trees without Warp data it is jax.tree_util.tree_map: a reset,
  a where or a slice of the batch written with it works on both implementations."""
  return jax.tree_util.tree_map_with_path(
      lambda path, *xs: xs[keep] if shared_leaf(path) else fn(*xs), *trees)


def data_where(c, a, b):
  """`a` where c, else `b`, leaf by leaf (one env: c a scalar inside vmap); Warp's batch-wide fields from b."""
  return map_envs(lambda x, y: jnp.where(c, x, y), a, b)


def data_take(table, i):
  """Entry i of a stacked tree (e.g. a table of MJX data); Warp's batch-wide fields as they are."""
  return map_envs(lambda x: x[i], table)


def _id(m, obj, name):
  i = mujoco.mj_name2id(m, obj, name)
  if i < 0:
    raise KeyError(f"{obj.name} '{name}' not in model")
  return i


@dataclasses.dataclass(frozen=True)
class Index:
  """Named index arrays for DRACO 3 (NumPy, static)."""

  nq: int
  nv: int
  nu: int
  mass: float
  qadr: dict  # joint name -> qpos address
  vadr: dict  # joint name -> dof address
  act_dof: np.ndarray  # (nu,) dof address driven by each motor
  act_qadr: np.ndarray  # (nu,) qpos address of each motor's joint
  act_names: tuple
  ctrl_lo: np.ndarray
  ctrl_hi: np.ndarray
  knee_jp_dof: np.ndarray  # (2,) [left, right]
  knee_jd_dof: np.ndarray  # (2,)
  upper_dof: np.ndarray  # (13,) upper-body dofs
  upper_qadr: np.ndarray
  leg_dof: np.ndarray  # (2, 7) per side in LEG_JOINTS order
  foot_site: np.ndarray  # (2,) sole-centre sites [left, right]
  foot_body: np.ndarray  # (2,) ankle_ie bodies
  torso_site: int  # torso CoM frame (orientation task)
  torso_body: int
  imu_site: int
  contact_sensor_adr: np.ndarray  # (2,) sensordata address of the foot contact sensors
  reduced_T: np.ndarray  # (nv, nv-2): qvel = T @ nu_reduced (rolling knee eliminated)
  reduced_keep: np.ndarray  # (nv-2,) full dof index represented by each reduced coordinate
  act_reduced: np.ndarray  # (nu,) reduced-coordinate index driven by each motor
  mass_adr: np.ndarray  # (nv, nv) the address of M[i, j] in the sparse (CSR, lower) inertia matrix, -1: zero


def make_index(m: mujoco.MjModel) -> Index:
  """Build all name lookups once."""
  J = mujoco.mjtObj.mjOBJ_JOINT
  jnames = [mujoco.mj_id2name(m, J, i) for i in range(m.njnt)]
  qadr = {n: int(m.jnt_qposadr[i]) for i, n in enumerate(jnames)}
  vadr = {n: int(m.jnt_dofadr[i]) for i, n in enumerate(jnames)}
  act_j = m.actuator_trnid[:, 0]
  act_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu))
  jp = np.array([vadr[f"{s}_knee_fe_jp"] for s in SIDES])
  jd = np.array([vadr[f"{s}_knee_fe_jd"] for s in SIDES])
  keep = np.array([i for i in range(m.nv) if i not in set(jp.tolist())])
  T = np.zeros((m.nv, keep.size))
  T[keep, np.arange(keep.size)] = 1.0
  for p, dd in zip(jp, jd):
    T[p, int(np.where(keep == dd)[0][0])] = 1.0
  act_dof = m.jnt_dofadr[act_j].astype(int)
  sensor_adr = []
  for s in SIDES:
    sid = _id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{s}_foot_contact")
    sensor_adr.append(int(m.sensor_adr[sid]))
  return Index(
      nq=m.nq, nv=m.nv, nu=m.nu, mass=float(m.body_subtreemass[1]),
      qadr=qadr, vadr=vadr, act_dof=act_dof, act_qadr=m.jnt_qposadr[act_j].astype(int),
      act_names=act_names, ctrl_lo=m.actuator_ctrlrange[:, 0].copy(), ctrl_hi=m.actuator_ctrlrange[:, 1].copy(),
      knee_jp_dof=jp, knee_jd_dof=jd,
      upper_dof=np.array([vadr[n] for n in UPPER_BODY_JOINTS]),
      upper_qadr=np.array([qadr[n] for n in UPPER_BODY_JOINTS]),
      leg_dof=np.array([[vadr[f"{s}_{j}"] for j in LEG_JOINTS] for s in SIDES]),
      foot_site=np.array([_id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_foot_contact") for s in SIDES]),
      foot_body=np.array([_id(m, mujoco.mjtObj.mjOBJ_BODY, f"{s}_ankle_ie_link") for s in SIDES]),
      torso_site=_id(m, mujoco.mjtObj.mjOBJ_SITE, "torso_com"),
      torso_body=_id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link"),
      imu_site=_id(m, mujoco.mjtObj.mjOBJ_SITE, "imu"),
      contact_sensor_adr=np.array(sensor_adr),
      reduced_T=T, reduced_keep=keep,
      act_reduced=np.array([int(np.where(keep == a)[0][0]) for a in act_dof]),
      mass_adr=_mass_adr(m),
  )


def _mass_adr(m: mujoco.MjModel) -> np.ndarray:
  """Where each entry of the dense inertia matrix sits in MuJoCo's sparse one (M_rowadr / M_rownnz / M_colind: the
  lower triangle by rows; the upper mirrors it), -1 where it is structurally zero."""
  adr = -np.ones((m.nv, m.nv), int)
  for i in range(m.nv):
    for a in range(m.M_rowadr[i], m.M_rowadr[i] + m.M_rownnz[i]):
      adr[i, m.M_colind[a]] = adr[m.M_colind[a], i] = a
  return adr


def full_m(idx: Index, mx: mjx.Model, d: mjx.Data) -> jnp.ndarray:
  """The dense (nv, nv) inertia matrix of either MJX implementation: mjx.full_m for JAX; MuJoCo Warp's sparse M
  (d._impl.M, which mjx.full_m returns as it is) gathered through idx.mass_adr."""
  if mx.impl != mjx.Impl.WARP:
    return mjx.full_m(mx, d)
  sparse = d._impl.M.reshape(-1)  # pylint: disable=protected-access
  return jnp.where(idx.mass_adr >= 0, sparse[np.maximum(idx.mass_adr, 0)], 0.0)


def nominal_qpos(m: mujoco.MjModel, bend: float = NOMINAL_BEND, xy=(0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
  """Nominal crouch with both soles flat on z = 0 (CoM about 0.69 m high at the default bend)."""
  q = m.qpos0.copy()
  for s in SIDES:
    for j, sign in (("hip_fe", -1), ("knee_fe_jp", 1), ("knee_fe_jd", 1), ("ankle_fe", -1)):
      q[m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{s}_{j}")]] = sign * bend
  for n, v in NOMINAL_ARMS.items():
    q[m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]] = v
  q[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
  d = mujoco.MjData(m)
  q[:3] = 0.0
  d.qpos[:] = q
  mujoco.mj_kinematics(m, d)
  sole = d.site_xpos[_id(m, mujoco.mjtObj.mjOBJ_SITE, "l_foot_contact")]
  q[:3] = [xy[0], xy[1], -sole[2]]
  return q


def qpos_on_plane(m: mujoco.MjModel, q: np.ndarray, slope=(0.0, 0.0), iters: int = 30) -> np.ndarray:
  """Move each sole of pose `q` onto the plane z = k_x x + k_y y through the origin, flat on it.

  The floating base keeps its pose (raised or lowered by the plane height under it); each leg's six
  joints (hip ie/aa/fe, the rolling knee as one angle jp = jd, ankle fe/ie) are solved by damped least
  squares so that the sole centre lies on the plane below its flat-ground position with the sole
  parallel to the plane. Host side (C MuJoCo), once per initial state.
  """
  kx, ky = (float(v) for v in slope)
  q = np.array(q, dtype=float)
  d = mujoco.MjData(m)
  q[2] += kx * q[0] + ky * q[1]
  d.qpos[:] = q
  mujoco.mj_kinematics(m, d)
  R_plane = np.asarray(geometry.plane_rotation(np.array([kx, ky])), np.float64)
  for s in SIDES:
    site = _id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_foot_contact")
    p0 = d.site_xpos[site].copy()
    target_p = np.array([p0[0], p0[1], kx * p0[0] + ky * p0[1]])
    R0 = d.site_xmat[site].reshape(3, 3)
    yaw = np.arctan2(R0[1, 0], R0[0, 0])
    c, sn = np.cos(yaw), np.sin(yaw)
    target_R = R_plane @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    names = [f"{s}_{j}" for j in ("hip_ie", "hip_aa", "hip_fe", "knee_fe_jp", "ankle_fe", "ankle_ie")]
    jids = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    jd = _id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{s}_knee_fe_jd")
    for _ in range(iters):
      mujoco.mj_kinematics(m, d)
      mujoco.mj_comPos(m, d)
      R = d.site_xmat[site].reshape(3, 3)
      err_pos = target_p - d.site_xpos[site]
      Re = target_R @ R.T
      err_rot = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
      if max(np.abs(err_pos).max(), np.abs(err_rot).max()) < 1e-9:
        break
      jac_pos, jac_rot = np.zeros((3, m.nv)), np.zeros((3, m.nv))
      mujoco.mj_jacSite(m, d, jac_pos, jac_rot, site)
      cols = [m.jnt_dofadr[j] for j in jids]
      J = np.concatenate([jac_pos[:, cols], jac_rot[:, cols]], 0)
      J[:, 3] += np.concatenate([jac_pos[:, m.jnt_dofadr[jd]], jac_rot[:, m.jnt_dofadr[jd]]])  # knee: jp = jd
      e = np.concatenate([err_pos, err_rot])
      dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), e)
      for j, v in zip(jids, dq):
        d.qpos[m.jnt_qposadr[j]] += v
      d.qpos[m.jnt_qposadr[jd]] = d.qpos[m.jnt_qposadr[jids[3]]]
    q = d.qpos.copy()
  return q


# ----------------------------------------------------------------------------- measurements


def body_com_vel(m: mjx.Model, d: mjx.Data) -> jnp.ndarray:
  """(nbody, 3) world linear velocity of every body's CoM."""
  w, v = d.cvel[:, :3], d.cvel[:, 3:]
  # cvel is the spatial velocity at the subtree CoM of each body's root body.
  return v + jnp.cross(w, d.xipos - d.subtree_com[np.asarray(m.body_rootid)])


def com(m: mjx.Model, d: mjx.Data) -> jnp.ndarray:
  """Whole-body CoM position (world)."""
  return d.subtree_com[1]


def com_vel(m: mjx.Model, d: mjx.Data) -> jnp.ndarray:
  """Whole-body CoM velocity (world)."""
  mb = m.body_mass
  return (mb[:, None] * body_com_vel(m, d)).sum(0) / mb.sum()


def centroidal_momentum(m: mjx.Model, d: mjx.Data) -> jnp.ndarray:
  """Angular momentum about the whole-body CoM, world axes: sum R I R^T w + m (p - c) x (v - vc)."""
  mb = m.body_mass
  vb = body_com_vel(m, d)
  c = com(m, d)
  vc = (mb[:, None] * vb).sum(0) / mb.sum()
  # body_inertia is diagonal in the inertial frame ximat.
  R = d.ximat.reshape(-1, 3, 3)
  w = d.cvel[:, :3]
  wl = jnp.einsum("bji,bj->bi", R, w)
  spin = jnp.einsum("bij,bj->bi", R, m.body_inertia * wl)
  orbit = mb[:, None] * jnp.cross(d.xipos - c, vb - vc)
  return (spin + orbit).sum(0)


def momentum_about(m: mjx.Model, d: mjx.Data, point: jnp.ndarray) -> jnp.ndarray:
  """Angular momentum about a fixed world point: L_G + M (c - p) x v_c."""
  mass = m.body_mass.sum()
  return centroidal_momentum(m, d) + mass * jnp.cross(com(m, d) - point, com_vel(m, d))


def alip_state(m: mjx.Model, d: mjx.Data, p_st: jnp.ndarray, yaw: jnp.ndarray, z_h=None):
  """ALIP state about the stance contact p_st in the frame Rz(yaw).

  Returns (x4, extra) with x4 = (x_c, y_c, L_x, L_y) and extra = (z_c, L_z). With `z_h` given, the
  cross product uses the constant height (the MPC's input); with None, the measured height.
  """
  R = geometry.rot_z(yaw)
  mass = m.body_mass.sum()
  r = R.T @ (com(m, d) - p_st)
  v = R.T @ com_vel(m, d)
  lc = R.T @ centroidal_momentum(m, d)
  rr = r if z_h is None else r.at[2].set(z_h)
  L = mass * jnp.cross(rr, v) + lc
  return jnp.stack([r[0], r[1], L[0], L[1]]), jnp.stack([r[2], L[2]])


def foot_poses(idx: Index, d: mjx.Data):
  """Sole-centre positions (2, 3) and orientations (2, 3, 3), [left, right]."""
  return d.site_xpos[idx.foot_site], d.site_xmat[idx.foot_site].reshape(2, 3, 3)


def foot_contacts(idx: Index, d: mjx.Data) -> jnp.ndarray:
  """(2,) bool: the contact sensor of each sole found a floor contact."""
  return d.sensordata[idx.contact_sensor_adr] > 0


def torso_euler(idx: Index, d: mjx.Data) -> jnp.ndarray:
  """Torso (roll, pitch, yaw), ZYX convention (see module doc)."""
  return geometry.euler_zyx(d.site_xmat[idx.torso_site].reshape(3, 3))


def torso_angvel(idx: Index, d: mjx.Data) -> jnp.ndarray:
  """Torso angular velocity in world axes."""
  return d.cvel[idx.torso_body, :3]


def knee_error(idx: Index, d: mjx.Data) -> jnp.ndarray:
  """(2,) q_jp - q_jd of each rolling knee (the equality constraint's residual)."""
  jp = jnp.array([idx.qadr[f"{s}_knee_fe_jp"] for s in SIDES])
  jd = jnp.array([idx.qadr[f"{s}_knee_fe_jd"] for s in SIDES])
  return d.qpos[jp] - d.qpos[jd]


def is_finite(d: mjx.Data) -> jnp.ndarray:
  """True while qpos and qvel are finite."""
  return jnp.isfinite(d.qpos).all() & jnp.isfinite(d.qvel).all()


def physics_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """`mjx.step` split at the other place: acceleration stages and Euler integration of `d` (whose
  position/velocity stages are current), then the position/velocity stages of the new state.

  The same operations as `mjx.step` in the same order (bit-for-bit the same trajectory), but the
  returned data's kinematics (xpos, cdof, qM, qfrc_bias, contacts) belong to its own qpos/qvel, not to
  the state before the step. Start from data made by `make_data` (a full `mjx.forward`).

  MuJoCo Warp (m.impl "warp") exposes no stages to split at: there it is `mjx.step` and then `mjx.forward` of the
  new state (the same new qpos/qvel and fresh kinematics, at the cost of a second constraint solve a tick).
  """
  if m.impl == mjx.Impl.WARP:
    return mjx.forward(m, mjx.step(m, d))
  with jax.named_scope("physics"):
    d = fwd.fwd_actuation(m, d)
    d = fwd.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:  # pylint: disable=protected-access
      d = d.replace(qacc=d.qacc_smooth)
    else:
      d = jax.named_scope("solver")(mjx_solver.solve)(m, d)
      d = mjx_sensor.sensor_acc(m, d)
    if m.opt.integrator != fwd.IntegratorType.EULER:
      raise NotImplementedError("physics_step supports the Euler integrator (the model's)")
    d = fwd.euler(m, d)
    d = fwd.fwd_position(m, d)
    d = mjx_sensor.sensor_pos(m, d)
    d = fwd.fwd_velocity(m, d)
    return mjx_sensor.sensor_vel(m, d)


def step_delayed(m: mjx.Model, d: mjx.Data) -> tuple:
  """`mjx.step` alone (one constraint solve on MuJoCo Warp, where physics_step takes two): (the new data, whose
  kinematics, inertia, bias and sensors are those of the state it started from, and that state as a controller
  one tick late reads it: the same data with the starting qpos/qvel, consistent)."""
  nxt = mjx.step(m, d)
  return nxt, nxt.replace(qpos=d.qpos, qvel=d.qvel, act=d.act)


def step_fresh(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """`mjx.step` of data whose kinematics may lag its qpos/qvel (mjx.step evaluates them again first), returned
  with the position/velocity stages of its new state, as physics_step returns it (MuJoCo Warp: then mjx.forward)."""
  if m.impl == mjx.Impl.WARP:
    return mjx.forward(m, mjx.step(m, d))
  d = mjx.step(m, d)
  with jax.named_scope("physics"):
    d = fwd.fwd_position(m, d)
    d = mjx_sensor.sensor_pos(m, d)
    d = fwd.fwd_velocity(m, d)
    return mjx_sensor.sensor_vel(m, d)


def make_data(m: mujoco.MjModel, mx: mjx.Model, qpos: np.ndarray) -> mjx.Data:
  """MJX data at `qpos` with zero velocity, forward-evaluated (in mx's implementation)."""
  dx = _make_data(m, mx, 1)
  dx = dx.replace(qpos=jnp.asarray(qpos, dtype=dx.qpos.dtype))
  return jax.jit(mjx.forward)(mx, dx)


def make_batch(m: mujoco.MjModel, mx: mjx.Model, qpos, qvel=None, worlds: int = 0) -> mjx.Data:
  """Batched MJX data of the states qpos (n, nq) (and qvel (n, nv), default zero), forward-evaluated: a vmap of
  make_data, so every implementation's per-env layout is right (MuJoCo Warp's contact buffer is one for the
  batch, WARP_CONTACTS_PER_ENV per env: for n envs, or for `worlds` when the data seeds a larger batch)."""
  qpos = jnp.asarray(qpos, jnp.float32)
  qvel = jnp.zeros((qpos.shape[0], m.nv), jnp.float32) if qvel is None else jnp.asarray(qvel, jnp.float32)
  n = max(int(worlds), qpos.shape[0])

  def one(q, v):
    return mjx.forward(mx, _make_data(m, mx, n).replace(qpos=q, qvel=v))

  return jax.jit(jax.vmap(one))(qpos, qvel)


# Joint PD gains (kp, kd) that hold the nominal crouch without any model knowledge. The damping is
# kept low enough for explicit Euler at 1.75 ms on the light links (kd dt / inertia well below 1).
STAND_PD = {"hip_ie": (300.0, 5.0), "hip_aa": (1000.0, 10.0), "hip_fe": (2000.0, 20.0),
            "knee_fe_jd": (3000.0, 30.0), "ankle_fe": (1000.0, 10.0), "ankle_ie": (300.0, 5.0)}
STAND_PD_DEFAULT = (50.0, 1.0)


def pd_gains(idx: Index, table: dict = STAND_PD, default=STAND_PD_DEFAULT):
  """(kp, kd) arrays over the motors, keyed by joint name without the side prefix."""
  def g(n):
    return table.get(n[2:] if n[:2] in ("l_", "r_") else n, default)
  kp = np.array([g(n)[0] for n in idx.act_names])
  kd = np.array([g(n)[1] for n in idx.act_names])
  return kp, kd


def joint_pd(idx: Index, d: mjx.Data, q_des: jnp.ndarray, kp, kd) -> jnp.ndarray:
  """Motor torques of a joint PD towards full-qpos target `q_des`, clipped to the motor limits."""
  tau = kp * (q_des[idx.act_qadr] - d.qpos[idx.act_qadr]) - kd * d.qvel[idx.act_dof]
  return jnp.clip(tau, idx.ctrl_lo, idx.ctrl_hi)
