"""How long the MJX robot's steps really last, against the ALIP model's T_s (python -m tools.step_timing --help)."""

import json
import pathlib

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import numpy as np

import tools
from eval import compare, rollout
from mjx_draco import alip, controller, robot
from mjx_draco.config import glue_negative_lists

DESCRIPTION = """\
Walks the MPC alone (zero residual) at each of --commands (forward speeds), one env per speed, from the nominal crouch
(right foot in stance), and measures per speed over the steps after the first --skip: the step period (touchdown to
touchdown) against the ALIP model's T_s plus the double support; the error of the MPC's own prediction of the
end-of-step momentum, L_y / (m z_H) measured at the last plan step before the touchdown (carried to the step's
nominal end by the ALIP flow if it came earlier) minus the ALIP flow's prediction from the state --t-r seconds before
the nominal end (positive: the robot ends the step faster than the MPC expects); and the effective lag, the extra
time the ALIP flow from that state needs to reach the measured momentum (the t_extra that would make the prediction
exact). Writes timing.json, timing.md and timing.png in --out. `--ctrl` overrides the controller as in
eval.rollout (e.g. t_extra=0.03 to see the prediction with a longer model step)."""


def parse_args(argv=None):
  p = tools.parser("step_timing", DESCRIPTION, "python -m tools.step_timing --commands -0.5,0.3,0.5 --out out/timing")
  p.add_argument("--commands", default="-0.5,-0.3,0,0.3,0.5",
                 help="comma-separated forward commands [m/s] (default -0.5,-0.3,0,0.3,0.5)")
  p.add_argument("--seconds", type=tools.positive_float, default=8.0, help="episode length [s] (default 8)")
  p.add_argument("--skip", type=int, default=4, help="first steps left out (the start from standing; default 4)")
  p.add_argument("--t-r", type=float, default=0.2, dest="t_r",
                 help="predict from this long before the nominal end of the step [s] (default 0.2)")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="controller override, as eval.rollout's (repeatable)")
  p.add_argument("--out", default="out/timing", help="output folder (default out/timing)")
  args = p.parse_args(glue_negative_lists(argv, ("--commands",)))
  try:
    args.speeds = compare.parse_commands(args.commands)
    controller.parse_overrides(args.ctrl)
  except ValueError as e:
    p.error(str(e))
  if args.skip < 0:
    p.error(f"--skip must be >= 0, got {args.skip}")
  if not 0.0 < args.t_r < alip.AlipParams().t_s:
    p.error(f"--t-r must be in (0, T_s = {alip.AlipParams().t_s}) s, got {args.t_r}")
  args.out = tools.check_out(p, "--out", args.out, folder=True)
  return args


def _lag(p: alip.AlipParams, x: np.ndarray, t_r: float, ly_end: float) -> float:
  """The time tau in [-0.1, 0.15] s nearest 0 for which the ALIP flow of x over t_r + tau ends at L_y = ly_end
  (L_y dips while the CoM is behind the foot, so two can exist; nan: none)."""
  grid = np.linspace(-0.1, 0.15, 51)  # a 5 ms grid, then linear interpolation in each bracket
  f = np.array([np.asarray(alip.flow(p, x, t_r + tau))[3] for tau in grid]) - ly_end
  k = np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))
  if len(k) == 0:
    return float("nan")
  roots = grid[k] + (grid[k + 1] - grid[k]) * f[k] / (f[k] - f[k + 1])
  return float(roots[np.argmin(np.abs(roots))])


def measure(args) -> dict:
  n = len(args.speeds)
  ctrl_flags = sum((["--ctrl", c] for c in args.ctrl), [])
  rargs = rollout.parse_args(["--envs", str(n), "--seconds", str(args.seconds), "--stance", "right",
                              "--trace-envs", str(n)] + ctrl_flags)
  cfg = controller.config_with(rargs.ctrl_over)
  p = cfg.mpc_cfg.alip
  dt = float(robot.load_model().opt.timestep)  # the control tick
  n_plan = int(np.ceil(args.seconds / (cfg.plan_every * dt)))
  cmds = np.zeros((n, n_plan, 3), np.float32)
  cmds[:, :, 0] = np.asarray(args.speeds, np.float32)[:, None]
  res, _, _ = rollout.rollout(rargs, cmds)
  tr = res["traces"]
  A = np.asarray(tr["alip"])
  stance, t_r, alive = np.asarray(tr["stance"]), np.asarray(tr["t_r"]), np.asarray(tr["alive"])
  rows = []
  for e, v in enumerate(args.speeds):
    lands = np.array([s[0] for s in res["footsteps"][e]])
    period = np.diff(lands)[args.skip:]
    sw = np.flatnonzero(np.diff(stance[e]) != 0) + 1
    errs, lags, ends = [], [], []
    for i, (a, b) in enumerate(zip(sw[:-1], sw[1:])):
      if i < args.skip or not alive[e, b]:
        continue
      x_end = np.asarray(alip.flow(p, A[e, b - 1, :4], t_r[e, b - 1]))  # the measured pre-impact state
      j = a + int(np.argmin(np.abs(t_r[e, a:b] - args.t_r)))  # the plan step nearest --t-r before the end
      if abs(t_r[e, j] - args.t_r) > 0.005:
        continue
      pred = np.asarray(alip.flow(p, A[e, j, :4], t_r[e, j]))
      errs.append((x_end[3] - pred[3]) / p.mzh)
      lags.append(_lag(p, A[e, j, :4], t_r[e, j], x_end[3]))
      ends.append(x_end[3] / p.mzh)
    rows.append(dict(
        speed=v, fell=bool(res["fell"][e]), steps=len(period),
        period_mean=float(np.mean(period)) if len(period) else None,
        period_min=float(np.min(period)) if len(period) else None,
        period_max=float(np.max(period)) if len(period) else None,
        overrun_ms=(float(np.mean(period)) - p.t_s - cfg.ds_ticks * dt) * 1e3 if len(period) else None,
        end_speed=float(np.mean(ends)) if ends else None,
        pred_err=float(np.mean(errs)) if errs else None, pred_err_sd=float(np.std(errs)) if errs else None,
        lag_ms=float(np.nanmean(lags)) * 1e3 if lags and np.isfinite(lags).any() else None,
        lag_sd_ms=float(np.nanstd(lags)) * 1e3 if lags and np.isfinite(lags).any() else None))
  return dict(t_s=p.t_s, ds_s=cfg.ds_ticks * dt, t_r=args.t_r, skip=args.skip, ctrl=args.ctrl, rows=rows)


def _fmt(x, f):
  return "–" if x is None else format(x, f)


def write(out: pathlib.Path, result: dict):
  out.mkdir(parents=True, exist_ok=True)
  (out / "timing.json").write_text(json.dumps(result, indent=1))
  lines = [f"MPC alone, T_s {result['t_s']} s + double support {result['ds_s'] * 1e3:.2f} ms; steps after the first "
           f"{result['skip']}; prediction from {result['t_r']} s before the nominal end"
           + (f"; --ctrl {' '.join(result['ctrl'])}" if result["ctrl"] else ""), "",
           "| command [m/s] | fell | steps | period [s] (min, max) | overrun [ms] | end-of-step L_y/(m z_H) [m/s] "
           "| prediction error [m/s] (sd) | effective lag [ms] (sd) |", "|---|---|---|---|---|---|---|---|"]
  for r in result["rows"]:
    lines.append(f"| {r['speed']:+.2f} | {'yes' if r['fell'] else 'no'} | {r['steps']} | "
                 f"{_fmt(r['period_mean'], '.4f')} ({_fmt(r['period_min'], '.3f')}, {_fmt(r['period_max'], '.3f')}) | "
                 f"{_fmt(r['overrun_ms'], '+.1f')} | {_fmt(r['end_speed'], '+.3f')} | "
                 f"{_fmt(r['pred_err'], '+.4f')} ({_fmt(r['pred_err_sd'], '.4f')}) | "
                 f"{_fmt(r['lag_ms'], '+.1f')} ({_fmt(r['lag_sd_ms'], '.1f')}) |")
  (out / "timing.md").write_text("\n".join(lines) + "\n")
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  rows = [r for r in result["rows"] if r["overrun_ms"] is not None and not r["fell"]]  # a fall's steps say little
  v = [r["speed"] for r in rows]
  fig, ax = plt.subplots(figsize=(6, 3.5))
  ax.plot(v, [r["overrun_ms"] for r in rows], "o-", label="step period - T_s - double support")
  ax.plot(v, [np.nan if r["lag_ms"] is None else r["lag_ms"] for r in rows], "s-",
          label="effective lag of the ALIP prediction")
  ax.axhline(0, color="k", lw=0.5)
  ax.set_xlabel("forward command [m/s]")
  ax.set_ylabel("ms")
  ax.legend(fontsize=8)
  ax.set_title("MPC alone: the steps last longer than the ALIP model's (speeds it walked)", fontsize=9)
  fig.tight_layout()
  fig.savefig(out / "timing.png", dpi=120)
  plt.close(fig)
  return "\n".join(lines)


def main(argv=None):
  args = parse_args(argv)
  result = measure(args)
  print(write(pathlib.Path(args.out), result))
  print(f"wrote {args.out}/timing.json, timing.md and timing.png")


if __name__ == "__main__":
  main()
