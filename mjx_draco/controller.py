"""ALIP-MPC + swing + WBC controller for ONE env: state pytree, FSM, plan() and tick().

No RL knowledge: a residual (dx, dy, dyaw) in the MPC frame can be passed to plan(); zero gives
the MPC-only baseline. Stance sign: +1 right foot in stance, -1 left foot in stance.

Gait timing per step: `ds_ticks` control ticks of double support after each touchdown (both
feet stance, F_z^max = 310 N each), then single support. The swing foot lands when its sole is
found in contact (contact sensor or height below `td_height`) after half the swing; at
T_s + t_late the switch is forced. `control_step` runs one plan (MPC + residual) when due, every
control step of single support (114 Hz) or once per step (low-frequency mode), then `plan_every` ticks;
the swing starts only after the step's first plan.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_draco import alip, geometry, mpc, robot, swing, wbc


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
  """Gait and task settings around the MPC and the WBC."""

  t_s: float = 0.275
  z_h: float = 0.69
  ds_ticks: int = 3
  plan_every: int = 5
  t_late: float = 0.05  # forced switch this long after T_s
  td_height: float = 0.002  # touchdown when the swing sole is this close to the ground [m]
  fz_stance: float = 600.0
  fz_double: float = 310.0
  balance_time: float = 0.1  # double-support balance (CoM xy tracked) before the first step
  residual_scale: tuple = (0.05, 0.05, 0.05)  # residual action units (m, m, rad) per unit action
  swing_cfg: swing.SwingConfig = swing.SwingConfig()
  wbc_cfg: wbc.WbcConfig = wbc.WbcConfig()
  mpc_cfg: mpc.MpcConfig = mpc.MpcConfig()


class Command(NamedTuple):
  """Gait command (held during a step): forward/lateral speed and yaw rate."""

  vx: jnp.ndarray
  vy: jnp.ndarray
  yaw_rate: jnp.ndarray


class CtrlState(NamedTuple):
  """Per-env controller state."""

  time: jnp.ndarray  # () time since reset [s]
  walking: jnp.ndarray  # () bool, past the initial balance
  stance: jnp.ndarray  # () +1 right / -1 left stance
  t_step: jnp.ndarray  # () time in single support of this step [s]
  ds_left: jnp.ndarray  # () int, remaining double-support ticks
  step_count: jnp.ndarray  # () int
  foot_pos: jnp.ndarray  # (2, 3) saved stance poses [left, right]
  foot_yaw: jnp.ndarray  # (2,)
  yaw0: jnp.ndarray  # () torso heading at the start of the step
  yaw_mpc: jnp.ndarray  # () MPC frame yaw for this step (yaw0 + gamma_des)
  sw: swing.SwingState
  target: jnp.ndarray  # (3,) latest footstep target (world)
  target_yaw: jnp.ndarray  # ()
  mpc_u: jnp.ndarray  # (2,) latest MPC footstep in the MPC frame (before the residual)
  action: jnp.ndarray  # (3,) last total footstep (u_x, u_y, yaw) relative to the stance foot
  wbc_warm: tuple
  tau: jnp.ndarray  # (25,) last torque
  n_fallback: jnp.ndarray  # () int, WBC fallbacks so far
  n_mpc_bad: jnp.ndarray  # () int, non-finite MPC solutions so far
  com_xy0: jnp.ndarray  # (2,) CoM xy held during the initial balance
  slope: jnp.ndarray  # (2,) known ground slope (k_x, k_y): z = k_x x + k_y y + const
  planned: jnp.ndarray  # () bool, plan() ran since the last touchdown (the swing waits for it)


class TickInfo(NamedTuple):
  """Per-tick diagnostics."""

  switched: jnp.ndarray
  stance: jnp.ndarray  # stance sign after this tick
  land_pose: jnp.ndarray  # (3,) x, y, yaw of the foot that touched down (valid where switched)
  fallback: jnp.ndarray
  prim_res: jnp.ndarray
  forces: jnp.ndarray
  wbc: wbc.WbcOut


class Controller:
  """Holds the constants (model indices, MPC matrices, WBC constants)."""

  def __init__(self, m, idx: robot.Index, cfg: ControllerConfig = ControllerConfig()):
    self.m, self.idx, self.cfg = m, idx, cfg
    self.wbc = wbc.Wbc(m, idx, cfg.wbc_cfg)
    self.mpc = mpc.make_mpc(cfg.mpc_cfg)
    self.ap = cfg.mpc_cfg.alip
    q0 = robot.nominal_qpos(m)
    self.upper_q = jnp.asarray(q0[idx.upper_qadr], jnp.float32)
    self.dt = float(m.opt.timestep)

  # ------------------------------------------------------------------------- state

  def init(self, mx: mjx.Model, d: mjx.Data, stance0=1.0, slope=(0.0, 0.0)) -> CtrlState:
    """Controller state for a robot standing at `d` (feet on the floor)."""
    fp, fR = robot.foot_poses(self.idx, d)
    fyaw = jax.vmap(geometry.heading)(fR)
    yaw0 = geometry.heading(d.site_xmat[self.idx.torso_site].reshape(3, 3))
    stance0 = jnp.asarray(stance0, jnp.float32)
    sw_i = jnp.where(stance0 > 0, 0, 1)
    sw = swing.start(fp[sw_i], fyaw[sw_i], fp[sw_i], fyaw[sw_i], self.cfg.swing_cfg)
    z = jnp.zeros((), jnp.float32)
    return CtrlState(
        time=z, walking=jnp.array(False), stance=stance0, t_step=z, ds_left=jnp.array(0, jnp.int32),
        step_count=jnp.array(0, jnp.int32), foot_pos=fp, foot_yaw=fyaw,
        yaw0=yaw0, yaw_mpc=yaw0, sw=sw, target=fp[sw_i], target_yaw=fyaw[sw_i], mpc_u=jnp.zeros(2),
        action=jnp.zeros(3), wbc_warm=self.wbc.init_warm(), tau=jnp.zeros(self.idx.nu),
        n_fallback=jnp.array(0, jnp.int32), n_mpc_bad=jnp.array(0, jnp.int32),
        com_xy0=robot.com(mx, d)[:2], slope=jnp.asarray(slope, jnp.float32), planned=jnp.array(False))

  # ------------------------------------------------------------------------- helpers

  def _stance_index(self, s):
    return jnp.where(s.stance > 0, 1, 0)

  def alip_state(self, mx, d, s: CtrlState):
    """(x4 for the MPC, (z_c, L_z), p_st) about the stance sole in the MPC frame."""
    ist = self._stance_index(s)
    p_st = d.site_xpos[self.idx.foot_site][ist]
    x4, extra = robot.alip_state(mx, d, p_st, s.yaw_mpc, z_h=self.cfg.z_h)
    return x4, extra, p_st

  def remaining_time(self, s: CtrlState):
    """T_r >= 0 of the current step."""
    return jnp.maximum(self.cfg.t_s - s.t_step, 0.0)

  # ------------------------------------------------------------------------- plan

  def plan(self, mx, d, s: CtrlState, cmd: Command, residual=None) -> CtrlState:
    """MPC (+ residual in the MPC frame, in units of residual_scale) -> swing target replan."""
    cfg = self.cfg
    x4, _, p_st = self.alip_state(mx, d, s)
    ly = alip.ly_from_speed(self.ap, cmd.vx)
    lx = alip.lx_offset_from_speed(self.ap, cmd.vy)
    # The MPC frame is frozen at the step's start (yaw_mpc); pass psi0 so that the planner's footstep
    # frame psi0 + yaw_rate T_s is that same frame even if the yaw command changed within the step.
    psi0 = s.yaw_mpc - alip.yaw_per_step(self.ap, cmd.yaw_rate)
    out = self.mpc.solve(x4, self.remaining_time(s), s.stance, ly, lx, yaw_rate=cmd.yaw_rate,
                         k_x=s.slope[0], k_y=s.slope[1], p_st=p_st, psi0=psi0)
    res = jnp.zeros(3) if residual is None else jnp.clip(residual, -1.0, 1.0) * jnp.asarray(cfg.residual_scale)
    u = out.u_fp + res[:2]
    u = alip.clip_to_foot_box(u, s.stance, cfg.mpc_cfg.u_x_max, cfg.mpc_cfg.u_y_min, cfg.mpc_cfg.u_y_max)
    yaw_t = out.yaw + res[2]
    # Turning guard: in the stance-foot frame, keep sigma * y >= u_y_min (no cross-over).
    ist = self._stance_index(s)
    world = p_st + geometry.rot_z(out.yaw) @ jnp.stack([u[0], u[1], 0.0])
    world = alip.turning_guard(world, p_st, s.foot_yaw[ist], s.stance, cfg.mpc_cfg.u_y_min)
    target = world.at[2].set(p_st[2] + s.slope @ (world[:2] - p_st[:2]))
    ok = jnp.isfinite(target).all() & jnp.isfinite(yaw_t)
    target = jnp.where(ok, target, s.target)
    yaw_t = jnp.where(ok, yaw_t, s.target_yaw)
    sw = swing.replan(s.sw, s.t_step, target, yaw_t, cfg.swing_cfg)
    act = jnp.concatenate([u, (yaw_t - s.yaw0)[None]])
    return s._replace(sw=sw, target=target, target_yaw=yaw_t, mpc_u=out.u_fp, action=act, planned=jnp.array(True),
                      n_mpc_bad=s.n_mpc_bad + out.fallback.astype(jnp.int32))

  def should_plan(self, s: CtrlState, once_per_step: bool = False):
    """plan() is due: any control step of single support (high frequency), or only the first one
    after touchdown (low frequency). The swing does not start before the step's first plan."""
    single = s.walking & (s.ds_left == 0)
    if once_per_step:
      return single & ~s.planned
    return single

  def control_step(self, mx, d, s: CtrlState, cmd: Command, residual=None, once_per_step: bool = False,
                   xfrc_applied=None):
    """One control step (an RL step): plan() if due, then plan_every ticks of tick() + mjx.step.

    Returns (d, s, infos) with the TickInfo of every tick stacked on a leading axis.
    """
    s = jax.lax.cond(self.should_plan(s, once_per_step), lambda s: self.plan(mx, d, s, cmd, residual),
                     lambda s: s, s)

    def body(carry, _):
      d, s = carry
      s, tau, info = self.tick(mx, d, s, cmd)
      d = d.replace(ctrl=tau) if xfrc_applied is None else d.replace(ctrl=tau, xfrc_applied=xfrc_applied)
      return (mjx.step(mx, d), s), info

    (d, s), infos = jax.lax.scan(body, (d, s), None, length=self.cfg.plan_every)
    return d, s, infos

  # ------------------------------------------------------------------------- tick

  def tick(self, mx, d, s: CtrlState, cmd: Command):
    """FSM + trajectories + WBC for one control tick -> (state, tau, info)."""
    cfg, idx = self.cfg, self.idx
    fp, fR = robot.foot_poses(idx, d)
    contact = robot.foot_contacts(idx, d)
    ist = self._stance_index(s)
    isw = 1 - ist

    # Touchdown / forced switch (single support only).
    single = s.walking & (s.ds_left == 0) & s.planned
    sw_down = contact[isw] | (fp[isw, 2] - s.sw.z_f < cfg.td_height)
    switch = single & (((s.t_step > 0.5 * cfg.t_s) & sw_down) | (s.t_step > cfg.t_s + cfg.t_late))

    new_stance = jnp.where(switch, -s.stance, s.stance)
    yaw_now = geometry.heading(d.site_xmat[idx.torso_site].reshape(3, 3))
    # Save the landed foot as a flat stance pose; the other foot becomes the swing foot.
    f_yaw_meas = jax.vmap(geometry.heading)(fR)
    foot_pos = jnp.where(switch, s.foot_pos.at[isw].set(fp[isw]), s.foot_pos)
    foot_yaw = jnp.where(switch, s.foot_yaw.at[isw].set(f_yaw_meas[isw]), s.foot_yaw)
    gamma = alip.yaw_per_step(self.ap, cmd.yaw_rate)
    yaw0 = jnp.where(switch, yaw_now, s.yaw0)
    yaw_mpc = jnp.where(switch, yaw_now + gamma, s.yaw_mpc)
    new_sw_i = ist  # the old stance foot lifts
    sw_new = swing.start(fp[new_sw_i], f_yaw_meas[new_sw_i], fp[new_sw_i], f_yaw_meas[new_sw_i], cfg.swing_cfg)
    sw_state = jax.tree_util.tree_map(lambda a, b: jnp.where(switch, a, b), sw_new, s.sw)

    start_walk = (~s.walking) & (s.time >= cfg.balance_time)
    walking = s.walking | start_walk
    # Entering walking: fix the MPC frame at the current heading.
    yaw0 = jnp.where(start_walk, yaw_now, yaw0)
    yaw_mpc = jnp.where(start_walk, yaw_now + gamma, yaw_mpc)
    ds_left = jnp.where(switch | start_walk, cfg.ds_ticks, jnp.maximum(s.ds_left - 1, 0))
    planned = s.planned & ~switch & ~start_walk
    in_ds = (ds_left > 0) | ~walking | ~planned
    t_step = jnp.where(switch, 0.0, s.t_step)
    s = s._replace(stance=new_stance, foot_pos=foot_pos, foot_yaw=foot_yaw, yaw0=yaw0, yaw_mpc=yaw_mpc,
                   sw=sw_state, ds_left=ds_left, t_step=t_step, walking=walking,
                   step_count=s.step_count + switch.astype(jnp.int32), planned=planned,
                   target=jnp.where(switch, fp[new_sw_i], s.target))
    ist = self._stance_index(s)
    isw = 1 - ist

    # References.
    ref = swing.evaluate(s.sw, s.t_step, cfg.swing_cfg)
    R_plane = plane_rotation(s.slope)
    st_pos, st_R = s.foot_pos, jax.vmap(lambda y: R_plane @ geometry.rot_z(y))(s.foot_yaw)
    swing_R = R_plane @ geometry.rot_z(ref.yaw)
    swing_mask = jnp.where(in_ds, 0.0, 1.0)
    is_sw = (jnp.arange(2) == isw) & ~in_ds
    foot_pos_ref = jnp.where(is_sw[:, None], ref.pos[None], st_pos)
    foot_vel_ref = jnp.where(is_sw[:, None], ref.vel[None], 0.0)
    foot_acc_ref = jnp.where(is_sw[:, None], ref.acc[None], 0.0)
    foot_R_ref = jnp.where(is_sw[:, None, None], swing_R[None], st_R)
    foot_w_ref = jnp.where(is_sw[:, None], jnp.array([0.0, 0.0, 1.0]) * ref.yaw_rate, 0.0)
    fz_max = jnp.where(in_ds, cfg.fz_double, jnp.where(is_sw, 0.0, cfg.fz_stance))
    fz_max = jnp.where(~walking, cfg.fz_stance, fz_max)
    # Torso: yaw blends from yaw0 to yaw_mpc over the step (smoothstep), roll = pitch = 0.
    ph = jnp.clip(s.t_step / cfg.t_s, 0.0, 1.0)
    blend = ph * ph * (3 - 2 * ph)
    dblend = 6 * ph * (1 - ph) / cfg.t_s
    dyaw = geometry.wrap_angle(s.yaw_mpc - s.yaw0)
    torso_yaw = s.yaw0 + blend * dyaw
    ground = jnp.where(in_ds, jnp.mean(st_pos[:, 2]), st_pos[ist, 2])
    refs = wbc.WbcRefs(
        com_z=ground + cfg.z_h, torso_R=geometry.rot_z(torso_yaw), torso_w=jnp.array([0.0, 0.0, 1.0]) * dblend * dyaw,
        foot_pos=foot_pos_ref, foot_vel=foot_vel_ref, foot_acc=foot_acc_ref, foot_R=foot_R_ref, foot_w=foot_w_ref,
        swing=is_sw.astype(jnp.float32) * swing_mask, fz_max=fz_max, upper_q=self.upper_q,
        com_xy=s.com_xy0, com_xy_on=jnp.where(walking, 0.0, 1.0))
    out = self.wbc.solve(mx, d, refs, s.wbc_warm, s.tau)
    advance = walking & ~in_ds & ~start_walk
    s = s._replace(
        time=s.time + self.dt, t_step=jnp.where(advance & ~switch, s.t_step + self.dt, s.t_step),
        wbc_warm=out.warm, tau=out.tau,
        n_fallback=s.n_fallback + out.fallback.astype(jnp.int32))
    land = jnp.concatenate([fp[new_sw_i ^ 1, :2], f_yaw_meas[new_sw_i ^ 1][None]])
    return s, out.tau, TickInfo(switch, s.stance, land, out.fallback, out.prim_res, out.forces, out)


def plane_rotation(slope: jnp.ndarray) -> jnp.ndarray:
  """Rotation taking world z onto the normal of the plane z = k_x x + k_y y (identity when flat)."""
  n = jnp.array([-slope[0], -slope[1], 1.0])
  n = n / jnp.linalg.norm(n)
  axis = jnp.array([-n[1], n[0], 0.0])  # z x n
  s = jnp.linalg.norm(axis)
  c = n[2]
  k = axis / jnp.where(s > 1e-9, s, 1.0)
  K = geometry.skew(k)
  return jnp.eye(3) + s * K + (1 - c) * (K @ K)
