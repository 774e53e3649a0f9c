"""Choose each seed's checkpoint on held-out episodes: rate every policy snapshot of a run on the select split.

  python -m eval.select --run runs/fwd5              # every seed*/snapshots/policy_*.npz (or snapshots/ of one run)
  python -m eval.select --run runs/fwd5 --no-apply   # rate only; policy.npz stays the last one

train.ppo writes `snapshots/policy_<env steps>.npz` a --snapshots number of times over a run. Here every snapshot of
every seed, and the zero residual (the MPC alone), run the same held-out episodes of the select split (eval.compare's
`--split select` seed, never the report split's), in one batch: --episodes distinct episodes at each of --commands
(default: the grid's slow and fast ends and its middle). Each seed keeps its best snapshot (ties: the earlier), by
--rule: `survival` (default) ranks by the worst command's survival first and the mean return over all the episodes
among equals, so a snapshot that falls at one command never wins on return earned at the others; `return` by the
mean return alone. With --apply (default) the best becomes the seed's `policy.npz` (the
last one is still the newest snapshot) and the seed's `selected.json` records its scores. Also written: `select.png`,
the held-out learning curve (the return over the MPC alone's against env steps, per seed), and `select.json` at the
run's root.

  python -m eval.select --run runs/fwd5 --refine 3 --refine-episodes 24

With --refine K each seed's K best snapshots of that first pass are rated again on --refine-episodes new episodes
per command (a second draw of the select split, seed REFINE_SEED, never the report split's), and the seed keeps the
best of those K by the same rule on the new episodes alone: 6 episodes cannot tell a survival of 0.94 from 1.00,
and the snapshot that wins a short first pass is partly chosen by its luck there.
The numbers to report come from `python -m eval.compare --split report` on the chosen policies.
"""

import argparse
import json
import pathlib
import shutil
import sys

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import numpy as np

from eval import compare, heldout
from mjx_draco.config import glue_negative_lists
from train.run_folder import SNAPSHOTS  # the folder train.ppo writes them to

# The select split's commands per task (of the task's commanded component): both ends of its range, its middle and
# the speeds where the MPC alone starts to fail (forward: +0.5 ... +0.9 m/s).
_FORWARD = (-0.9, -0.6, -0.3, 0.0, 0.3, 0.5, 0.7, 0.9)
COMMANDS = {"forward": _FORWARD, "forward-changing": _FORWARD, "no-mpc": _FORWARD,
            "forward-wide": (-1.2, -0.9, -0.5, 0.0, 0.5, 0.7, 0.9, 1.1, 1.2),
            "lateral": (-0.83, -0.6, -0.3, 0.0, 0.3, 0.6, 0.83), "turning": (-1.27, -0.9, -0.5, 0.0, 0.5, 0.9, 1.27),
            "push": (-0.3, 0.0, 0.3), "slope": (-0.3, 0.0, 0.3),
            "lateral-wide": (-1.0, -0.83, -0.6, -0.3, 0.0, 0.3, 0.6, 0.83, 1.0),
            "turning-fast": (-2.5, -1.9, -1.27, -0.6, 0.0, 0.6, 1.27, 1.9, 2.5), "slope-steep": (-0.3, 0.0, 0.3)}


def _err(msg):
  raise SystemExit(f"eval.select: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--run", required=True, help="a train.ppo run folder (one policy, or seed*/ of --seeds)")
  p.add_argument("--episodes", type=int, default=6, help="distinct episodes per command (default 6)")
  p.add_argument("--commands", default=None,
                 help="comma-separated commands of the task's component (default by the run's task, forward: "
                      + ",".join(f"{v:g}" for v in COMMANDS["forward"]) + ")")
  p.add_argument("--last", type=int, default=0, metavar="K", help="rate only each seed's K latest snapshots (0: all)")
  p.add_argument("--apply", action=argparse.BooleanOptionalAction, default=True,
                 help="make each seed's best snapshot its policy.npz (default on)")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps (0: the env's)")
  p.add_argument("--refine", type=int, default=0, metavar="K",
                 help="rate each seed's K best snapshots again on new episodes and keep the best of those (0: off)")
  p.add_argument("--refine-episodes", type=int, default=24, help="episodes per command of --refine (default 24)")
  p.add_argument("--rule", choices=RULES, default="survival",
                 help="survival (default): the worst command's survival first, then the mean return; return: the mean "
                      "return alone")
  args = p.parse_args(glue_negative_lists(argv))
  if args.episodes < 1 or args.last < 0 or args.episode_length < 0 or args.refine < 0 or args.refine_episodes < 1:
    _err("--episodes and --refine-episodes must be >= 1, --last, --refine and --episode-length >= 0")
  try:
    args.values = None if args.commands is None else compare.parse_commands(args.commands)
  except ValueError as e:
    _err(str(e))
  return args


def members(run: pathlib.Path) -> list[pathlib.Path]:
  """The run folders that hold snapshots: run/seed*/ (sorted by seed) or run itself."""
  seeds = sorted((d for d in run.glob("seed*") if (d / SNAPSHOTS).is_dir()), key=lambda d: int(d.name[4:] or 0))
  return seeds or ([run] if (run / SNAPSHOTS).is_dir() else [])


def snapshots(folder: pathlib.Path, last: int = 0) -> list[pathlib.Path]:
  found = sorted((folder / SNAPSHOTS).glob("policy_*.npz"))
  return found[-last:] if last else found


def steps_of(path: pathlib.Path) -> int:
  return int(path.stem.split("_")[-1])


RULES = ("survival", "return")
REFINE_SEED = heldout.SPLITS["select"] + 1  # --refine's episodes: the select split's second draw


def shortlist(rows: list, k: int, rule: str) -> list[int]:
  """The indices of the k best of `rows` (dicts with mean_return and worst_survival) by `rule`, best first (ties:
  the earlier; NaN returns last)."""
  def key(i):
    r = rows[i]
    ret = r["mean_return"] if np.isfinite(r["mean_return"]) else -np.inf
    return (-r["worst_survival"] if rule == "survival" else 0.0, -ret, i)
  return sorted(range(len(rows)), key=key)[:k]


def score(per: dict, names: list, values, episodes: int) -> list[dict]:
  """eval.compare.evaluate's per_episode results -> per name: mean return, its difference to the zero residual on
  the same episodes, survival and the worst command's survival (episodes command-major)."""
  zero = per[heldout.ZERO]
  worst = lambda surv: float(np.asarray(surv, np.float64).reshape(len(values), episodes).mean(1).min())  # noqa: E731
  return [dict(mean_return=float(per[n]["return"].mean()),
               diff_vs_zero=float((per[n]["return"] - zero["return"]).mean()),
               survival=float(np.mean(per[n]["survived"])), worst_survival=worst(per[n]["survived"])) for n in names]


def best_index(scores, worst_survival=None) -> int:
  """The index of the highest score, the earliest among equals (NaN counts as the lowest); with `worst_survival` (per
  snapshot, the lowest survival over the commands) the best of those that survive best, by score."""
  s = np.where(np.isfinite(scores), np.asarray(scores, np.float64), -np.inf)
  if worst_survival is not None:
    w = np.asarray(worst_survival, np.float64)
    s = np.where(np.isclose(w, w.max()), s, -np.inf)
  return int(np.argmax(s))


def rate(run: pathlib.Path, values, episodes: int, last: int = 0, episode_length: int = 0,
         rule: str = "survival", refine: int = 0, refine_episodes: int = 24) -> dict:
  """Every snapshot of `run` and the zero residual on the select split's episodes (at `values`; None: the task's
  COMMANDS), each member's best by `rule`: {'members': [{'folder', 'snapshots': [{'path', 'env_steps', 'mean_return',
  'diff_vs_zero', 'survival', 'worst_survival'}], 'best'}], 'zero_residual': ..., 'rule'}. With `refine` K each
  member's K best are rated again on `refine_episodes` new episodes per command and the best of them kept (the
  member's 'refined': their indices and scores; 'first_best': the first pass's choice; the run's 'refine')."""
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

  folders = members(run)
  if not folders:
    _err(f"{run} holds no snapshots/ (train.ppo --snapshots N writes them)")
  paths = [snapshots(f, last) for f in folders]
  if not all(paths):
    _err(f"{[str(f) for f, p in zip(folders, paths) if not p][0]}/snapshots holds no policy_*.npz")
  flat = [p for ps in paths for p in ps]
  pols = compare._load(flat)  # one recipe: same task, layout and dynamics, or a one-line error
  p0 = pols[0]
  if values is None:
    values = COMMANDS.get(p0.task, COMMANDS["forward"])
  env, base_env = heldout.make_envs(p0, p0.task, "trained", episode_length, _err)
  params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[p.jax_params() for p in pols])
  names = [f"{f.name}/{p.stem}" for f, ps in zip(folders, paths) for p in ps]
  res = compare.evaluate(env, base_env, params, names, values, episodes, heldout.SPLITS["select"], False, 200)
  per = res["per_episode"]
  zero = per[heldout.ZERO]
  scores = score(per, names, values, episodes)
  out, k = [], 0
  for f, ps in zip(folders, paths):
    rows = [dict(path=str(p), env_steps=steps_of(p), **scores[k + i]) for i, p in enumerate(ps)]
    k += len(ps)
    b = _best(rows, rule)
    out.append(dict(folder=str(f), snapshots=rows, best=b, best_env_steps=rows[b]["env_steps"]))
  sel = dict(split="select", seed=heldout.SPLITS["select"], commands=list(values), episodes_per_command=episodes,
             task=res["task"], mode=res["mode"], wall_s=res["wall_s"], members=out, rule=rule,
             zero_residual=dict(mean_return=float(zero["return"].mean()), survival=float(np.mean(zero["survived"]))))
  if refine:
    cands = [shortlist(m["snapshots"], refine, rule) for m in out]
    pick = [sum(len(ps) for ps in paths[:j]) + i for j, c in enumerate(cands) for i in c]  # indices into pols
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[pols[i].jax_params() for i in pick])
    res2 = compare.evaluate(env, base_env, params, [names[i] for i in pick], values, refine_episodes, REFINE_SEED,
                            False, 200)
    again, k = score(res2["per_episode"], [names[i] for i in pick], values, refine_episodes), 0
    for m, c in zip(out, cands):
      rows = again[k:k + len(c)]
      k += len(c)
      b = c[_best(rows, rule)]
      m.update(first_best=m["best"], best=b, best_env_steps=m["snapshots"][b]["env_steps"],
               refined=dict(candidates=c, scores=rows))
    z2 = res2["per_episode"][heldout.ZERO]
    sel["refine"] = dict(k=refine, episodes_per_command=refine_episodes, seed=REFINE_SEED, wall_s=res2["wall_s"],
                         zero_residual=dict(mean_return=float(z2["return"].mean()),
                                            survival=float(np.mean(z2["survived"]))))
  return sel


def _best(rows: list, rule: str) -> int:
  return best_index([r["mean_return"] for r in rows],
                    [r["worst_survival"] for r in rows] if rule == "survival" else None)


def apply(res: dict) -> None:
  """Each member's best snapshot becomes its policy.npz (atomic; the last policy stays the newest snapshot)."""
  for m in res["members"]:
    folder = pathlib.Path(m["folder"])
    best = pathlib.Path(m["snapshots"][m["best"]]["path"])
    tmp = folder / "policy.npz.tmp"
    shutil.copy2(best, tmp)
    tmp.replace(folder / "policy.npz")
    (folder / "selected.json").write_text(json.dumps(dict(m, split=res["split"], seed=res["seed"]), indent=1) + "\n")


def plot(res: dict, path: pathlib.Path) -> None:
  import matplotlib  # pylint: disable=import-outside-toplevel

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

  fig, ax = plt.subplots(figsize=(7, 4))
  for m in res["members"]:
    x = [r["env_steps"] / 1e6 for r in m["snapshots"]]
    y = [r["diff_vs_zero"] for r in m["snapshots"]]
    line, = ax.plot(x, y, marker="o", ms=3, label=pathlib.Path(m["folder"]).name)
    ax.plot(x[m["best"]], y[m["best"]], marker="*", ms=12, color=line.get_color())
  ax.axhline(0.0, color="k", lw=0.8)
  ax.set_xlabel("env steps per policy [M]")
  ax.set_ylabel("held-out return - MPC alone (per episode)")
  ax.set_title(f"select split ({len(res['commands'])} commands x {res['episodes_per_command']} episodes); "
               f"star: kept (by {res.get('rule', 'return')})", fontsize=9)
  ax.legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def main(argv=None):
  args = parse_args(argv)
  run = pathlib.Path(args.run)
  if not run.is_dir():
    _err(f"--run {run} is not a folder")
  res = rate(run, args.values, args.episodes, args.last, args.episode_length, args.rule, args.refine,
             args.refine_episodes)
  (run / "select.json").write_text(json.dumps(res, indent=1) + "\n")
  plot(res, run / "select.png")
  if args.apply:
    apply(res)
  for m in res["members"]:
    b = m["snapshots"][m["best"]]
    print(f"{m['folder']}: best {b['env_steps']} env steps, {b['diff_vs_zero']:+.2f} over the MPC alone, survival "
          f"{b['survival']:.2f}, worst command {b['worst_survival']:.2f} (of {len(m['snapshots'])} snapshots)"
          f"{'; now policy.npz' if args.apply else ''}")
    if "refined" in m:
      r = m["refined"]["scores"][m["refined"]["candidates"].index(m["best"])]
      print(f"  refined over {len(m['refined']['candidates'])} on {args.refine_episodes} new episodes per command: "
            f"{r['diff_vs_zero']:+.2f}, survival {r['survival']:.2f}, worst command {r['worst_survival']:.2f}"
            f"{'' if m['best'] == m['first_best'] else ' (the first pass kept another)'}")
  print(f"wrote {run}/select.json, select.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
