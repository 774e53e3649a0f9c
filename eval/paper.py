"""The paper's Section V over the shipped policies: lateral, turning, pushes and slopes, the MPC alone and MPC+RL.

  python -m eval.paper                        # every experiment, both frequencies, report split (GPU: minutes)
  python -m eval.paper --reduced              # a CPU-sized set (high frequency, few episodes and cases)
  python -m eval.paper --only lateral,turning --out out/paper
  python -m eval.paper --policy lateral=runs/sec5/lateral-wide --modes high   # a run folder's seeds in place of one
  python -m eval.paper --jobs 4               # the experiments in 4 processes at once (their compilations overlap)
  python -m eval.paper --gather --reduced --out docs/results/paper   # paper.json from the results already there

Each experiment (eval.lateral, eval.turning, eval.pushes, eval.slopes) runs once per frequency (high: *_hf, low: *_lf)
with the policy shipped for its task, --policies/<task>_<hf|lf>.npz (tasks lateral, turning, push, slope) or a folder
--policies/<task>_<hf|lf>/ of seeds (seed*/policy.npz), or with `--policy EXPERIMENT=PATH` (a policy.npz or a run folder
of seeds, for the frequency it was trained at), against the MPC alone on the same episodes; where none is shipped it
runs the MPC alone of that frequency, and MPC+RL reads "not measured". Every experiment writes its own JSON and PNG
under --out/<experiment>_<high|low>/, and paper.json gathers the headline numbers: per experiment and metric the paper's
baseline and MPC+RL numbers (as the paper states them) beside this MPC alone and this MPC+RL (a CI: over episodes for
one policy, the t interval of the seeds' values for several), with the seeds, the card and the date. docs/RESULTS.md
shows it through a manifest entry of kind "paper" (eval.results). `--gather` runs nothing: it writes paper.json from
the experiment results already under --out (e.g. experiments run one at a time, or on different machines).
"""

import argparse
import datetime
import json
import pathlib
import sys
import time

from eval import compare, lateral, protocols, pushes, slopes, turning
from mjx_draco.config import make_out

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODULES = {"lateral": (lateral, "lateral"), "turning": (turning, "turning"), "pushes": (pushes, "push"),
           "slopes": (slopes, "slope")}
SUFFIX = {"high": "hf", "low": "lf"}
REDUCED = {  # a CPU-sized set: few episodes and cases (the turning episodes keep the protocol's 15 s)
    "lateral": ["--episodes", "2", "--seconds", "4", "--commands", "0.2,0.4,0.6,-0.2,-0.4,-0.6"],
    "turning": ["--episodes", "1", "--sweep", "1.27,1.9,2.5"],
    "pushes": ["--episodes", "1", "--types", "short,long", "--directions", "0,90,180,270", "--levels", "8"],
    "slopes": ["--episodes", "1", "--angles", "0,10,15,20", "--seconds", "6"],
}


def _err(msg):
  raise SystemExit(f"eval.paper: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--policies", default=str(ROOT / "policies"), help="folder of <task>_<hf|lf>.npz (default policies/)")
  p.add_argument("--out", default=str(ROOT / "docs" / "results" / "paper"), help="default docs/results/paper")
  p.add_argument("--reduced", action="store_true", help="a CPU-sized set: high frequency, few episodes and cases")
  p.add_argument("--only", default=",".join(MODULES), help="experiments to run (default %(default)s)")
  p.add_argument("--modes", default=None, help="high,low (default both; high with --reduced)")
  p.add_argument("--split", choices=("select", "report"), default="report", help="held-out episodes (default report)")
  p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples (default 1000)")
  p.add_argument("--jobs", type=int, default=1,
                 help="experiments run at once, each in its own process (default 1: one after another in this one)")
  p.add_argument("--gather", action="store_true",
                 help="run nothing: write paper.json from every --out/<experiment>_<mode>/<experiment>.json there")
  p.add_argument("--policy", action="append", default=[], metavar="EXPERIMENT=PATH",
                 help="in place of the shipped policy of EXPERIMENT at PATH's frequency: a policy.npz or a run "
                      "folder of seeds (seed*/policy.npz); repeatable")
  args = p.parse_args(argv)
  make_out(args.out, _err)
  args.experiments = [x for x in args.only.split(",") if x]
  if not args.experiments or set(args.experiments) - set(MODULES):
    _err(f"--only takes names from {','.join(MODULES)}, got '{args.only}'")
  args.mode_list = [x for x in (args.modes or ("high" if args.reduced else "high,low")).split(",") if x]
  if not args.mode_list or set(args.mode_list) - set(SUFFIX):
    _err(f"--modes takes high and/or low, got '{args.modes}'")
  if not pathlib.Path(args.policies).is_dir():
    _err(f"--policies {args.policies} is not a folder")
  if args.bootstrap < 100:
    _err("--bootstrap must be >= 100")
  if args.jobs < 1:
    _err(f"--jobs must be >= 1, got {args.jobs}")
  args.given = {}
  for item in args.policy:
    exp, sep, path = item.partition("=")
    if not sep or exp not in MODULES or not path:
      _err(f"--policy takes EXPERIMENT=PATH with EXPERIMENT one of {','.join(MODULES)}, got '{item}'")
    if not pathlib.Path(path).exists():
      _err(f"--policy {item}: {path} does not exist")
    args.given[(exp, _mode_of(pathlib.Path(path)))] = pathlib.Path(path)
  return args


def _mode_of(path: pathlib.Path) -> str:
  """The frequency a policy file (or the first policy of a run folder, as eval.compare finds them) was trained at."""
  from mjx_draco import policy as pol  # pylint: disable=import-outside-toplevel

  return pol.load_policy(str(compare.policy_paths([str(path)])[0])).mode


def policy_for(args, exp: str, mode: str) -> pathlib.Path | None:
  """The policy of `exp` at `mode`: --policy's, else the shipped file or folder of seeds, else None."""
  if (exp, mode) in args.given:
    return args.given[(exp, mode)]
  stem = pathlib.Path(args.policies) / f"{MODULES[exp][1]}_{SUFFIX[mode]}"
  for cand in (stem.with_suffix(".npz"), stem):
    if cand.exists():
      return cand
  return None


def _value(v, ci=None, seeds=None) -> dict | None:
  if v is None:
    return None
  return dict(value=float(v), ci=None if ci is None or ci[0] is None else [float(ci[0]), float(ci[1])], seeds=seeds)


def _rl(res, get):
  """MPC+RL's number: one policy's value and CI, or over seeds the mean and t interval; None without a policy."""
  names = res["names"]
  if not names:
    return None
  if len(names) == 1:
    return _value(*get(names[0]), seeds=1)
  vals = [get(n)[0] for n in names]
  s = protocols.across_seeds(vals)
  return _value(s["mean"], s["t_ci"], seeds=len(names))


def headlines(exp: str, res: dict) -> list[dict]:
  """Rows (metric, paper baseline, paper MPC+RL, get(run name) -> (value, ci)) of one experiment's result."""
  r = res.get("runs", {})  # pushes keep theirs per protocol
  if exp == "lateral":
    return [dict(metric=f"lateral frontier, {side} [m/s]", paper_baseline="0.6", paper_rl="0.83",
                 get=lambda n, s=side: (r[n]["frontier"][s], r[n]["frontier_ci"][s])) for side in ("left", "right")]
  if exp == "turning":
    rate = res["rate"]
    return [dict(metric=f"turns per {res['seconds']:g} s episode at ±{rate:g} rad/s", paper_baseline="under 1",
                 paper_rl="2.7 (HF)", get=lambda n: (r[n]["at_rate"]["turns"]["mean"], r[n]["at_rate"]["turns"]["ci"])),
            dict(metric=f"share of episodes with ≥ {res['target_turns']:g} turns", paper_baseline="–", paper_rl="–",
                 get=lambda n: (r[n]["at_rate"]["share_target"], None))] + [
            dict(metric=f"highest yaw rate tracked, {side} [rad/s]", paper_baseline="fell within 0.4 turn",
                 paper_rl="1.9 (LF)", get=lambda n, s=side: (r[n]["frontier"][s], None)) for side in ("ccw", "cw")]
  if exp == "pushes":
    rows = []
    for protocol, key in (("incremental", "topple"), ("fresh", "survived")):
      if protocol not in res["results"]:
        continue
      runs = res["results"][protocol]["runs"]
      for t in res["types"]:
        def get(n, t=t, runs=runs, protocol=protocol, key=key):
          vals = [c[key]["mean"] if protocol == "incremental" else c[key] for c in runs[n][t].values()]
          vals = [v for v in vals if v is not None]
          return (min(vals) if vals else None), None
        def ratio(n, t=t, protocol=protocol):
          vals = [] if n == protocols.ZERO else [v for v in res["ratios"][protocol][n][t].values() if v is not None]
          return (min(vals) if vals else None), None
        what = "topple force, incremental" if protocol == "incremental" else "force survived, fresh start"
        rows.append(dict(metric=f"{t} push ({res['types'][t]:g} s): {what}, weakest direction [N]",
                         paper_baseline="Fig. 5", paper_rl="Fig. 5: larger in every direction", get=get))
        rows.append(dict(metric=f"{t} push, {protocol}: MPC+RL over the MPC alone, smallest over the directions "
                                "the grid resolves",
                         paper_baseline="–", paper_rl="> 1 (Fig. 5)", get=ratio))
    return rows
  return [dict(metric=f"steepest slope survived, {w} [deg]", paper_baseline="fails at 11.5", paper_rl="walks 11.5",
               get=lambda n, w=w: (r[n][w]["steepest_survived"], None)) for w in res["ways"]] + [
          dict(metric=f"steepest slope tracked (|bias| ≤ {res['tol']:g} m/s), {w} [deg]", paper_baseline="–",
               paper_rl="tracks 11.5", get=lambda n, w=w: (r[n][w]["steepest_tracked"], None)) for w in res["ways"]]


def rows_of(exp: str, mode: str, res: dict, file: str) -> list[dict]:
  """paper.json's rows of one experiment's result `res` (written to `file`, relative to paper.json)."""
  rows = []
  for h in headlines(exp, res):
    get = h.pop("get")
    rows.append(dict(h, experiment=exp, mode=mode, file=file, mpc=_value(*get(protocols.ZERO)), rl=_rl(res, get),
                     policy=res["policies"][0] if res["policies"] else None))
  return rows


def plan(args, exp: str, mode: str) -> tuple:
  """(module, argv, output folder) of one experiment at one frequency."""
  mod, task = MODULES[exp]
  pol = policy_for(args, exp, mode)
  sub = pathlib.Path(args.out) / f"{exp}_{mode}"
  argv = (REDUCED[exp] if args.reduced else []) + ["--split", args.split, "--bootstrap", str(args.bootstrap),
                                                    "--out", str(sub)]
  argv += ["--policy", str(pol)] if pol else ["--mpc-only", "--mode", mode]
  what = f"policy {pol}" if pol else f"the MPC alone (no {task}_{SUFFIX[mode]} in {args.policies})"
  print(f"eval.paper: {exp} ({mode}): {what}", flush=True)
  return mod, argv, sub


def run_one(mod, exp: str, argv: list, sub: pathlib.Path) -> dict:
  """One experiment in this process."""
  res = mod.run(mod.parse_args(argv))
  protocols.write(sub, exp, res, mod.markdown(res), mod.plot, table=False)  # docs/results/ keeps JSON and PNG only
  return res


def run_parallel(jobs: int, plans: list) -> list[dict]:
  """The experiments of `plans` [(exp, argv, out folder)] as `python -m eval.<exp>` processes, `jobs` at a time;
  their results read back from the JSON each writes. A failed one stops the others: a one-line error naming it and
  its log."""
  import subprocess  # pylint: disable=import-outside-toplevel

  pending, running, done = list(range(len(plans))), {}, {}
  while pending or running:
    while pending and len(running) < jobs:
      k = pending.pop(0)
      exp, argv, sub = plans[k]
      sub.mkdir(parents=True, exist_ok=True)
      log = open(sub / f"{exp}.log", "w")  # noqa: SIM115  (closed when its process ends)
      running[k] = (subprocess.Popen([sys.executable, "-m", f"eval.{exp}"] + argv, stdout=log,
                                     stderr=subprocess.STDOUT), log)
    for k, (proc, log) in list(running.items()):
      if proc.poll() is None:
        continue
      log.close()
      del running[k]
      exp, _, sub = plans[k]
      if proc.returncode:
        for other, _ in running.values():
          other.terminate()
        _err(f"eval.{exp} failed (exit {proc.returncode}); its log: {sub / (exp + '.log')}")
      (sub / f"{exp}.md").unlink(missing_ok=True)  # docs/results/ keeps JSON and PNG only
      (sub / f"{exp}.log").unlink()
      done[k] = json.loads((sub / f"{exp}.json").read_text())
      print(f"eval.paper: {sub.name} done", flush=True)
    time.sleep(1.0)
  return [done[k] for k in range(len(plans))]


def gathered(out: pathlib.Path, split: str) -> tuple[list, list]:
  """(cases [(experiment, mode)], results) of every <experiment>_<mode>/<experiment>.json under `out`, in
  MODULES' order; SystemExit when there is none or one was evaluated on another split."""
  cases, results = [], []
  for exp in MODULES:
    for mode in SUFFIX:
      path = out / f"{exp}_{mode}" / f"{exp}.json"
      if not path.exists():
        continue
      res = json.loads(path.read_text())
      if res.get("split") != split:
        _err(f"--gather: {path} was evaluated on the {res.get('split')} split, not --split {split}")
      cases.append((exp, mode))
      results.append(res)
  if not cases:
    _err(f"--gather: no <experiment>_<mode>/<experiment>.json under {out}")
  return cases, results


def main(argv=None):
  args = parse_args(argv)
  if args.gather:
    cases, results = gathered(pathlib.Path(args.out), args.split)
    commands = [res["command"] for res in results]
  else:
    cases = [(exp, mode) for exp in args.experiments for mode in args.mode_list]
    plans = [plan(args, exp, mode) for exp, mode in cases]
    if args.jobs > 1:
      results = run_parallel(args.jobs, [(exp, argv, sub) for (exp, _), (_, argv, sub) in zip(cases, plans)])
    else:
      results = [run_one(mod, exp, argv, sub) for (exp, _), (mod, argv, sub) in zip(cases, plans)]
    commands = [f"python -m eval.{exp} " + " ".join(argv) for (exp, _), (_, argv, _) in zip(cases, plans)]
  rows = []
  for (exp, mode), res in zip(cases, results):
    rows += rows_of(exp, mode, res, f"{exp}_{mode}/{exp}.json")
  cards = sorted({res["card"] for res in results})
  date = max(res["date"] for res in results) if args.gather else datetime.date.today().isoformat()
  out = dict(date=date, card=", ".join(cards), reduced=args.reduced, split=args.split,
             commands=["python -m eval.paper " + " ".join(sys.argv[1:] if argv is None else argv)] + commands,
             rows=rows)
  path = pathlib.Path(args.out) / "paper.json"
  path.write_text(json.dumps(out, indent=1) + "\n")
  print(markdown(out))
  print(f"wrote {path}")
  return 0


def _cell(v) -> str:
  if v is None:
    return "not measured"
  ci = "" if v.get("ci") is None else f" [{v['ci'][0]:.3g}, {v['ci'][1]:.3g}]"
  return f"{v['value']:.3g}{ci}"


def markdown(data: dict) -> str:
  """paper.json as a table: per experiment, metric and frequency the paper's numbers beside this MPC alone's and
  this MPC+RL's."""
  lines = [f"{'Reduced set (CPU-sized), ' if data['reduced'] else ''}{data['split']} split; CIs: over episodes "
           "(bootstrap) for one policy, the t interval over the seeds for several; frontiers without a CI are grid "
           "points. Paper: its PyBullet baseline and MPC+RL as its text states them.", "",
           "| experiment | metric | freq. | paper: baseline | paper: MPC+RL | this MPC alone | this MPC+RL | seeds |",
           "|---|---|---|---|---|---|---|---|"]
  for r in data["rows"]:
    seeds = "–" if r["rl"] is None else str(r["rl"]["seeds"])
    lines.append(f"| {r['experiment']} | {r['metric']} | {r['mode']} | {r['paper_baseline']} | {r['paper_rl']} | "
                 f"{_cell(r['mpc'])} | {_cell(r['rl'])} | {seeds} |")
  return "\n".join(lines) + "\n"


def headline(data: dict) -> str:
  """The README's one-cell summary."""
  n_rl = sum(r["rl"] is not None for r in data["rows"])
  exps = ", ".join(dict.fromkeys(r["experiment"] for r in data["rows"]))
  return (f"{exps}: MPC+RL measured on {n_rl} of {len(data['rows'])} rows"
          + (" (reduced set)" if data["reduced"] else "") + "; the MPC alone on every row")


if __name__ == "__main__":
  sys.exit(main())
