"""MPC-only baseline acceptance suite: fixed commands and ramps, one batched MJX rollout each.

  python -m eval.baseline --out out/baseline        # both suites, table + JSON + plots
  python -m eval.baseline --suite fixed --seconds 20

The `fixed` suite runs every case for --seconds (default 20) and judges it by the case's own
window (in-place and forward: the whole run; the others: the first 10 s). The `ramps` suite raises
one command every 2 s (see eval.rollout.PROFILES) and reports the command in force when the robot
fell: where the baseline starts to fail. The `pushes` suite applies the paper's long, medium and
short pushes forward and sideways while stepping in place. The `slopes` suite walks at 0.2 m/s for
10 s on floors tilted up and down, sagittally and laterally, and reports the steepest walked.
"""

import argparse
import json
import pathlib

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import numpy as np

from eval import rollout, rollout_summary

# name: (vx, vy, yaw_rate, seconds judged)
FIXED = {
    "in place": (0.0, 0.0, 0.0, 20.0),
    "forward 0.3": (0.3, 0.0, 0.0, 20.0),
    "backward 0.3": (-0.3, 0.0, 0.0, 10.0),
    "left 0.2": (0.0, 0.2, 0.0, 10.0),
    "right 0.2": (0.0, -0.2, 0.0, 10.0),
    "turn 0.5 rad/s": (0.0, 0.0, 0.5, 10.0),
}
RAMPS = ("forward-ramp", "lateral-ramp", "turn-ramp")
# The paper's push types on the torso while stepping in place: (force N, duration s); each is applied
# forward (0 deg) and to the left (90 deg) at t = 3 s, then the run goes on to 7 s.
PUSHES = {"long": (35.0, 1.0), "medium": (100.0, 0.1), "short": (350.0, 0.0175)}
# Slopes walked at 0.2 m/s for 10 s: floor angles (degrees) in each of four ways (signed angle, rising
# direction): uphill/downhill ahead (sagittal) and rising/falling to the left (lateral: the robot
# walks along the contour). The paper's steepest is 11.5 degrees.
SLOPE_ANGLES = (5.0, 10.0, 11.5, 15.0, 17.5, 20.0, 25.0)
SLOPE_WAYS = {"uphill": (1.0, 0.0), "downhill": (-1.0, 0.0), "lateral, rising left": (1.0, 90.0),
              "lateral, rising right": (-1.0, 90.0)}


def run_fixed(seconds: float, out: pathlib.Path | None, ctrl=()):
  """All fixed-command cases in one rollout; returns rows for the table."""
  args = rollout.parse_args(list(ctrl) + ["--envs", str(len(FIXED)), "--seconds", str(seconds), "--stance", "right",
                             "--trace-envs", str(len(FIXED))])
  dt_plan = 5 * 0.00175
  n = int(np.ceil(seconds / dt_plan))
  cmds = np.stack([np.broadcast_to(np.array(c[:3], np.float32), (n, 3)) for c in FIXED.values()])
  res, _, _ = rollout.rollout(args, cmds)
  rows = []
  for i, (name, (vx, vy, wz, judged)) in enumerate(FIXED.items()):
    alive_for = res["time_alive_s"][i]
    ok = alive_for >= min(judged, seconds) - 1e-3
    rows.append(dict(case=name, cmd=(vx, vy, wz), seconds=min(judged, seconds), survived=bool(ok),
                     time_alive_s=alive_for, mean_vx=res["mean_vx"][i], mean_vy=res["mean_vy"][i],
                     mean_yaw_rate=res["mean_yaw_rate"][i], steps=res["steps"][i],
                     qp_fallbacks=res["qp_fallbacks"][i], max_abs_tau=res["max_abs_tau"][i]))
  if out:
    (out / "fixed.json").write_text(json.dumps(res))
    rollout_summary.plot(res, str(out / "fixed.png"))
  return rows


PROFILE_AXIS = {"forward-ramp": 0, "lateral-ramp": 1, "turn-ramp": 2}


def level_means(axis: int, t, rpy, vel, cmd, t_alive, settle: float = 0.5):
  """{command level: mean measured value} over each level's span after `settle` s, while alive.

  axis 0/1: forward/lateral CoM speed in the heading frame; 2: yaw rate (heading change / time).
  """
  yaw = np.unwrap(rpy[:, 2])
  v_head = rollout_summary.heading_velocity(vel, yaw)
  out = {}
  levels = cmd[:, axis]
  starts = np.r_[0, np.nonzero(np.diff(levels))[0] + 1]
  ends = np.r_[starts[1:], len(levels)]
  for a, b in zip(starts, ends):
    w = (t >= t[a] + settle) & (t < t[b - 1]) & (t < t_alive)
    if w.sum() < 3:
      continue
    val = rollout_summary.mean_rate(t[w], yaw[w]) if axis == 2 else v_head[w, axis].mean()
    out[f"{levels[a]:g}"] = round(float(val), 3)
  return out


def run_ramps(seconds: float, out: pathlib.Path | None, ctrl=()):
  """Command ramps; returns where each one fell (or that it did not)."""
  args = rollout.parse_args(list(ctrl) + ["--envs", str(len(RAMPS)), "--seconds", str(seconds), "--stance", "right",
                             "--trace-envs", str(len(RAMPS))])
  dt_plan = 5 * 0.00175
  n = int(np.ceil(seconds / dt_plan))
  cmds = np.stack([rollout.command_schedule(rollout.parse_args(["--profile", p]), n, dt_plan) for p in RAMPS])
  res, _, _ = rollout.rollout(args, cmds)
  t = np.array(res["traces"]["t"])
  rpy = np.array(res["traces"]["rpy"])
  vel = np.array(res["traces"]["com_vel"])
  rows = []
  for i, name in enumerate(RAMPS):
    fell = res["fell"][i]
    k = min(int(np.searchsorted(t, res["time_alive_s"][i])), n - 1)
    last_ok = cmds[i, max(k - int(2.0 / dt_plan), 0)]  # the command of the previous 2 s segment
    reached = level_means(PROFILE_AXIS[name], t, rpy[i], vel[i], cmds[i], res["time_alive_s"][i])
    rows.append(dict(case=name, fell=bool(fell), time_alive_s=res["time_alive_s"][i],
                     cmd_at_fall=[round(float(v), 3) for v in cmds[i, k]] if fell else None,
                     last_survived_cmd=[round(float(v), 3) for v in (last_ok if fell else cmds[i, -1])],
                     reached=reached))
  if out:
    (out / "ramps.json").write_text(json.dumps(res))
    rollout_summary.plot(res, str(out / "ramps.png"))
  return rows


def run_pushes(seconds: float = 7.0, t_push: float = 3.0, ctrl=()):
  """Each push type in both directions, one rollout each (the push is compiled in)."""
  rows = []
  for name, (force, dur) in PUSHES.items():
    for direction in (0.0, 90.0):
      args = rollout.parse_args(list(ctrl) + ["--envs", "1", "--seconds", str(seconds), "--stance", "right",
                                 "--push", f"{force},{dur},{direction},{t_push}"])
      res, _, _ = rollout.rollout(args)
      rows.append(dict(case=f"{name} {force:g} N x {dur:g} s", direction_deg=direction, impulse_Ns=force * dur,
                       survived=not res["fell"][0], time_alive_s=res["time_alive_s"][0],
                       qp_fallbacks=res["qp_fallbacks"][0],
                       # WBC solve kinds (rollout reports them where the controller counts them): unconverged
                       # solves apply their own clipped torque; fallbacks (non-finite) replay the previous one.
                       **{k: res[k][0] for k in ("qp_unconverged", "qp_torque_limited", "qp_contact_limited")
                          if k in res}))
  return rows


def run_slopes(seconds: float = 10.0, vx: float = 0.2, out: pathlib.Path | None = None, ctrl=()):
  """Every (way, angle) of SLOPE_WAYS x SLOPE_ANGLES in one batched rollout; per way, the steepest
  angle walked (no fall for `seconds`, mean speed within +-50 % of the command) with every gentler one
  walked too."""
  cases = [(way, a) for way in SLOPE_WAYS for a in SLOPE_ANGLES]
  args = rollout.parse_args(list(ctrl) + ["--envs", str(len(cases)), "--seconds", str(seconds), "--stance", "right",
                             "--vx", str(vx), "--trace-envs", "0"])
  slopes = [(SLOPE_WAYS[w][0] * a, SLOPE_WAYS[w][1]) for w, a in cases]
  res, _, _ = rollout.rollout(args, slopes=slopes)
  rows = []
  for way in SLOPE_WAYS:
    per = []
    for i, (w, a) in enumerate(cases):
      if w == way:
        per.append(dict(deg=a, survived=not res["fell"][i], time_alive_s=res["time_alive_s"][i],
                        mean_vx=res["mean_vx"][i], mean_vy=res["mean_vy"][i], qp_fallbacks=res["qp_fallbacks"][i],
                        max_abs_tau=res["max_abs_tau"][i]))
    rows.append(dict(case=way, cmd_vx=vx, seconds=seconds, steepest_deg=steepest_walked(per, vx), per_angle=per))
  if out:
    (out / "slopes.json").write_text(json.dumps(dict(rows=rows, result=res)))
  return rows


def steepest_walked(per: list[dict], vx: float) -> float:
  """Marks every angle's entry `walked` (no fall, and the mean speed within half the command of it: not
  running away downhill) and returns the steepest angle up to which every angle, from the flattest,
  was walked (0 if the first was not). Entries are ordered from the flattest."""
  steepest, ok = 0.0, True
  for r in per:
    r["walked"] = bool(r["survived"] and 0.5 * vx <= r["mean_vx"] <= 1.5 * vx)
    ok = ok and r["walked"]
    if ok:
      steepest = r["deg"]
  return steepest


def table(fixed, ramps, pushes=(), slopes=()) -> str:
  """Markdown tables of both suites."""
  lines = []
  if fixed:
    lines += ["| case | cmd (vx, vy, yaw rate) | judged s | survived | mean vx | mean vy | mean yaw rate | steps |"
              " QP fallbacks | max abs tau |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in fixed:
      lines.append(f"| {r['case']} | {r['cmd']} | {r['seconds']:.0f} | {'yes' if r['survived'] else 'NO'} | "
                   f"{r['mean_vx']:.3f} | {r['mean_vy']:.3f} | {r['mean_yaw_rate']:.3f} | {r['steps']} | "
                   f"{r['qp_fallbacks']} | {r['max_abs_tau']:.1f} |")
  if ramps:
    lines += ["", "| ramp (+1 level every 2 s) | fell | at t [s] | command at the fall | last level survived |"
              " reached per level (command: measured, after 0.5 s) |", "|---|---|---|---|---|---|"]
    for r in ramps:
      reached = ", ".join(f"{k}: {v}" for k, v in r["reached"].items())
      lines.append(f"| {r['case']} | {'yes' if r['fell'] else 'no'} | {r['time_alive_s']:.2f} | "
                   f"{r['cmd_at_fall']} | {r['last_survived_cmd']} | {reached} |")
  if pushes:
    lines += ["", "| push while stepping in place (at t = 3 s) | direction | impulse N s | survived | alive s "
              "| QP fallbacks | unconverged | torque-limited | contact-limited |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in pushes:
      lines.append(f"| {r['case']} | {'forward' if r['direction_deg'] == 0 else 'left'} | {r['impulse_Ns']:.2f} | "
                   f"{'yes' if r['survived'] else 'NO'} | {r['time_alive_s']:.2f} | {r['qp_fallbacks']} | "
                   + " | ".join(str(r.get(k, "–")) for k in ("qp_unconverged", "qp_torque_limited",
                                                           "qp_contact_limited"))
                   + " |")
  if slopes:
    angles = [p["deg"] for p in slopes[0]["per_angle"]]
    heads = " | ".join(f"{a:g} deg" for a in angles)
    lines += ["", f"| slope, vx 0.2 m/s, 10 s (cell: mean vx) | steepest walked (deg) | {heads} |",
              "|---|---|" + "---|" * len(angles)]
    for r in slopes:
      cells = " | ".join(f"{p['mean_vx']:.2f} m/s" + ("" if p["walked"] else " (off the command)") if p["survived"]
                         else f"fell {p['time_alive_s']:.1f} s"
                         for p in r["per_angle"])
      lines.append(f"| {r['case']} | {r['steepest_deg']:g} | {cells} |")
  return "\n".join(lines)


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--suite", choices=["fixed", "ramps", "pushes", "slopes", "all"], default="all")
  p.add_argument("--seconds", type=float, default=20.0, help="length of the fixed-command run")
  p.add_argument("--ramp-seconds", type=float, default=10.0)
  p.add_argument("--out", default=None, help="folder for JSON, plots and table.md")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="ControllerConfig override for every case, e.g. --ctrl plan_midstep=false or "
                      "--ctrl wbc_cfg.rho_segments=1 (repeatable)")
  p.add_argument("--mjx-iterations", type=int, default=None, help="MJX solver iterations for every case")
  p.add_argument("--mjx-ls-iterations", type=int, default=None, help="MJX line-search iterations for every case")
  args = p.parse_args(argv)
  for flag in ("seconds", "ramp_seconds"):
    if not getattr(args, flag) > 0:
      raise SystemExit(f"--{flag.replace('_', '-')} must be > 0, got {getattr(args, flag):g}")
  # Flags every case's rollout gets; parsed once here, so a bad one is a one-line error before anything compiles.
  ctrl = [a for c in args.ctrl for a in ("--ctrl", c)]
  for flag in ("mjx_iterations", "mjx_ls_iterations"):
    if getattr(args, flag) is not None:
      ctrl += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
  rollout.parse_args(ctrl)
  out = pathlib.Path(args.out) if args.out else None
  if out:
    rollout.check_writable("--out", out, folder=True)
    out.mkdir(parents=True, exist_ok=True)
  fixed = run_fixed(args.seconds, out, ctrl) if args.suite in ("fixed", "all") else []
  ramps = run_ramps(args.ramp_seconds, out, ctrl) if args.suite in ("ramps", "all") else []
  pushes = run_pushes(ctrl=ctrl) if args.suite in ("pushes", "all") else []
  slopes = run_slopes(out=out, ctrl=ctrl) if args.suite in ("slopes", "all") else []
  md = table(fixed, ramps, pushes, slopes)
  print(md)
  if out:
    (out / "table.md").write_text(md + "\n")
    (out / "summary.json").write_text(json.dumps(dict(fixed=fixed, ramps=ramps, pushes=pushes, slopes=slopes),
                                                 indent=1))
  return fixed, ramps


if __name__ == "__main__":
  main()
