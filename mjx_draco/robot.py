"""DRACO 3: model loading, named indices (built once), nominal pose, and single-env measurements.

Every measurement takes an `mjx.Data` of ONE environment (after `mjx.forward`/`mjx.step`, so that
kinematics, `cvel` and `sensordata` are current) and is pure JAX; batch with `jax.vmap`.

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

from mjx_draco import geometry

XML_PATH = pathlib.Path(__file__).resolve().parent.parent / "assets" / "draco3.xml"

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


def put_model(m: mujoco.MjModel) -> mjx.Model:
  """Put the model on the default device for MJX (JAX implementation)."""
  return mjx.put_model(m, impl="jax")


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
  )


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


def make_data(m: mujoco.MjModel, mx: mjx.Model, qpos: np.ndarray) -> mjx.Data:
  """MJX data at `qpos` with zero velocity, forward-evaluated."""
  dx = mjx.make_data(m, impl="jax")
  dx = dx.replace(qpos=jnp.asarray(qpos, dtype=dx.qpos.dtype))
  return jax.jit(mjx.forward)(mx, dx)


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
