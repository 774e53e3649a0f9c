"""Run the ALIP-MPC + WBC controller on DRACO 3 in MJX for N envs and report what happened.

  python -m eval.rollout --envs 4 --seconds 20 --vx 0.3 --out result.json --plot walk.png
  python -m eval.rollout --profile forward-ramp --seconds 12 --push 35,1.0,90,4.0
  python -m eval.rollout --vx 0.3 --seconds 6 --video walk.mp4

A fall is the env's termination (`env.fallen`: the CoM height above the stance sole outside [0.45, 1.0] m, or
a non-finite state; with --policy, the bounds it was trained under); a fallen env is frozen from then on.

Result JSON keys: fell, time_alive_s, mean_vx, mean_vy, mean_yaw_rate (per env, heading frame,
measured from the first touchdown to the end or the fall), cmd_vx, cmd_vy, cmd_yaw_rate (time
averages of the command over the same window), traces (per plan step, first --trace-envs envs),
footsteps (touchdowns per env: t, x, y, yaw, side), qp_fallbacks, mpc_fallbacks, max_abs_tau,
steps, ds_ticks (double-support ticks of each step), qp_unconverged / qp_torque_limited /
qp_contact_limited (ticks whose WBC solve was unconverged / had a motor-limit / a wrench-cone row of a
loaded foot active), wall_s.

The result record and the plot (`summarize`, `plot`, eval.baseline's too) live in eval/rollout_summary.py, the
renderers of --video and --frames in eval/render.py.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time

if "--video" in sys.argv or "--frames" in sys.argv:  # offscreen rendering; set before mujoco is imported
  os.environ.setdefault("MUJOCO_GL", "egl")

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from eval import render
from eval.rollout_summary import heading_velocity, mean_rate, plot, summarize  # noqa: F401  (re-exported)
from mjx_draco import controller, robot, tasks
from mjx_draco import env as env_mod
from mjx_draco import policy as policy_mod

# Named command profiles: list of (t_start, vx, vy, yaw_rate), piecewise constant.
PROFILES = {
    "in-place": [(0.0, 0.0, 0.0, 0.0)],
    "forward": [(0.0, 0.3, 0.0, 0.0)],
    "backward": [(0.0, -0.3, 0.0, 0.0)],
    "left": [(0.0, 0.0, 0.2, 0.0)],
    "right": [(0.0, 0.0, -0.2, 0.0)],
    "turn": [(0.0, 0.0, 0.0, 0.5)],
    "forward-ramp": [(0.0, 0.0, 0.0, 0.0), (2.0, 0.2, 0.0, 0.0), (4.0, 0.4, 0.0, 0.0), (6.0, 0.6, 0.0, 0.0),
                     (8.0, 0.8, 0.0, 0.0)],
    "lateral-ramp": [(0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.2, 0.0), (4.0, 0.0, 0.4, 0.0), (6.0, 0.0, 0.6, 0.0),
                     (8.0, 0.0, 0.8, 0.0)],
    "turn-ramp": [(0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.4), (4.0, 0.0, 0.0, 0.8), (6.0, 0.0, 0.0, 1.27)],
    "mixed": [(0.0, 0.0, 0.0, 0.0), (2.0, 0.3, 0.0, 0.0), (5.0, 0.3, 0.0, 0.4), (8.0, 0.0, 0.2, 0.0),
              (11.0, -0.2, 0.0, 0.0)],
}


def parse_push(text: str | None):
  """'force,duration,direction_deg,time' -> tuple, with a clear error."""
  if not text:
    return None
  try:
    f, dur, direction, t = (float(v) for v in text.split(","))
  except ValueError:
    raise SystemExit(f"--push expects 'force,duration,direction_deg,time' (e.g. 35,1.0,90,3.0), got '{text}'")
  if dur <= 0:
    raise SystemExit("--push duration must be > 0")
  return f, dur, direction, t


def command_schedule(args, n_plan: int, dt_plan: float) -> np.ndarray:
  """(n_plan, 3) command (vx, vy, yaw_rate) per plan step."""
  if args.profile:
    if args.profile not in PROFILES:
      raise SystemExit(f"unknown --profile '{args.profile}'; choose from {', '.join(sorted(PROFILES))}")
    segs = PROFILES[args.profile]
  else:
    segs = [(0.0, args.vx, args.vy, args.yaw_rate)]
  t = np.arange(n_plan) * dt_plan
  cmd = np.zeros((n_plan, 3), np.float32)
  for t0, vx, vy, wz in segs:
    cmd[t >= t0] = (vx, vy, wz)
  return cmd


def floor_quat(deg: float, direction_deg: float = 0.0) -> np.ndarray:
  """Floor orientation of a plane through the origin rising `deg` degrees towards `direction_deg`."""
  a, b = np.deg2rad(deg), np.deg2rad(direction_deg)
  axis = np.array([-np.sin(b), np.cos(b), 0.0])  # rotating z about this axis by -a tilts it up along b
  return np.concatenate([[np.cos(-a / 2)], np.sin(-a / 2) * axis])


def floor_slope(deg: float, direction_deg: float = 0.0) -> tuple:
  """(k_x, k_y) of that plane: z = k_x x + k_y y."""
  k = np.tan(np.deg2rad(deg))
  b = np.deg2rad(direction_deg)
  return (float(k * np.cos(b)), float(k * np.sin(b)))


def policy_dynamics(args):
  """(ControllerConfig overrides, MJX iterations, line-search iterations) for the rollout: with --policy,
  those the policy was trained with, unless --ctrl / --mjx-iterations / --mjx-ls-iterations set them."""
  over, it, ls = args.ctrl_over, args.mjx_iterations, args.mjx_ls_iterations
  if getattr(args, "policy", None):
    cfg = _policy_env_config(args.policy)
    p_it, p_ls = env_mod.solver_settings(cfg.get("env", {}))
    over = over or env_mod.policy_ctrl(cfg)
    it = it if it is not None else p_it
    ls = ls if ls is not None else p_ls
  return over, it, ls


def _policy_env_config(path) -> dict:
  """The env config a policy file records (one-line SystemExit if it cannot be read)."""
  try:
    return policy_mod.load_policy(path).env_config
  except (FileNotFoundError, ValueError) as e:
    raise SystemExit(f"--policy: {e}") from None


def fall_bounds(args) -> tuple:
  """(z_min, z_max) of the fall rule (`env.fallen`): with --policy those it was trained under, else the env's."""
  z_min, z_max = env_mod.Z_MIN, env_mod.Z_MAX
  if getattr(args, "policy", None):
    env = _policy_env_config(args.policy).get("env", {})
    z_min, z_max = env.get("z_min", z_min), env.get("z_max", z_max)
  return float(z_min), float(z_max)


def build(args):
  """Model, controller and the jitted batched rollout (the floor orientation is a per-env input)."""
  over, it, ls = policy_dynamics(args)
  m = robot.set_solver(robot.load_model(), it, ls)
  if args.leg_torque_limit:
    set_leg_torque_limit(m, args.leg_torque_limit)
  idx = robot.make_index(m)
  cfg = controller.config_with(over)
  if args.stand:  # double-support balance only: never start stepping
    cfg = dataclasses.replace(cfg, balance_time=float("inf"))
  mx = robot.put_model(m)
  ctrl = controller.Controller(m, idx, cfg)
  policy_fn, policy_kw = (None, {})
  if getattr(args, "policy", None):  # trained residual policy (.npz of train.ppo)
    try:
      policy_fn, policy_kw = policy_mod.rollout_residual(args.policy, args.once_per_step)
    except (FileNotFoundError, ValueError, NotImplementedError) as e:
      raise SystemExit(f"--policy {args.policy}: {e}") from None
  z_min, z_max = fall_bounds(args)
  ticks = cfg.plan_every
  push = parse_push(args.push)
  dt = float(m.opt.timestep)
  floor_id = int(robot._id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor"))  # pylint: disable=protected-access

  def one_env(d, s, cmds, plan_t0, fquat):
    mx_e = mx.replace(geom_quat=mx.geom_quat.at[floor_id].set(fquat))

    def plan_step(carry, xs):
      d, s, alive, tmax, kinds = carry
      c, t_plan = xs
      cmd = controller.Command(c[0], c[1], c[2])
      xfrc = None
      if push is not None:  # the env's push (`env.push_xfrc`) at a fixed time of the plan-step clock
        f, dur, direction, t0 = push
        fvec = f * jnp.array([np.cos(np.deg2rad(direction)), np.sin(np.deg2rad(direction)), 0.0])
        xfrc = env_mod.push_xfrc(d.xfrc_applied, idx.torso_body, t_plan, t0, dur, fvec)
      residual = None if policy_fn is None else policy_fn(mx_e, d, s, c)
      d_new, s_new, info = ctrl.control_step(mx_e, d, s, cmd, residual=residual, once_per_step=args.once_per_step,
                                             xfrc_applied=xfrc, **policy_kw)
      # Fall: the env's termination rule, on the CoM height above the stance sole after the step.
      _, extra_new, _ = ctrl.alip_state(mx_e, d_new, s_new)
      alive_new = alive & ~env_mod.fallen(extra_new[0], robot.is_finite(d_new), z_min, z_max)
      # A fallen env is frozen (physics and controller stop changing) so its numbers stay finite.
      d = jax.tree_util.tree_map(lambda a, b: jnp.where(alive_new, a, b), d_new, d)
      s = jax.tree_util.tree_map(lambda a, b: jnp.where(alive_new, a, b), s_new, s)
      tmax = jnp.maximum(tmax, jnp.where(alive_new, jnp.abs(info.wbc.tau).max(), 0.0))
      # WBC solve kinds while alive: unconverged, torque-limited, contact-limited ticks.
      kinds = kinds + alive_new * jnp.stack([info.wbc.unconverged.sum(), info.wbc.torque_limited.sum(),
                                             info.wbc.contact_limited.sum()]).astype(jnp.int32)
      t_tick = t_plan + jnp.arange(ticks) * dt
      land = info.switched & alive_new
      side = jnp.where(info.stance > 0, 1.0, 0.0)  # the foot that landed is the new stance foot
      steps = jnp.concatenate([jnp.stack([t_tick, land.astype(jnp.float32), side], -1), info.land_pose,
                               info.double_support.astype(jnp.float32)[:, None]], -1)
      x4, extra, _ = ctrl.alip_state(mx_e, d, s)
      rec = dict(
          t=t_plan, com=robot.com(mx_e, d), com_vel=robot.com_vel(mx_e, d), rpy=robot.torso_euler(idx, d),
          stance=s.stance, alip=jnp.concatenate([x4, extra]), feet=d.site_xpos[idx.foot_site],
          target=s.target, cmd=c, alive=alive_new, t_r=ctrl.remaining_time(s))
      if args.video or args.frames:
        rec["qpos"] = d.qpos
      return (d, s, alive_new, tmax, kinds), (rec, steps)

    xs = (cmds, plan_t0)
    init = (d, s, jnp.array(True), jnp.zeros(()), jnp.zeros(3, jnp.int32))
    (d, s, alive, tmax, kinds), (rec, steps) = jax.lax.scan(plan_step, init, xs)
    return dict(rec=rec, steps=steps, qp_fallbacks=s.n_fallback, mpc_fallbacks=s.n_mpc_bad,
                max_abs_tau=tmax, n_steps=s.step_count, qp_kinds=kinds)

  run = jax.jit(jax.vmap(one_env, in_axes=(0, 0, 0, None, 0)))
  return m, idx, mx, ctrl, run, floor_id


def set_leg_torque_limit(m, limit: float):
  """Set every leg motor's range to +-limit N m (what-if studies of the actuator limits)."""
  for i in range(m.nu):
    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
    if any(name.endswith(j) for j in robot.LEG_JOINTS):
      m.actuator_ctrlrange[i] = (-limit, limit)
  return m


def ctrl_overrides(items) -> dict:
  """`--ctrl NAME=VALUE` items -> ControllerConfig overrides (`controller.parse_overrides`), a bad one a one-line
  SystemExit."""
  try:
    return controller.parse_overrides(items)
  except ValueError as e:
    raise SystemExit(str(e)) from None


def parse_args(argv=None):
  """CLI arguments, validated."""
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--envs", type=int, default=1)
  p.add_argument("--seconds", type=float, default=10.0)
  p.add_argument("--vx", type=float, default=0.0)
  p.add_argument("--vy", type=float, default=0.0)
  p.add_argument("--yaw-rate", type=float, default=0.0)
  p.add_argument("--profile", default=None, help=f"named command profile: {', '.join(sorted(PROFILES))}")
  p.add_argument("--push", default=None, help="force_N,duration_s,direction_deg,time_s (0 deg = +x, 90 = +y)")
  p.add_argument("--slope", type=float, default=0.0,
                 help="floor slope in degrees, rising towards --slope-dir (negative: downhill that way)")
  p.add_argument("--slope-dir", type=float, default=0.0,
                 help="direction (degrees from +x towards +y) in which a positive --slope rises: 0 = uphill "
                      "ahead (sagittal), 90 = rising to the left (lateral)")
  p.add_argument("--stand", action="store_true", help="balance in double support (no stepping)")
  p.add_argument("--once-per-step", action="store_true",
                 help="plan once per footstep (the paper's low-frequency mode) instead of at 114 Hz")
  p.add_argument("--leg-torque-limit", type=float, default=None,
                 help="what-if: set every leg motor's range to +-N N m (the model's are the URDF's, knee 163.4)")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="override a ControllerConfig field, e.g. --ctrl plan_midstep=false, or a nested one, e.g. "
                      "--ctrl wbc_cfg.rho_segments=1 (repeatable)")
  p.add_argument("--mjx-iterations", type=int, default=None, help="MJX solver iterations (default: the model's)")
  p.add_argument("--mjx-ls-iterations", type=int, default=None,
                 help="MJX line-search iterations (default: the model's)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--stance", choices=["right", "left", "random"], default="random")
  p.add_argument("--out", default=None)
  p.add_argument("--plot", default=None)
  p.add_argument("--video", default=None)
  p.add_argument("--frames", default=None, metavar="PNG",
                 help="a strip of 8 rendered frames of env 0, evenly spaced over the episode, with their times")
  p.add_argument("--trace-envs", type=int, default=4)
  p.add_argument("--policy", default=None,
                 help="trained residual policy (policy.npz of train.ppo) added to the MPC footsteps")
  args = p.parse_args(argv)
  if args.envs < 1:
    raise SystemExit("--envs must be >= 1")
  if args.seconds <= 0:
    raise SystemExit("--seconds must be > 0")
  if args.leg_torque_limit is not None and args.leg_torque_limit <= 0:
    raise SystemExit("--leg-torque-limit must be > 0")
  args.ctrl_over = ctrl_overrides(args.ctrl)  # parsed here, so a bad name or value is a one-line error
  for flag in ("mjx_iterations", "mjx_ls_iterations"):
    if getattr(args, flag) is not None and getattr(args, flag) < 1:
      raise SystemExit(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(args, flag)}")
  if not -30.0 <= args.slope <= 30.0:
    raise SystemExit(f"--slope must be within [-30, 30] degrees, got {args.slope}")
  if args.trace_envs < 0:
    raise SystemExit(f"--trace-envs must be >= 0, got {args.trace_envs}")
  if args.profile is not None and args.profile not in PROFILES:
    raise SystemExit(f"unknown --profile '{args.profile}'; choose from {', '.join(sorted(PROFILES))}")
  parse_push(args.push)
  for flag in ("out", "plot", "video", "frames"):
    if getattr(args, flag):
      check_writable(f"--{flag}", getattr(args, flag))
  if args.policy:
    check_policy(args.policy, args.once_per_step)
  return args


def check_writable(flag: str, path, folder: bool = False):
  """One-line SystemExit unless `path` (a file, or a folder with folder=True) can be written: it is not of the
  other kind, and its nearest existing parent is a writable folder. Creates nothing."""
  p = pathlib.Path(path).absolute()
  if p.exists() and p.is_dir() != folder:
    raise SystemExit(f"cannot write {flag} {path}: it is a {'file' if folder else 'folder'}")
  parent = p if p.is_dir() else p.parent
  while not parent.exists():
    parent = parent.parent
  if not parent.is_dir():
    raise SystemExit(f"cannot write {flag} {path}: {parent} is not a folder")
  if not os.access(parent, os.W_OK) or not _can_create_in(parent):
    raise SystemExit(f"cannot write {flag} {path}: {parent} is not writable")
  if p.is_file() and not os.access(p, os.W_OK):
    raise SystemExit(f"cannot write {flag} {path}: the file is read-only")


def _can_create_in(folder: pathlib.Path) -> bool:
  """Whether a file can be created in `folder`: a probe file, made and removed at once (os.access says yes to
  root on folders that refuse every file, e.g. /proc, or on a read-only mount)."""
  import tempfile

  try:
    with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-probe-"):
      pass
  except OSError:
    return False
  return True


def check_policy(path, once_per_step: bool):
  """One-line SystemExit unless `path` is a policy file of a known task whose mode and observation layout this
  rollout gives (the env-built check of `policy.rollout_residual` repeats it, later)."""
  if pathlib.Path(path).is_dir():
    hint = f"; pass {pathlib.Path(path) / 'policy.npz'}" if (pathlib.Path(path) / "policy.npz").exists() else ""
    raise SystemExit(f"--policy {path} is a folder, not a policy file{hint}")
  try:
    p = policy_mod.load_policy(path)
  except (FileNotFoundError, ValueError) as e:
    raise SystemExit(f"--policy: {e}") from None
  if p.task not in tasks.TASKS:
    raise SystemExit(f"--policy {path} was trained on task '{p.task}', unknown here; known: {', '.join(tasks.TASKS)}")
  mode = "low" if once_per_step else "high"
  if p.mode != mode:
    hint = "pass --once-per-step" if p.mode == "low" else "drop --once-per-step"
    raise SystemExit(f"--policy {path} was trained in mode '{p.mode}', the rollout runs mode '{mode}': {hint}")
  try:
    p.check_env(env_mod.HIGH_OBS if mode == "high" else env_mod.LOW_OBS, mode=mode)
  except ValueError as e:
    raise SystemExit(f"--policy {path}: {e}") from None


def rollout(args, cmds=None, slopes=None):
  """Run the batched rollout; returns (result dict, raw output, MjModel).

  `cmds`: (n_plan, 3) or (envs, n_plan, 3) commands (default: from args); `slopes`: (envs, 2) floor
  (degrees, direction degrees) per env (default: --slope, --slope-dir for every env).
  """
  t0 = time.time()
  m, idx, mx, ctrl, run, floor_id = build(args)
  dt_plan = ctrl.cfg.plan_every * ctrl.dt
  n_plan = int(np.ceil(args.seconds / dt_plan))
  if cmds is None:
    cmds = command_schedule(args, n_plan, dt_plan)
  cmds = np.asarray(cmds, np.float32)
  if cmds.shape[-2:] != (n_plan, 3):
    raise ValueError(f"commands must be (n_plan={n_plan}, 3) or (envs, n_plan, 3), got {cmds.shape}")
  cmds = jnp.asarray(np.broadcast_to(cmds, (args.envs, n_plan, 3)))
  if slopes is None:
    slopes = np.tile([[args.slope, args.slope_dir]], (args.envs, 1))
  slopes = np.asarray(slopes, np.float64)
  if slopes.shape != (args.envs, 2):
    raise ValueError(f"slopes must be (envs={args.envs}, 2) as (degrees, direction degrees), got {slopes.shape}")
  plan_t0 = jnp.arange(n_plan, dtype=jnp.float32) * dt_plan
  q0 = robot.nominal_qpos(m)
  rng = np.random.default_rng(args.seed)
  stance = {"right": np.ones(args.envs), "left": -np.ones(args.envs)}.get(
      args.stance, rng.choice([-1.0, 1.0], size=args.envs))
  # Initial state per distinct floor: the crouch with both soles flat on the plane.
  quats = np.stack([floor_quat(a, b) for a, b in slopes]).astype(np.float32)
  ks = np.array([floor_slope(a, b) for a, b in slopes], np.float32)
  d_of = {}
  for a, b in {tuple(r) for r in slopes}:
    mx_e = mx.replace(geom_quat=mx.geom_quat.at[floor_id].set(jnp.asarray(floor_quat(a, b), jnp.float32)))
    d_of[(a, b)] = robot.make_data(m, mx_e, robot.qpos_on_plane(m, q0, floor_slope(a, b)))
  d_list = [d_of[tuple(r)] for r in slopes]
  ds = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *d_list)
  ss = jax.vmap(lambda d, st, k: ctrl.init(mx, d, st, k))(ds, jnp.asarray(stance, jnp.float32), jnp.asarray(ks))
  print(f"compiling rollout for {args.envs} env(s), {args.seconds:.1f} s ({n_plan} plan steps) ...", flush=True)
  fq = jnp.asarray(quats)
  lowered = run.lower(ds, ss, cmds, plan_t0, fq)
  compiled = lowered.compile()
  t1 = time.time()
  print(f"compiled in {t1 - t0:.1f} s; simulating ...", flush=True)
  out = compiled(ds, ss, cmds, plan_t0, fq)
  jax.block_until_ready(out)
  wall = time.time() - t1
  res = summarize(out, args, dt_plan)
  res["wall_s"] = round(wall, 3)
  res["args"] = vars(args)
  print(f"simulated {args.envs} x {args.seconds:.1f} s in {wall:.1f} s")
  if args.envs <= 8:
    print(f"fell {sum(res['fell'])}/{args.envs}; mean vx {res['mean_vx']} vy {res['mean_vy']} "
          f"yaw-rate {res['mean_yaw_rate']}; steps {res['steps']}; qp fallbacks {res['qp_fallbacks']}; "
          f"max |tau| {res['max_abs_tau']}")
  else:
    mean = lambda k: float(np.nanmean(res[k]))  # noqa: E731
    print(f"fell {sum(res['fell'])}/{args.envs}; mean over envs: vx {mean('mean_vx'):.4f} vy {mean('mean_vy'):.4f} "
          f"yaw-rate {mean('mean_yaw_rate'):.4f} steps {mean('steps'):.1f}; qp fallbacks {sum(res['qp_fallbacks'])} "
          f"in all; max |tau| {max(res['max_abs_tau']):.1f}")
  return res, out, m


def main(argv=None):
  args = parse_args(argv)
  res, out, m = rollout(args)
  dt_plan = 5 * float(m.opt.timestep)
  if args.out:
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
      json.dump(res, f)
    print(f"wrote {args.out}")
  if args.plot:
    plot(res, args.plot)
    print(f"wrote {args.plot}")
  if args.video or args.frames:
    qpos = np.asarray(out["rec"]["qpos"][0])
    if args.video:
      render.render_video(m, qpos, args.video, dt_plan=dt_plan)
      print(f"wrote {args.video}")
    if args.frames:
      title = f"{'policy ' + pathlib.Path(args.policy).name if args.policy else 'MPC alone'}, vx {args.vx:g} m/s"
      fell = f", fell at {res['time_alive_s'][0]:.1f} s" if res["fell"][0] else ", no fall"
      render.render_frames(m, qpos, args.frames, dt_plan, title + fell)
      print(f"wrote {args.frames}")
  return res


if __name__ == "__main__":
  sys.exit(0 if main() is not None else 1)
