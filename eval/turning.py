"""Turning in place (the paper's Section V): full turns before a fall at 1.27 rad/s, and the highest yaw rate tracked.

  python -m eval.turning --policy runs/turn --split report --out out/turning
  python -m eval.turning --mpc-only --episodes 2 --seconds 3 --sweep 1.27 --out out/turning_cpu   # CPU

Every run holds each yaw-rate command, both ways (+: counter-clockwise), after the task's onset, on the same held-out
episodes (eval.protocols), in one batch: --rate and every rate of --sweep. From the torso heading, unwrapped:
  * turns: the heading's change in the commanded direction from the episode's start to its last sample before a
    fall (or its end), over 2 pi; full turns: the whole ones of that (2.5 turns -> 2). Episodes of >= 15 s (the
    default; 2.7 turns at 1.27 rad/s take 13.4 s) leave room for three. The paper: 2.7 turns per episode with
    MPC+RL (high frequency), under one for its baseline; this MPC alone turned at 1.345 rad/s for 4 s
    (docs/BASELINE.md). Also the share of episodes that complete 2.7 turns (the issue's target: >= 95 %);
  * the yaw-rate error: the heading's mean rate from 1 s after the onset until a fall, minus the command
    (eval.compare's turning tracking), its mean and its mean absolute value;
  * the highest rate tracked, each way: the largest |rate| of the sweep up to which every rate that way keeps
    survival >= 95 % and |mean error| <= --tol x |rate| (the paper: 1.9 rad/s at low frequency; its baseline fell
    within 40 % of a turn).
Writes turning.json, turning.md, turning.png.
"""

import argparse
import sys

import numpy as np

from eval import episode_stats, heldout, protocols

RATE = 1.27
SWEEP = "0.6,1.0,1.27,1.6,1.9,2.2,2.5,2.8,3.1"
TOL = 0.1  # share of the rate
TARGET_TURNS = 2.7
PAPER = dict(turns_baseline="under 1", turns_rl=2.7, rate_baseline="fell within 0.4 turn", rate_rl=1.9)


def _err(msg):
  raise SystemExit(f"eval.turning: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  protocols.add_args(p, episodes=16, seconds=15.0)
  p.add_argument("--rate", type=float, default=RATE, help=f"yaw rate of the turns count [rad/s] (default {RATE})")
  p.add_argument("--sweep", default=SWEEP, help="yaw rates [rad/s] of the sweep, each run both ways "
                 "(default %(default)s)")
  p.add_argument("--tol", type=float, default=TOL, help=f"tracked: |mean error| <= tol x rate (default {TOL})")
  args = protocols.parse(p, argv, _err)
  args.rates = protocols.numbers(args.sweep, "--sweep", _err, positive=True)
  if not (args.rate > 0 and np.isfinite(args.rate)) or not args.tol > 0:
    _err("--rate and --tol must be numbers > 0")
  if args.seconds < 15.0:
    print(f"eval.turning: note: --seconds {args.seconds:g} is shorter than the protocol's 15 s", file=sys.stderr)
  return args


def turns(t, yaw, alive, sign: float, t_end: float = np.inf) -> tuple:
  """(turns, full turns) of one episode: the unwrapped heading's change in the commanded direction (sign) from its
  first sample to its last one that is alive and not after t_end, over 2 pi, and the whole ones of it (>= 0)."""
  keep = np.asarray(alive, bool) & (np.asarray(t) <= t_end + 1e-9)
  yaw = np.unwrap(np.asarray(yaw, np.float64))
  if not keep.any():
    return 0.0, 0
  last = np.flatnonzero(keep)[-1]
  n = sign * (yaw[last] - yaw[0]) / (2.0 * np.pi)
  return float(n), int(max(0, np.floor(n + 1e-9)))


def rate_frontier(values, survival, bias, tol: float = TOL) -> dict:
  """{"ccw", "cw"}: the largest |rate| up to which every rate that way keeps survival >= 95 % and |bias| <= tol x
  |rate| (None: not even the smallest)."""
  ok = [1.0 if s >= episode_stats.SURVIVAL_OK and b is not None and abs(b) <= tol * abs(v) else 0.0
        for v, s, b in zip(values, survival, bias)]
  f = episode_stats.frontier(list(values), ok)
  return dict(ccw=f["forward"], cw=f["backward"])


def run(args) -> dict:
  runs = protocols.Runs(args, "turning", _err)
  env, n = runs.env, args.episodes
  mags = sorted(set([round(args.rate, 6)] + [round(r, 6) for r in args.rates]))
  values = [s * v for s in (1.0, -1.0) for v in mags]
  cmds = np.zeros((len(values) * n, 3), np.float32)
  cmds[:, 2] = np.repeat(values, n)
  runner = heldout.make_runner(env, env.episode_length, False, runs.act)
  res = runs.run(runner, protocols.keys_for(args, len(cmds)), cmds, what="eval.turning")
  rng = np.random.default_rng(heldout.episode_seed(args))
  out = {}
  for name, (rec, draws) in res.items():
    _, surv, err = episode_stats.episode_metrics(rec, draws, cmds, 2, float(env.ap.mzh), signed=True)
    tn = np.array([turns(rec["t"][e], rec["yaw"][e], rec["alive"][e], np.sign(cmds[e, 2]), args.seconds)
                   for e in range(len(cmds))])
    rows = []
    for c, v in enumerate(values):
      sl = slice(c * n, (c + 1) * n)
      e = err[sl]
      fin = e[np.isfinite(e)]
      rows.append(dict(rate=v, survival=float(surv[sl].mean()), turns=protocols.mean_ci(tn[sl, 0], args.bootstrap, rng),
                       full_turns=protocols.mean_ci(tn[sl, 1], args.bootstrap, rng),
                       share_target=float((tn[sl, 0] >= TARGET_TURNS).mean()),
                       error=protocols.mean_ci(e, args.bootstrap, rng),
                       abs_error=float(np.abs(fin).mean()) if len(fin) else None))
    at = [r for r in rows if abs(abs(r["rate"]) - args.rate) < 1e-6]
    sl = np.concatenate([np.arange(values.index(r["rate"]) * n, (values.index(r["rate"]) + 1) * n) for r in at])
    out[name] = dict(rows=rows, frontier=rate_frontier(values, [r["survival"] for r in rows],
                                                       [r["error"]["mean"] for r in rows], args.tol),
                     at_rate=dict(turns=protocols.mean_ci(tn[sl, 0], args.bootstrap, rng),
                                  full_turns=protocols.mean_ci(tn[sl, 1], args.bootstrap, rng),
                                  share_target=float((tn[sl, 0] >= TARGET_TURNS).mean()),
                                  survival=float(surv[sl].mean())))
  seeds = dict(turns=protocols.across_seeds([out[k]["at_rate"]["turns"]["mean"] for k in runs.names]),
               **{s: protocols.across_seeds([out[k]["frontier"][s] for k in runs.names]) for s in ("ccw", "cw")})
  return dict(protocols.meta(args, runs, "turning"), rate=args.rate, rates=values, tol=args.tol,
              target_turns=TARGET_TURNS, paper=PAPER, runs=out, seeds=seeds)


def markdown(res: dict) -> str:
  names = [protocols.ZERO] + res["names"]
  lines = [f"Turning, {res['episodes']} episodes of {res['seconds']:g} s per rate and way ({res['mode']} frequency, "
           f"{res['split']} split, seed {res['seed']}). Cell: survival; turns [95 % CI]; mean yaw-rate error "
           "[rad/s].", "", "| rate [rad/s] | " + " | ".join(protocols.label(n) for n in names) + " |",
           "|---" * (1 + len(names)) + "|"]
  for c, v in enumerate(res["rates"]):
    cells = []
    for n in names:
      r = res["runs"][n]["rows"][c]
      err = "–" if r["error"]["mean"] is None else f"{r['error']['mean']:+.3f}"
      cells.append(f"{r['survival']:.2f}; {protocols.fmt(r['turns'])}; {err}")
    lines.append(f"| {v:+.2f} | " + " | ".join(cells) + " |")
  lines += ["", f"At ±{res['rate']:g} rad/s (paper: MPC+RL {PAPER['turns_rl']} turns per episode, baseline "
            f"{PAPER['turns_baseline']}); highest rate tracked (survival ≥ {episode_stats.SURVIVAL_OK:.0%}, |error| ≤ "
            f"{res['tol']:g} × rate; paper: MPC+RL {PAPER['rate_rl']} rad/s):"]
  for n in names:
    a, fr = res["runs"][n]["at_rate"], res["runs"][n]["frontier"]
    lines.append(f"- {protocols.label(n)}: turns {protocols.fmt(a['turns'])}, full turns "
                 f"{protocols.fmt(a['full_turns'])}, {a['share_target']:.0%} of episodes ≥ {TARGET_TURNS} turns, "
                 f"survival {a['survival']:.2f}; highest rate ccw {fr['ccw'] or '–'}, cw {fr['cw'] or '–'}")
  if len(res["names"]) > 1:
    lines.append("- seeds: " + ", ".join(f"{k} {protocols.fmt(res['seeds'][k])}" for k in ("turns", "ccw", "cw")))
  return "\n".join(lines) + "\n"


def plot(res: dict, plt):
  """The figure of `res` (protocols.write lays it out and saves it)."""
  x = np.array(res["rates"])
  o = np.argsort(x)
  fig, ax = plt.subplots(1, 3, figsize=(14, 4))
  for i, (name, r) in enumerate(res["runs"].items()):
    style = dict(color="k", lw=2) if name == protocols.ZERO else dict(color=f"C{i}")
    val = lambda k: np.array([np.nan if (row[k]["mean"] if isinstance(row[k], dict) else row[k]) is None  # noqa: E731
                              else (row[k]["mean"] if isinstance(row[k], dict) else row[k]) for row in r["rows"]])
    for a, k in zip(ax, ("survival", "turns", "error")):
      a.plot(x[o], val(k)[o], "o-", ms=3, label=protocols.label(name), **style)
  ax[0].axhline(episode_stats.SURVIVAL_OK, color="grey", ls=":")
  ax[1].axhline(res["target_turns"], color="grey", ls=":")
  for a, lab in zip(ax, ("survival", "turns in the commanded direction", "yaw-rate error [rad/s]")):
    a.set_xlabel("yaw-rate command [rad/s]")
    a.set_ylabel(lab)
    a.grid(alpha=0.3)
  ax[0].legend(fontsize=7)
  fig.suptitle(f"turning ({res['mode']}), {res['episodes']} episodes of {res['seconds']:g} s per rate", fontsize=10)
  return fig


def main(argv=None):
  args = parse_args(argv)
  res = run(args)
  protocols.write(args.out, "turning", res, markdown(res), plot)
  return 0


if __name__ == "__main__":
  sys.exit(main())
