"""Learning curves of several recipes side by side (python -m tools.learning_curves --help)."""

import json
import pathlib

import numpy as np

import tools

DESCRIPTION = """\
Reads the metrics.jsonl of train.ppo and train.apg run folders, grouped by recipe (--group NAME=DIR[,DIR...]; a
DIR that holds seed*/ folders, as train.ppo --seeds writes, counts as all of its seeds), and plots per recipe the
mean and the range over its seeds of a metric against env steps and against wall time (compilation included).
The default metric is the probe envs' gain, the deterministic policy's reward per step minus the zero residual's
on the same kind of episodes (probe/gain_per_step): it reads zero for the MPC alone and is free of exploration
noise, so a curve above zero is a policy better than the MPC on the training distribution. Writes curves.json and
curves.png into --out."""

DEFAULT_METRIC = "probe/gain_per_step"


def parse_args(argv=None):
  p = tools.parser("learning_curves", DESCRIPTION,
                   "python -m tools.learning_curves --group ppo=runs/ppo3 --group apg=runs/apg0,runs/apg1 --out out/lc")
  p.add_argument("--group", action="append", required=True, metavar="NAME=DIR[,DIR...]",
                 help="a recipe and its run folders (repeatable)")
  p.add_argument("--metric", default=DEFAULT_METRIC, help=f"metrics.jsonl key (default {DEFAULT_METRIC})")
  p.add_argument("--out", default="out/learning_curves", help="output folder (default out/learning_curves)")
  args = p.parse_args(argv)
  groups = {}
  for spec in args.group:
    name, sep, dirs = spec.partition("=")
    if not sep or not name or not dirs:
      p.error(f"--group expects NAME=DIR[,DIR...], got '{spec}'")
    runs = []
    for d in (pathlib.Path(x) for x in dirs.split(",") if x):
      seeds = sorted(d.glob("seed*/metrics.jsonl"))
      found = seeds or ([d / "metrics.jsonl"] if (d / "metrics.jsonl").is_file() else [])
      if not found:
        p.error(f"--group {name}: no metrics.jsonl in {d} (nor in its seed*/ folders)")
      runs += [f.parent for f in found]
    groups[name] = runs
  args.groups, args.parser = groups, p
  args.out = tools.check_out(p, "--out", args.out, folder=True)
  return args


def read_run(run: pathlib.Path, metric: str) -> dict:
  """(env steps, cumulative wall seconds from the start of training, compilation included, metric) of one run
  folder's rows that have the metric."""
  rows = []
  for line in (run / "metrics.jsonl").read_text().splitlines():
    try:
      rows.append(json.loads(line))
    except json.JSONDecodeError:  # a torn last line (train.run_folder.load_history drops it on resume)
      break
  # train.apg compiles ahead of its first epoch and records the time in config.json ("compile"); train.ppo's first
  # epoch's wall_s already holds its compilation. Both curves start at the end of tracing and compiling.
  cfg = run / "config.json"
  comp = json.loads(cfg.read_text()).get("compile", {}) if cfg.is_file() else {}
  wall = comp.get("trace_s", 0.0) + comp.get("compile_s", 0.0) + np.cumsum([r.get("wall_s", 0.0) for r in rows])
  keep = [i for i, r in enumerate(rows) if metric in r and np.isfinite(r[metric])]
  return dict(run=str(run), env_steps=[rows[i]["env_steps"] for i in keep], wall_s=[float(wall[i]) for i in keep],
              value=[float(rows[i][metric]) for i in keep])


def group_summary(runs: list, metric: str) -> dict:
  """Per recipe: every seed's curve, and mean / min / max over seeds at the env steps all seeds reached."""
  curves = [read_run(r, metric) for r in runs]
  if any(not c["value"] for c in curves):
    empty = [c["run"] for c in curves if not c["value"]]
    raise ValueError(f"no rows with {metric} in {', '.join(empty)}")
  upto = min(c["env_steps"][-1] for c in curves)
  grid = np.linspace(0, upto, 50)
  vals = np.stack([np.interp(grid, c["env_steps"], c["value"]) for c in curves])
  walls = np.stack([np.interp(grid, c["env_steps"], c["wall_s"]) for c in curves])
  final = [c["value"][-1] for c in curves]
  return dict(seeds=curves, grid_env_steps=grid.tolist(), mean=vals.mean(0).tolist(), lo=vals.min(0).tolist(),
              hi=vals.max(0).tolist(), wall_s_mean=walls.mean(0).tolist(), final=final,
              final_mean=float(np.mean(final)), final_env_steps=[c["env_steps"][-1] for c in curves],
              final_wall_s=[c["wall_s"][-1] for c in curves])


def plot(res: dict, metric: str, path: pathlib.Path):
  import matplotlib  # pylint: disable=import-outside-toplevel  (only here: the tool's tests read the JSON)

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

  fig, axes = plt.subplots(1, 2, figsize=(11, 4))
  for i, (name, g) in enumerate(res.items()):
    color = f"C{i}"
    label = f"{name} ({len(g['seeds'])} seed{'s' if len(g['seeds']) > 1 else ''})"
    axes[0].plot(g["grid_env_steps"], g["mean"], color=color, label=label)
    axes[0].fill_between(g["grid_env_steps"], g["lo"], g["hi"], color=color, alpha=0.2)
    for c in g["seeds"]:
      axes[1].plot(c["wall_s"], c["value"], color=color, alpha=0.6)
    axes[1].plot([], [], color=color, label=label)
  for ax, xlabel in zip(axes, ("env steps (per seed)", "wall time [s], compilation included")):
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
  axes[0].set_title("mean and range over seeds")
  axes[1].set_title("each seed")
  axes[0].legend(loc="upper left", fontsize="small")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(argv=None):
  args = parse_args(argv)
  try:
    res = {name: group_summary(runs, args.metric) for name, runs in args.groups.items()}
  except ValueError as e:
    args.parser.error(str(e))
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "curves.json").write_text(json.dumps(dict(metric=args.metric, groups=res), indent=1))
  plot(res, args.metric, args.out / "curves.png")
  for name, g in res.items():
    print(f"{name}: {len(g['seeds'])} seeds, final {args.metric} {g['final_mean']:+.4f} "
          f"(seeds {', '.join(f'{v:+.4f}' for v in g['final'])}) at {min(g['final_env_steps'])} env steps")
  print(f"wrote {args.out}/curves.json and curves.png")


if __name__ == "__main__":
  main()
