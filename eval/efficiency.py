"""Sample efficiency: held-out return against env steps and wall time for several recipes or modes, in one figure.

  python -m eval.efficiency runs/hf5 runs/lf5 runs/rlonly5 --names HF,LF,RL-only --out out/efficiency

Each argument is a train.ppo run folder after `eval.select` (its select.json: every seed's snapshots rated on the
select split, and the MPC alone on the same episodes). Per run and snapshot: the seeds' mean held-out return with a
95 % t interval over the seeds, against env steps per policy and against the run's wall time at that point (the sum
of its epochs' times in metrics.jsonl, compilation in the first). Also the env steps and the wall time at which the
seeds' mean first reaches the MPC alone's return (None: not within the run). The runs should share seeds and budget
(the paper's comparison of high frequency, low frequency and RL alone). A low-frequency run's env steps are
footsteps (one RL step per footstep, about 32 high-frequency steps of simulated time), so its curve is marked as such;
the wall-time axis compares the modes. Writes efficiency.json and efficiency.png.
"""

import argparse
import json
import pathlib
import sys

import numpy as np

from eval import episode_stats
from mjx_draco.config import make_out


def _err(msg):
  raise SystemExit(f"eval.efficiency: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("runs", nargs="+", help="train.ppo run folders, each with the select.json of eval.select")
  p.add_argument("--names", default=None, help="comma-separated names of the runs (default: the folders' names)")
  p.add_argument("--out", required=True)
  args = p.parse_args(argv)
  args.labels = args.names.split(",") if args.names else [pathlib.Path(r).name for r in args.runs]
  if len(args.labels) != len(args.runs):
    _err(f"--names gives {len(args.labels)} names for {len(args.runs)} runs")
  return args


def wall_at(metrics: list, steps: int) -> float:
  """Seconds of epochs (metrics.jsonl rows) until the first row at or past `steps` env steps."""
  total = 0.0
  for row in metrics:
    total += row["wall_s"]
    if row["env_steps"] >= steps:
      return total
  return float("nan")


def curve(select: dict, metrics: list) -> dict:
  """select.json of one run and the metrics.jsonl rows of its first member -> the seeds' curve."""
  by_steps = {}
  for m in select["members"]:
    for s in m["snapshots"]:
      by_steps.setdefault(s["env_steps"], []).append(s["mean_return"])
  k = len(select["members"])
  steps = sorted(st for st, v in by_steps.items() if len(v) == k)  # points every seed reached
  rows = []
  for st in steps:
    x = np.asarray(by_steps[st], np.float64)[:, None]
    m, lo, hi = episode_stats.seed_t_ci(x)
    rows.append(dict(env_steps=st, wall_s=wall_at(metrics, st), mean_return=m, ci=[lo, hi]))
  mpc = select["zero_residual"]["mean_return"]
  reach = next((r for r in rows if r["mean_return"] >= mpc), None)
  return dict(seeds=k, mpc_return=mpc, points=rows, reach_env_steps=reach and reach["env_steps"],
              reach_wall_s=reach and reach["wall_s"], commands=list(select.get("commands", [])),
              episodes_per_command=select.get("episodes_per_command"))


def run_mode(run: pathlib.Path) -> str:
  """The run's mode ('high' or 'low') from its config.json ('high' when it has none)."""
  cfg = run / "config.json"
  return json.loads(cfg.read_text())["run"].get("mode", "high") if cfg.exists() else "high"


def unit(mode: str) -> str:
  return "footsteps" if mode == "low" else "env steps"


def load(run: pathlib.Path) -> tuple[dict, list]:
  sel = run / "select.json"
  if not sel.exists():
    _err(f"{run} has no select.json (python -m eval.select --run {run})")
  select = json.loads(sel.read_text())
  first = pathlib.Path(select["members"][0]["folder"]).name
  met = run / first / "metrics.jsonl" if (run / first / "metrics.jsonl").exists() else run / "metrics.jsonl"
  if not met.exists():
    _err(f"{run}: no metrics.jsonl for {first}")
  return select, [json.loads(line) for line in met.read_text().splitlines() if line.strip()]


def plot(res: dict, path: pathlib.Path) -> None:
  import matplotlib  # pylint: disable=import-outside-toplevel

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

  fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
  for name, c in res["curves"].items():  # each run against its MPC alone on the same episodes
    pts, mpc = c["points"], c["mpc_return"]
    y = np.array([p["mean_return"] for p in pts]) - mpc
    lo, hi = np.array([p["ci"][0] for p in pts]) - mpc, np.array([p["ci"][1] for p in pts]) - mpc
    for ax, x in zip(axes, (np.array([p["env_steps"] for p in pts]) / 1e6, np.array([p["wall_s"] for p in pts]))):
      steps = "" if c.get("mode", "high") == "high" else f", x: {unit(c['mode'])}"
      line, = ax.plot(x, y, marker="o", ms=3, label=f"{name} ({c['seeds']} seeds{steps})")
      if np.isfinite(lo).all():
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
  for ax, xl in zip(axes, ("RL steps per policy [M]", "wall time [s], compilation included")):
    ax.axhline(0.0, color="k", lw=0.8, ls="--", label="MPC alone")
    ax.set_xlabel(xl)
  axes[0].set_ylabel("held-out return over the MPC alone")
  axes[0].legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def markdown(res: dict) -> str:
  """A table of the curves: per run its seeds, the episodes it was rated on, its last point against the MPC alone
  on those episodes, and the env steps and wall time at which the seeds' mean first reaches the MPC alone."""
  lines = ["| run | seeds | rated on (commands x episodes) | MPC alone | last point | return there [95 % t interval] "
           "| over the MPC alone | reaches the MPC alone |", "|---|---:|---|---:|---:|---:|---:|---|"]
  for name, c in res["curves"].items():
    last, mpc = c["points"][-1], c["mpc_return"]
    rated = f"{len(c.get('commands', []))} x {c.get('episodes_per_command')}"
    u = unit(c.get("mode", "high"))
    reach = ("not within the run" if c["reach_env_steps"] is None else
             f"{c['reach_env_steps'] / 1e6:.2f} M {u}, {c['reach_wall_s']:.0f} s")
    lines.append(f"| {name} | {c['seeds']} | {rated} | {mpc:.1f} | {last['env_steps'] / 1e6:.2f} M {u} | "
                 f"{last['mean_return']:.1f} [{last['ci'][0]:.1f}, {last['ci'][1]:.1f}] | "
                 f"{last['mean_return'] - mpc:+.1f} | {reach} |")
  return "\n".join(lines) + "\n"


def headline(res: dict) -> str:
  """The README's cell: each run's last point over the MPC alone and where it first reaches it."""
  parts = []
  for name, c in res["curves"].items():
    last = c["points"][-1]
    u = "" if c.get("mode", "high") == "high" else " footsteps"
    reach = ("does not reach the MPC alone" if c["reach_env_steps"] is None else
             f"reaches the MPC alone at {c['reach_env_steps'] / 1e6:.2f} M{u}")
    parts.append(f"{name} {last['mean_return'] - c['mpc_return']:+.1f} at {last['env_steps'] / 1e6:.2f} M{u} ({reach})")
  return "; ".join(parts)


def main(argv=None):
  args = parse_args(argv)
  out = make_out(args.out, _err)
  res = dict(runs=args.runs, curves={})
  for name, run in zip(args.labels, args.runs):
    res["curves"][name] = dict(curve(*load(pathlib.Path(run))), mode=run_mode(pathlib.Path(run)))
  (out / "efficiency.json").write_text(json.dumps(res, indent=1) + "\n")
  plot(res, out / "efficiency.png")
  print(markdown(res))
  print(f"wrote {out}/efficiency.json, efficiency.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
