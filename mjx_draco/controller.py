"""ALIP-MPC + swing + WBC controller for ONE env: state pytree, FSM, plan() and tick().

No RL knowledge: a residual (dx, dy, dyaw) in the MPC frame can be passed to plan(); zero gives
the MPC-only baseline (`prior="none"` makes the action the footstep itself, without the MPC).
Stance sign: +1 right foot in stance, -1 left foot in stance.

Gait timing per step (the paper's controller, docs/REFERENCE.md §5.3): the switch tick and then
`ds_ticks - 1` more ticks of double support (both feet stance, F_z^max = 310 N each), then single
support. The first plan of a step runs right after the double support, in whichever tick of the
control step that falls (so double support lasts exactly `ds_ticks` ticks); in the high-frequency
mode the plan is also refreshed at the start of every later control step of single support
(114 Hz), in the low-frequency mode never. The swing foot lands when its sole's contact sensor
finds the ground after half the swing (not a height test: that only holds on flat ground); at
T_s + t_late the switch is forced. The swing's landing height comes from the planned target
(the ground plane under the footstep).

The step time T_s and the CoM height z_H are those of the ALIP model (`mpc_cfg.alip`): the MPC,
the swing, the FSM and the WBC's CoM-height task all read them from there; `t_extra` lengthens the
MPC's own model step only (the robot's steps last longer than T_s, docs/CONTROLLER.md).

Kinematics: `control_step` advances the physics with `robot.physics_step`, which leaves `d` with
the position/velocity stages evaluated for its own qpos/qvel, so every tick's WBC sees one
consistent state (with `mjx.step`, xpos/cdof/qM/qfrc_bias would lag qpos/qvel by one step).
`delayed_sensing` (an ablation) lets ticks 2..plan_every read the consistent state of the tick before instead.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjx_draco import alip, config, geometry, mpc, robot, swing, wbc

RESIDUAL_BOXES = ("extended", "mpc", "none")
RESIDUAL_BOUND = 1.0  # |residual| per component, in action units: a footstep moves by at most residual_scale


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
  """Gait and task settings around the MPC and the WBC."""

  ds_ticks: int = 3  # double-support ticks per step, the switch tick included (rpc: 3)
  plan_every: int = 5
  # True (rpc): a step's first plan runs at the tick its double support ends, anywhere in a control
  # step, so under vmap the MPC is evaluated on every tick. False: only at a control step's first tick
  # (double support lasts up to plan_every - 1 ticks longer), one MPC evaluation per control step.
  plan_midstep: bool = True
  # An ablation of the sensing, for speed: True, ticks 2..plan_every of a control step read the state one tick old
  # (consistent: the kinematics, inertia and bias mjx.step evaluates at the state it starts from, with that state's
  # qpos/qvel), so those ticks cost one constraint solve instead of two on MuJoCo Warp; the first tick reads the
  # fresh state and control_step still returns it. False (the default): every tick reads its own fresh state.
  delayed_sensing: bool = False
  t_late: float = 0.05  # forced switch this long after T_s
  # The MPC's model of a step lasts T_s + t_extra (its remaining time is T_s + t_extra - t_step): the time from
  # the swing's planned landing to the real touchdown, and the double support, which the ALIP model's
  # instantaneous switch leaves out. The swing, the FSM and the observation keep T_s. 0: the authors' model.
  t_extra: float = 0.0
  # (k [s per m/s], v0 [m/s]): forward of the command v0 the MPC's remaining time grows by k (v_cmd - v0) more
  # (the lag grows with forward speed: 18.5 ms at +0.3, 35.4 ms at +0.5 m/s, under 9 ms backward; tools.step_timing).
  # Only the remaining time follows the command (the model step, T_s + t_extra, is built once). (0, 0): off.
  t_extra_speed: tuple = (0.0, 0.0)
  fz_stance: float = 600.0
  fz_double: float = 310.0
  balance_time: float = 0.1  # double-support balance (CoM xy tracked) before the first step
  residual_scale: tuple = (0.05, 0.05, 0.05)  # residual action units (m, m, rad) per unit action
  # Outer bound on the final footstep (MPC + residual): "extended" = the MPC's foot box widened by the
  # residual scale (|u_x| <= u_x_max + s_x, sigma u_y <= u_y_max + s_y), so a residual can lengthen a
  # step whose MPC target sits on the box; "mpc" = the MPC's own box (a saturated MPC step cannot be
  # lengthened); "none" = no outer bound (the authors' code). The self-collision inner edge
  # (sigma u_y >= u_y_min) and the turning guard apply in every setting.
  residual_box: str = "extended"
  swing_cfg: swing.SwingConfig = swing.SwingConfig()
  wbc_cfg: wbc.WbcConfig = wbc.WbcConfig()
  mpc_cfg: mpc.MpcConfig = mpc.MpcConfig()
  # RL-only footstep box (prior="none"): the action (-1..1) maps to u_x = a_x * no_prior_range[0],
  # sigma u_y = mid + a_y * no_prior_range[1] (mid = the middle of the foot box), yaw = a_yaw * [2].
  no_prior_range: tuple = (0.25, 0.205, 0.35)

  def __post_init__(self):
    # One source for T_s: the ALIP model's. A swing config left at its default follows it.
    t_s = self.mpc_cfg.alip.t_s
    if not 0.0 <= self.t_extra < t_s:
      raise ValueError(f"t_extra must be in [0, T_s = {t_s}) s, got {self.t_extra}")
    if len(self.t_extra_speed) != 2 or not 0.0 <= self.t_extra_speed[0] < t_s:
      raise ValueError(f"t_extra_speed must be (k, v0) with k in [0, T_s = {t_s}) s per m/s, got {self.t_extra_speed}")
    if self.residual_box not in RESIDUAL_BOXES:
      raise ValueError(f"residual_box must be one of {', '.join(RESIDUAL_BOXES)}, got {self.residual_box!r}")
    if self.swing_cfg.T_s != t_s:
      if self.swing_cfg.T_s != swing.SwingConfig().T_s:
        raise ValueError(f"swing_cfg.T_s = {self.swing_cfg.T_s} differs from mpc_cfg.alip.t_s = {t_s}: "
                         "set the step time once, in mpc_cfg.alip.t_s")
      object.__setattr__(self, "swing_cfg", dataclasses.replace(self.swing_cfg, T_s=t_s))

  def footstep_box(self) -> tuple:
    """(u_x_max, u_y_min, u_y_max) that bound the final footstep (MPC + residual), see residual_box."""
    mc = self.mpc_cfg
    if self.residual_box == "mpc":
      return mc.u_x_max, mc.u_y_min, mc.u_y_max
    if self.residual_box == "none":
      return float("inf"), mc.u_y_min, float("inf")
    return mc.u_x_max + self.residual_scale[0], mc.u_y_min, mc.u_y_max + self.residual_scale[1]

  @property
  def t_s(self) -> float:
    """Nominal step time T_s [s] (from the ALIP model)."""
    return self.mpc_cfg.alip.t_s

  @property
  def z_h(self) -> float:
    """Nominal CoM height z_H above the stance contact [m] (from the ALIP model)."""
    return self.mpc_cfg.alip.z_h


def clip_residual(residual):
  """The residual's bound, defined here only: each component (action units) clipped to +-RESIDUAL_BOUND, so that a
  residual moves the MPC footstep by at most ControllerConfig.residual_scale (5 cm, 5 cm, 0.05 rad; prior "none":
  no_prior_range). plan() bounds whatever residual it is given with it; DracoEnv.residual bounds the policy's action
  with it and, once the scripted law's part is added, their sum, which is what the env passes to plan()."""
  return jnp.clip(jnp.asarray(residual, jnp.float32), -RESIDUAL_BOUND, RESIDUAL_BOUND)


def config_overrides(cfg: "ControllerConfig") -> dict:
  """The fields of `cfg` that differ from ControllerConfig()'s (`config.diff`): what a training run and an
  exported policy record, so that an evaluation rebuilds the controller the policy was trained on."""
  return config.diff(cfg, ControllerConfig())


def config_with(over: dict) -> "ControllerConfig":
  """ControllerConfig() with the nested overrides `over` applied (`config.apply`)."""
  return config.apply(ControllerConfig(), over)


def parse_overrides(items, flag: str = "--ctrl") -> dict:
  """`--ctrl NAME=VALUE` strings -> ControllerConfig overrides (`config.parse`; ValueError on a bad one)."""
  return config.parse(items, ControllerConfig(), flag)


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
  ds_left: jnp.ndarray  # () int, double-support ticks still to run after this one
  step_count: jnp.ndarray  # () int
  foot_pos: jnp.ndarray  # (2, 3) saved stance poses [left, right]
  foot_yaw: jnp.ndarray  # (2,)
  yaw0: jnp.ndarray  # () torso heading at the start of the step
  yaw_mpc: jnp.ndarray  # () MPC frame yaw for this step (yaw0 + gamma_des)
  sw: swing.SwingState
  target: jnp.ndarray  # (3,) latest footstep target (world)
  target_yaw: jnp.ndarray  # ()
  mpc_u: jnp.ndarray  # (2,) latest MPC footstep in the MPC frame (before the residual)
  action: jnp.ndarray  # (3,) total footstep the swing follows: (u_x, u_y) from the stance foot in the
  #                        footstep frame, yaw relative to yaw0 (the swing's own target, freeze included)
  wbc_warm: wbc.WbcWarm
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
  double_support: jnp.ndarray  # () bool, this tick ran in double support (both feet stance)
  fallback: jnp.ndarray
  prim_res: jnp.ndarray
  forces: jnp.ndarray
  wbc: wbc.WbcOut


class Controller:
  """Holds the constants (model indices, MPC matrices, WBC constants)."""

  def __init__(self, m, idx: robot.Index, cfg: ControllerConfig = ControllerConfig()):
    self.m, self.idx, self.cfg = m, idx, cfg
    self.wbc = wbc.Wbc(m, idx, cfg.wbc_cfg)
    self.ap = cfg.mpc_cfg.alip
    # The MPC's own ALIP model (self.mpc.cfg.alip): the nominal one with the step time T_s + t_extra.
    self.mpc = mpc.make_mpc(dataclasses.replace(
        cfg.mpc_cfg, alip=dataclasses.replace(self.ap, t_s=self.ap.t_s + cfg.t_extra)))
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
    """Foot index (0 left, 1 right, the order of the foot arrays) of the stance foot."""
    return jnp.where(s.stance > 0, 1, 0)

  def alip_state(self, mx, d, s: CtrlState):
    """(x4 for the MPC, (z_c, L_z), p_st) about the stance sole in the MPC frame."""
    stance_i = self._stance_index(s)
    p_st = d.site_xpos[self.idx.foot_site][stance_i]
    x4, extra = robot.alip_state(mx, d, p_st, s.yaw_mpc, z_h=self.cfg.z_h)
    return x4, extra, p_st

  def remaining_time(self, s: CtrlState):
    """T_r >= 0 of the current step."""
    return jnp.maximum(self.cfg.t_s - s.t_step, 0.0)

  def mpc_time_shift(self, vx_cmd):
    """What the MPC's remaining time adds to T_r: t_extra + k max(v_cmd - v0, 0) (ControllerConfig.t_extra_speed)."""
    k, v0 = self.cfg.t_extra_speed
    return self.cfg.t_extra + k * jnp.maximum(vx_cmd - v0, 0.0)

  # ------------------------------------------------------------------------- plan

  def plan(self, mx, d, s: CtrlState, cmd: Command, residual=None, prior: str = "mpc") -> CtrlState:
    """MPC (+ residual in the MPC frame, in units of residual_scale) -> swing target replan.

    prior="mpc": footstep = MPC footstep + clip_residual(residual) * residual_scale (each component within
    +-RESIDUAL_BOUND = 1 action unit), then the footstep box of `cfg.residual_box` (by default the MPC's box widened
    by the residual scale).
    prior="none": no MPC (RL only); the action alone sets the footstep in the footstep frame
    (see ControllerConfig.no_prior_range), yaw = MPC-frame heading + action yaw.
    s.target / s.action afterwards describe the target the swing follows (unchanged inside the
    swing's freeze window, where the replan is ignored).
    """
    if prior not in ("mpc", "none"):
      raise ValueError(f"prior must be 'mpc' or 'none', got {prior!r}")
    cfg, mc = self.cfg, self.cfg.mpc_cfg
    with jax.named_scope("mpc"):
      x4, _, p_st = self.alip_state(mx, d, s)
      ly = alip.ly_from_speed(self.ap, cmd.vx)
      lx = alip.lx_offset_from_speed(self.ap, cmd.vy)
      # The MPC frame is frozen at the step's start (yaw_mpc); pass psi0 so that the planner's footstep
      # frame psi0 + yaw_rate T_s is that same frame even if the yaw command changed within the step.
      psi0 = s.yaw_mpc - alip.yaw_per_step(self.mpc.cfg.alip, cmd.yaw_rate)
      act_in = jnp.zeros(3) if residual is None else clip_residual(residual)
      if prior == "mpc":
        t_r = self.remaining_time(s) + self.mpc_time_shift(cmd.vx)
        out = self.mpc.solve(x4, t_r, s.stance, ly, lx, yaw_rate=cmd.yaw_rate, k_x=s.slope[0], k_y=s.slope[1],
                             p_st=p_st, psi0=psi0)
        res = act_in * jnp.asarray(cfg.residual_scale)
        u_fp, frame_yaw, bad = out.u_fp, out.yaw, out.fallback
        u = u_fp + res[:2]
        yaw_t = out.yaw + res[2]
      else:
        rx, ry, ryaw = cfg.no_prior_range
        mid = 0.5 * (mc.u_y_min + mc.u_y_max)
        u_fp = jnp.zeros(2)
        frame_yaw, bad = s.yaw_mpc, jnp.array(False)
        u = jnp.stack([act_in[0] * rx, s.stance * (mid + act_in[1] * ry)])
        yaw_t = s.yaw_mpc + act_in[2] * ryaw
    with jax.named_scope("fsm_swing"):
      box = cfg.footstep_box() if prior == "mpc" else (mc.u_x_max, mc.u_y_min, mc.u_y_max)
      u = alip.clip_to_foot_box(u, s.stance, *box)
      # Turning guard: in the stance-foot frame, keep sigma * y >= u_y_min (no cross-over).
      stance_i = self._stance_index(s)
      world = p_st + geometry.rot_z(frame_yaw) @ jnp.stack([u[0], u[1], 0.0])
      world = alip.turning_guard(world, p_st, s.foot_yaw[stance_i], s.stance, mc.u_y_min)
      target = world.at[2].set(p_st[2] + s.slope @ (world[:2] - p_st[:2]))
      ok = jnp.isfinite(target).all() & jnp.isfinite(yaw_t)
      target = jnp.where(ok, target, s.target)
      yaw_t = jnp.where(ok, yaw_t, s.target_yaw)
      sw = swing.replan(s.sw, s.t_step, target, yaw_t, cfg.swing_cfg, z_f=target[2])
      # What the swing follows (the replan is ignored in the freeze window): report that, not the plan.
      followed = jnp.concatenate([sw.target[:2], sw.z_f[None]])
      act = _rel_pose(followed, sw.target[2], p_st, frame_yaw, s.yaw0)
    return s._replace(sw=sw, target=followed, target_yaw=geometry.wrap_angle(sw.target[2]), mpc_u=u_fp,
                      action=act, planned=jnp.array(True), n_mpc_bad=s.n_mpc_bad + (bad | ~ok).astype(jnp.int32))

  def should_plan(self, s: CtrlState, once_per_step: bool = False, step_start: bool = True):
    """plan() is due: the first plan of a step (right after its double support, in any tick), and in
    the high-frequency mode also at the start of every control step of single support."""
    single = s.walking & (s.ds_left == 0)
    first = single & ~s.planned
    if once_per_step or not step_start:
      return first
    return single

  def control_step(self, mx, d, s: CtrlState, cmd: Command, residual=None, once_per_step: bool = False,
                   xfrc_applied=None, prior: str = "mpc"):
    """One control step (an RL step): plan_every ticks of [plan() if due] + tick() + physics.

    plan() is due at the step's first tick in single support (high frequency) and, in any tick, when
    a new step's double support has just ended (both modes), with the same residual. The physics is
    `robot.physics_step`, so `d` is returned with fresh kinematics. Returns (d, s, infos) with the
    TickInfo of every tick stacked on a leading axis.
    """

    midstep, last = self.cfg.plan_midstep, self.cfg.plan_every - 1

    def plan_if(due, d, s):
      return jax.lax.cond(due, lambda s: self.plan(mx, d, s, cmd, residual, prior), lambda s: s, s)

    def tick_and_act(k, d, view, s):
      if midstep:
        due = jnp.where(k == 0, self.should_plan(s, once_per_step), self.should_plan(s, step_start=False))
        s = plan_if(due, view, s)
      s, tau, info = self.tick(mx, view, s, cmd)
      d = d.replace(ctrl=tau) if xfrc_applied is None else d.replace(ctrl=tau, xfrc_applied=xfrc_applied)
      return d, s, info

    def body(carry, k):  # every tick reads its own fresh state (the default)
      d, s = carry
      d, s, info = tick_and_act(k, d, d, s)
      return (robot.physics_step(mx, d), s), info

    def stale(d):  # mjx.step alone, and the state it started from with the kinematics it evaluated there
      return robot.step_delayed(mx, d)

    def fresh(d):  # the last tick: the new state's own kinematics, as the default returns it
      nxt = robot.step_fresh(mx, d)
      return nxt, nxt

    def body_delayed(carry, k):  # delayed_sensing: (data, what the next tick reads, state)
      d, view, s = carry
      d, s, info = tick_and_act(k, d, view, s)
      d, view = jax.lax.cond(k == last, fresh, stale, d)
      return (d, view, s), info

    if not midstep:
      s = plan_if(self.should_plan(s, once_per_step), d, s)
    if self.cfg.delayed_sensing:
      (d, _, s), infos = jax.lax.scan(body_delayed, (d, d, s), jnp.arange(self.cfg.plan_every))
    else:
      (d, s), infos = jax.lax.scan(body, (d, s), jnp.arange(self.cfg.plan_every))
    return d, s, infos

  # ------------------------------------------------------------------------- tick

  def tick(self, mx, d, s: CtrlState, cmd: Command):
    """FSM + trajectories + WBC for one control tick -> (state, tau, info)."""
    cfg, idx = self.cfg, self.idx
    fp, fR = robot.foot_poses(idx, d)
    contact = robot.foot_contacts(idx, d)
    stance_i = self._stance_index(s)
    swing_i = 1 - stance_i

    # Touchdown (the swing sole's contact sensor, after half the swing) / forced switch; single support only.
    single = s.walking & (s.ds_left == 0) & s.planned
    sw_down = contact[swing_i]
    switch = single & (((s.t_step > 0.5 * cfg.t_s) & sw_down) | (s.t_step > cfg.t_s + cfg.t_late))

    new_stance = jnp.where(switch, -s.stance, s.stance)
    yaw_now = geometry.heading(d.site_xmat[idx.torso_site].reshape(3, 3))
    # Save the landed foot as a flat stance pose; the other foot becomes the swing foot.
    f_yaw_meas = jax.vmap(geometry.heading)(fR)
    foot_pos = jnp.where(switch, s.foot_pos.at[swing_i].set(fp[swing_i]), s.foot_pos)
    foot_yaw = jnp.where(switch, s.foot_yaw.at[swing_i].set(f_yaw_meas[swing_i]), s.foot_yaw)
    gamma = alip.yaw_per_step(self.ap, cmd.yaw_rate)
    yaw0 = jnp.where(switch, yaw_now, s.yaw0)
    yaw_mpc = jnp.where(switch, yaw_now + gamma, s.yaw_mpc)
    new_sw_i = stance_i  # the old stance foot lifts
    sw_new = swing.start(fp[new_sw_i], f_yaw_meas[new_sw_i], fp[new_sw_i], f_yaw_meas[new_sw_i], cfg.swing_cfg)
    sw_state = jax.tree_util.tree_map(lambda a, b: jnp.where(switch, a, b), sw_new, s.sw)

    start_walk = (~s.walking) & (s.time >= cfg.balance_time)
    walking = s.walking | start_walk
    # Entering walking: fix the MPC frame at the current heading.
    yaw0 = jnp.where(start_walk, yaw_now, yaw0)
    yaw_mpc = jnp.where(start_walk, yaw_now + gamma, yaw_mpc)
    # Double support: this tick (the switch) and ds_ticks - 1 more; ds_left counts those still to run.
    new_ds = switch | start_walk
    in_ds = new_ds | (s.ds_left > 0) | ~walking
    ds_left = jnp.where(new_ds, max(cfg.ds_ticks - 1, 0), jnp.maximum(s.ds_left - 1, 0))
    planned = s.planned & ~new_ds
    in_ds = in_ds | ~planned
    t_step = jnp.where(switch, 0.0, s.t_step)
    s = s._replace(stance=new_stance, foot_pos=foot_pos, foot_yaw=foot_yaw, yaw0=yaw0, yaw_mpc=yaw_mpc,
                   sw=sw_state, ds_left=ds_left, t_step=t_step, walking=walking,
                   step_count=s.step_count + switch.astype(jnp.int32), planned=planned,
                   target=jnp.where(switch, fp[new_sw_i], s.target),
                   action=jnp.where(switch, _rel_pose(fp[new_sw_i], f_yaw_meas[new_sw_i], fp[swing_i], yaw_mpc, yaw0),
                                    s.action))
    stance_i = self._stance_index(s)
    swing_i = 1 - stance_i

    # References.
    ref = swing.evaluate(s.sw, s.t_step, cfg.swing_cfg)
    R_plane = geometry.plane_rotation(s.slope)
    st_pos, st_R = s.foot_pos, jax.vmap(lambda y: R_plane @ geometry.rot_z(y))(s.foot_yaw)
    swing_R = R_plane @ geometry.rot_z(ref.yaw)
    swing_mask = jnp.where(in_ds, 0.0, 1.0)
    is_sw = (jnp.arange(2) == swing_i) & ~in_ds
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
    # CoM height: z_H above the ground plane under the CoM (docs/REFERENCE.md §2.5, §7); on flat ground
    # z_H above the stance sole (the mean of both in double support).
    ground = jnp.where(in_ds, jnp.mean(st_pos, 0), st_pos[stance_i])
    com_xy = robot.com(mx, d)[:2]
    com_z_ref = ground[2] + s.slope @ (com_xy - ground[:2]) + cfg.z_h
    refs = wbc.WbcRefs(
        com_z=com_z_ref, torso_R=geometry.rot_z(torso_yaw), torso_w=jnp.array([0.0, 0.0, 1.0]) * dblend * dyaw,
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
    return s, out.tau, TickInfo(switch, s.stance, land, in_ds, out.fallback, out.prim_res, out.forces, out)


def _rel_pose(p, yaw, p_st, frame_yaw, yaw0):
  """(x, y) of p relative to p_st in the frame Rz(frame_yaw), and yaw - yaw0 (the `action` encoding)."""
  rel = geometry.rot_z(frame_yaw).T @ (p - p_st)
  return jnp.stack([rel[0], rel[1], geometry.wrap_angle(yaw - yaw0)])
