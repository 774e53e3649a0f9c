"""Lateral walking (the paper's Section V): the largest lateral speed tracked, each way, MPC alone against MPC+RL.

  python -m eval.lateral --policy runs/lat --split report --out out/lateral
  python -m eval.lateral --mpc-only --episodes 2 --seconds 3 --commands 0.3,-0.3 --out out/lateral_cpu   # CPU

Every run holds each lateral command of --commands (v_y [m/s], positive to the left) after the task's onset, on the
same held-out episodes (eval.protocols). The lateral command is the end-of-step speed -L_x^offset / (m z_H), so the
measured speed is -L_x / (m z_H) averaged over each pair of leg switches (L_x swings by +-L_x^main about the offset),
from 1 s after the onset until a fall (eval.compare's tracking). Per command and run: survival (no fall in the
episode), the tracking bias (mean of measured - command over the episodes) and RMS (over every footstep pair of every
episode). A command is tracked when survival >= 95 % and |bias| and RMS are both <= --tol (0.1 m/s); the frontier,
each way, is the largest |v_y| up to which every command of the grid that way is tracked (the paper: MPC+RL 0.83 m/s,
its baseline 0.6; this MPC alone saturates near 0.39, docs/BASELINE.md). Its CI resamples the episodes of each
command; over seeds, the t interval of the seeds' frontiers. Writes lateral.json, lateral.md, lateral.png.
"""

import argparse
import sys

import numpy as np

from eval import episode_stats, heldout, protocols

TOL = 0.1  # m/s
GRID = ",".join(f"{s * v / 10:g}" for s in (1, -1) for v in range(1, 11))
PAPER = dict(baseline=0.6, rl=0.83)  # m/s, the paper's lateral frontier


def _err(msg):
  raise SystemExit(f"eval.lateral: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  protocols.add_args(p, episodes=16, seconds=9.8)
  p.add_argument("--commands", default=GRID, help="lateral commands [m/s] (default +-0.1 ... +-1.0)")
  p.add_argument("--tol", type=float, default=TOL, help=f"|bias| and RMS bound of a tracked command (default {TOL})")
  args = protocols.parse(p, argv, _err)
  args.values = protocols.numbers(args.commands, "--commands", _err)
  if not args.tol > 0:
    _err("--tol must be > 0")
  return args


def tracked(survival, bias, rms, tol: float = TOL) -> bool:
  """One command: survival >= 95 % and |bias|, RMS both within tol (a None bias or RMS: not tracked)."""
  return (survival >= episode_stats.SURVIVAL_OK and bias is not None and rms is not None and abs(bias) <= tol
          and rms <= tol)


def lateral_frontier(values, survival, bias, rms, tol: float = TOL) -> dict:
  """{"left": largest v_y > 0, "right": largest |v_y|, v_y < 0} up to which every grid command that way is tracked
  (None: not even the smallest)."""
  ok = [1.0 if tracked(s, b, r, tol) else 0.0 for s, b, r in zip(survival, bias, rms)]
  f = episode_stats.frontier(list(values), ok)
  return dict(left=f["forward"], right=f["backward"])


def per_command(ep: np.ndarray) -> tuple:
  """Episodes (n, 3) of (survived, bias, rms) -> (survival, mean bias, pooled RMS) (None without a finite one)."""
  surv, bias, rms = ep[:, 0], ep[:, 1], ep[:, 2]
  b, r = bias[np.isfinite(bias)], rms[np.isfinite(rms)]
  return (float(surv.mean()), float(b.mean()) if len(b) else None,
          float(np.sqrt(np.mean(r ** 2))) if len(r) else None)


def summarize(values, eps: dict, tol: float, n_boot: int, rng) -> dict:
  """eps: run -> (n_commands, episodes, 3) per-episode (survived, bias, rms)."""
  out = {}
  for name, e in eps.items():
    rows = []
    for c, v in enumerate(values):
      s, b, r = per_command(e[c])
      rows.append(dict(command=v, survival=s, survival_ci=protocols.mean_ci(e[c, :, 0], n_boot, rng)["ci"],
                       bias=b, bias_ci=protocols.mean_ci(e[c, :, 1], n_boot, rng)["ci"], rms=r,
                       tracked=tracked(s, b, r, tol)))
    stat = lambda groups, side: lateral_frontier(  # noqa: E731
        values, *zip(*[per_command(g) for g in groups]), tol)[side]
    fr = lateral_frontier(values, [r["survival"] for r in rows], [r["bias"] for r in rows],
                          [r["rms"] for r in rows], tol)
    out[name] = dict(rows=rows, frontier=fr, frontier_ci={
        side: protocols.boot_frontier(list(e), lambda g, s=side: stat(g, s), n_boot, rng) for side in fr})
  return out


def run(args) -> dict:
  runs = protocols.Runs(args, "lateral", _err)
  env, values, n = runs.env, args.values, args.episodes
  cmds = np.zeros((len(values) * n, 3), np.float32)
  cmds[:, 1] = np.repeat(values, n)
  runner = heldout.make_runner(env, env.episode_length, False, runs.act)
  res = runs.run(runner, protocols.keys_for(args, len(cmds)), cmds, what="eval.lateral")
  mzh = float(env.ap.mzh)
  eps = {}
  for name, (rec, draws) in res.items():
    _, surv, bias = episode_stats.episode_metrics(rec, draws, cmds, 1, mzh, signed=True)
    rms = episode_stats.tracking_rms(rec, draws, cmds, 1, mzh)
    eps[name] = np.stack([surv.astype(float), bias, rms], -1).reshape(len(values), n, 3)
  rng = np.random.default_rng(heldout.episode_seed(args))
  out = summarize(values, eps, args.tol, args.bootstrap, rng)
  seeds = {side: protocols.across_seeds([out[k]["frontier"][side] for k in runs.names]) for side in ("left", "right")}
  return dict(protocols.meta(args, runs, "lateral"), commands=values, tol=args.tol, paper=PAPER, runs=out,
              seeds=seeds)


def markdown(res: dict) -> str:
  f = lambda x: "–" if x is None else f"{x:+.3f}"  # noqa: E731
  names = [protocols.ZERO] + res["names"]
  lines = [f"Lateral commands, {res['episodes']} episodes of {res['seconds']:g} s each ({res['mode']} frequency, "
           f"{res['split']} split, seed {res['seed']}). Cell: survival, bias, RMS of the end-of-step lateral speed "
           f"[m/s]; tracked (✓): survival ≥ {episode_stats.SURVIVAL_OK:.0%}, |bias| and RMS ≤ {res['tol']:g}.", "",
           "| v_y | " + " | ".join(protocols.label(n) for n in names) + " |", "|---" * (1 + len(names)) + "|"]
  for c, v in enumerate(res["commands"]):
    cells = []
    for n in names:
      r = res["runs"][n]["rows"][c]
      cells.append(f"{r['survival']:.2f}, {f(r['bias'])}, {f(r['rms'])}{' ✓' if r['tracked'] else ''}")
    lines.append(f"| {v:+.2f} | " + " | ".join(cells) + " |")
  lines += ["", f"Frontier (largest |v_y| tracked, every smaller command too; paper: baseline {PAPER['baseline']}, "
            f"MPC+RL {PAPER['rl']} m/s) [95 % CI, episodes resampled]:"]
  for n in names:
    r = res["runs"][n]
    lines.append(f"- {protocols.label(n)}: " + ", ".join(
        f"{side} {'–' if r['frontier'][side] is None else r['frontier'][side]:} "
        f"[{r['frontier_ci'][side][0]:g}, {r['frontier_ci'][side][1]:g}]" for side in ("left", "right")))
  if len(res["names"]) > 1:
    lines.append("- seeds: " + ", ".join(f"{s} {protocols.fmt(res['seeds'][s])}" for s in ("left", "right")))
  return "\n".join(lines) + "\n"


def plot(res: dict, plt):
  """The figure of `res` (protocols.write lays it out and saves it)."""
  x = np.array(res["commands"])
  o = np.argsort(x)
  fig, ax = plt.subplots(1, 3, figsize=(14, 4))
  for i, (name, r) in enumerate(res["runs"].items()):
    style = dict(color="k", lw=2) if name == protocols.ZERO else dict(color=f"C{i}")
    for a, k in zip(ax, ("survival", "bias", "rms")):
      y = np.array([np.nan if row[k] is None else row[k] for row in r["rows"]])
      a.plot(x[o], y[o], "o-", ms=3, label=protocols.label(name), **style)
  ax[0].axhline(episode_stats.SURVIVAL_OK, color="grey", ls=":")
  for a, signs in zip(ax[1:], ((-1, 1), (1,))):  # the tracked band: |bias| and RMS <= tol
    for s in signs:
      a.axhline(s * res["tol"], color="grey", ls=":")
  for a, lab in zip(ax, ("survival", "bias: measured - command [m/s]", "RMS over footsteps [m/s]")):
    a.set_xlabel("lateral command v_y [m/s]")
    a.set_ylabel(lab)
    a.grid(alpha=0.3)
  ax[0].legend(fontsize=7)
  fig.suptitle(f"lateral ({res['mode']}), {res['episodes']} episodes per command, {res['split']} split", fontsize=10)
  return fig


def main(argv=None):
  args = parse_args(argv)
  res = run(args)
  protocols.write(args.out, "lateral", res, markdown(res), plot)
  return 0


if __name__ == "__main__":
  sys.exit(main())
