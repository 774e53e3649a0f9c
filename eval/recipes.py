"""Two training recipes on the same held-out episodes: recipe A's seeds against recipe B's, paired by episode.

  python -m eval.compare --policy runs/onlaw3 --out out/onlaw3
  python -m eval.compare --policy runs/plain3 --out out/plain3          # the same --seed, --commands, --episodes
  python -m eval.recipes out/onlaw3 out/plain3 --out out/onlaw3_vs_plain3
  python -m eval.recipes out/levers:policy1 out/onlaw3:policy0 --out out/lever1_vs_seed0   # chosen policies

Each argument is an eval.compare output folder (compare.json and episodes.npz), optionally followed by
`:NAME[,NAME...]` to take only those of its policies (compare.json's "names", e.g. policy0) as the recipe's seeds,
so one evaluation of several one-seed recipes can be paired policy against policy. Both evaluations must have run the
same episodes: the same task, held-out seed, commands, episodes per command, episode length and pushes; the MPC
alone (the zero residual) ran in both, and how far its returns differ between the two folders is reported (another
batch size can move an episode that sits on the edge of a fall by float rounding; it is a diagnostic, not a gate).

Per command and over all commands it reports the mean return of each recipe (the mean over its seeds) and the
difference A - B with a bootstrap 95 % CI that resamples A's seeds, B's seeds (independently: seed i of A has
nothing to do with seed i of B) and the episodes (once, for both: they are the same episodes); survival of each
recipe over its seeds; and each recipe's survival frontier. Writes recipes.json, recipes.md and recipes.png.
"""

import argparse
import json
import pathlib
import sys

import numpy as np

from eval.compare_report import fmt_ci, fmt_frontier
from eval.episode_stats import SURVIVAL_OK, frontier
from eval.heldout import LAW, ZERO
from mjx_draco.config import make_out

MATCH = ("task", "mode", "seed", "episodes_per_command", "episode_length", "pushes", "component")


def _err(msg):
  raise SystemExit(f"eval.recipes: {msg}")


def load(arg) -> tuple[dict, dict]:
  """An eval.compare output folder, optionally FOLDER:NAME[,NAME...] to keep only those policies ->
  (compare.json with "names" the kept policies, {run: {field: array}} with 'command' at the top)."""
  folder, keep = pathlib.Path(arg), None
  if not folder.exists() and ":" in str(arg):
    head, sel = str(arg).rsplit(":", 1)
    folder, keep = pathlib.Path(head), [n for n in sel.split(",") if n]
  js, npz = folder / "compare.json", folder / "episodes.npz"
  for f in (js, npz):
    if not f.exists():
      _err(f"{folder} has no {f.name}: give an eval.compare --out folder (one written since eval.compare saves "
           "episodes.npz)")
  res = json.loads(js.read_text())
  per = {}
  with np.load(npz) as z:
    for k in z.files:
      if "/" in k:
        run, field = k.split("/", 1)
        per.setdefault(run, {})[field] = z[k]
    per["command"] = z["command"]
  if keep is not None:
    bad = [n for n in keep if n not in res["names"]]
    if bad or not keep:
      _err(f"{arg}: {folder} has no policy {', '.join(bad) or '(none named)'}; its policies are "
           f"{', '.join(res['names'])}")
    res = dict(res, names=keep)
  return res, per


def recipe_ci(a, b, n_boot: int, rng) -> tuple:
  """(mean, lo, hi) of mean(a) - mean(b) for a (seeds_a, episodes) and b (seeds_b, episodes) on the same
  episodes: each resample draws seeds of a, seeds of b, and one set of episodes shared by both."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  n = a.shape[1]
  if b.shape[1] != n:
    raise ValueError(f"the recipes ran {n} and {b.shape[1]} episodes")
  sa = rng.integers(0, len(a), (n_boot, len(a)))
  sb = rng.integers(0, len(b), (n_boot, len(b)))
  e = rng.integers(0, n, (n_boot, n))
  ma = a[sa[:, :, None], e[:, None, :]].mean((1, 2))
  mb = b[sb[:, :, None], e[:, None, :]].mean((1, 2))
  d = ma - mb
  return float(a.mean() - b.mean()), float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))


def combine(res_a, per_a, res_b, per_b, n_boot: int = 2000, seed: int = 0, names=("A", "B")) -> dict:
  """The comparison of two eval.compare results (see the module docstring) -> recipes.json's dict."""
  for k in MATCH:
    if res_a.get(k) != res_b.get(k):
      _err(f"the evaluations differ in {k} ({res_a.get(k)} vs {res_b.get(k)}): run eval.compare with the same "
           "settings for both recipes")
  values = [r["command"] for r in res_a["rows"]]
  if values != [r["command"] for r in res_b["rows"]] or not np.array_equal(per_a["command"], per_b["command"]):
    _err(f"the evaluations ran other commands ({values} vs {[r['command'] for r in res_b['rows']]})")
  n = res_a["episodes_per_command"]
  rng = np.random.default_rng(seed)
  mpc_gap = np.abs(per_a[ZERO]["return"] - per_b[ZERO]["return"])
  seeds = [np.stack([per[s]["return"] for s in res["names"]]) for res, per in ((res_a, per_a), (res_b, per_b))]
  alive = [np.stack([per[s]["survived"] for s in res["names"]]).astype(float)
           for res, per in ((res_a, per_a), (res_b, per_b))]
  rows = []
  for c, v in enumerate(values):
    sl = slice(c * n, (c + 1) * n)
    m, lo, hi = recipe_ci(seeds[0][:, sl], seeds[1][:, sl], n_boot, rng)
    row = dict(command=v, diff=dict(mean=m, ci=[lo, hi]), mpc_return=float(per_a[ZERO]["return"][sl].mean()),
               mpc_survival=float(per_a[ZERO]["survived"][sl].mean()))
    for name, r, s in zip(names, seeds, alive):
      row[name] = dict(mean_return=float(r[:, sl].mean()), survival=float(s[:, sl].mean()),
                       survival_min_seed=float(s[:, sl].mean(1).min()))
    rows.append(row)
  m, lo, hi = recipe_ci(seeds[0], seeds[1], n_boot, rng)
  overall = dict(diff=dict(mean=m, ci=[lo, hi]))
  for name, r, s in zip(names, seeds, alive):
    overall[name] = dict(mean_return=float(r.mean()), survival=float(s.mean()),
                         frontier=frontier(values, [row[name]["survival"] for row in rows]),
                         frontier_min_seed=frontier(values, [row[name]["survival_min_seed"] for row in rows]))
  overall["mpc"] = dict(mean_return=float(per_a[ZERO]["return"].mean()),
                        max_return_gap=float(mpc_gap.max()), episodes_apart=int((mpc_gap > 1e-3).sum()))
  laws = {name: res.get("residual_law") for name, res in zip(names, (res_a, res_b))}
  return dict(names=list(names), seeds={name: res["names"] for name, res in zip(names, (res_a, res_b))},
              residual_law=laws, law_alone={name: LAW in res["overall"] for name, res in zip(names, (res_a, res_b))},
              **{k: res_a[k] for k in MATCH}, unit=res_a["unit"], rows=rows, overall=overall, bootstrap=n_boot)


def markdown(res) -> str:
  a, b = res["names"]
  ci, fr = fmt_ci, fmt_frontier
  law = lambda n: (f" (on the law {','.join(f'{x:g}' for x in res['residual_law'][n])})"  # noqa: E731
                   if res["residual_law"][n] else "")
  o = res["overall"]
  lines = [f"Recipe {a}{law(a)}: seeds {', '.join(res['seeds'][a])}; recipe {b}{law(b)}: seeds "
           f"{', '.join(res['seeds'][b])}. Task {res['task']}, {res['episodes_per_command']} held-out episodes per "
           f"command (seed {res['seed']}), the same episodes for both. Return difference {a} - {b}: mean over seeds, "
           f"bootstrap 95 % CI (seeds of each recipe and the shared episodes resampled). Survival: over seeds and "
           f"episodes (min seed: the worst seed's).",
           "", f"| {res['component']} | MPC return | MPC survival | {a} return | {b} return | {a} - {b} | "
           f"{a} survival (min seed) | {b} survival (min seed) |", "|---" * 8 + "|"]
  for r in res["rows"]:
    lines.append(f"| {r['command']:+.2f} | {r['mpc_return']:.1f} | {r['mpc_survival']:.2f} | "
                 f"{r[a]['mean_return']:.1f} | {r[b]['mean_return']:.1f} | {ci(r['diff'])} | "
                 f"{r[a]['survival']:.2f} ({r[a]['survival_min_seed']:.2f}) | "
                 f"{r[b]['survival']:.2f} ({r[b]['survival_min_seed']:.2f}) |")
  lines += ["", f"All commands: {a} - {b} {ci(o['diff'])}; {a} mean return {o[a]['mean_return']:.1f}, survival "
            f"{o[a]['survival']:.2f}, frontier ({SURVIVAL_OK:.0%}) {fr(o[a]['frontier'])} (every seed: "
            f"{fr(o[a]['frontier_min_seed'])}); {b} mean return {o[b]['mean_return']:.1f}, survival "
            f"{o[b]['survival']:.2f}, frontier {fr(o[b]['frontier'])} (every seed: {fr(o[b]['frontier_min_seed'])}).",
            f"The MPC alone in the two evaluations: {o['mpc']['episodes_apart']} episodes apart by more than 1e-3 "
            f"(largest return gap {o['mpc']['max_return_gap']:.3g})."]
  return "\n".join(lines) + "\n"


def plot(res, path):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  a, b = res["names"]
  x = np.array([r["command"] for r in res["rows"]])
  fig, ax = plt.subplots(1, 2, figsize=(11, 4))
  ax[0].plot(x, [r["mpc_survival"] for r in res["rows"]], "o-", color="k", ms=3, label="MPC alone")
  for i, n in enumerate((a, b)):
    ax[0].plot(x, [r[n]["survival"] for r in res["rows"]], "o-", color=f"C{i}", ms=3, label=f"{n} (seeds)")
    ax[0].plot(x, [r[n]["survival_min_seed"] for r in res["rows"]], ":", color=f"C{i}", lw=1,
               label=f"{n} (worst seed)")
  ax[0].axhline(SURVIVAL_OK, color="grey", ls=":", lw=1)
  d = np.array([r["diff"]["mean"] for r in res["rows"]])
  lo = np.array([r["diff"]["ci"][0] for r in res["rows"]])
  hi = np.array([r["diff"]["ci"][1] for r in res["rows"]])
  ax[1].errorbar(x, d, yerr=[d - lo, hi - d], fmt="o-", ms=3, capsize=2, color="C2")
  ax[1].axhline(0.0, color="k", lw=1)
  for axis, lab in zip(ax, ("survival", f"return {a} - {b} (95 % CI)")):
    axis.set_xlabel(f"command {res['component']} [{res['unit']}]")
    axis.set_ylabel(lab)
    axis.grid(alpha=0.3)
  ax[0].legend(fontsize=8)
  fig.suptitle(f"{a} vs {b}: {res['episodes_per_command']} shared held-out episodes per command", fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("a", help="eval.compare --out folder of recipe A [:NAME,... its policies to take]")
  p.add_argument("b", help="eval.compare --out folder of recipe B (the same episodes) [:NAME,...]")
  p.add_argument("--out", required=True, help="output folder")
  p.add_argument("--names", default=None, help="A,B: the recipes' names (default: the folders' names, or A and B)")
  p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
  args = p.parse_args(argv)
  if args.bootstrap < 1:
    p.error(f"--bootstrap must be >= 1, got {args.bootstrap}")
  names = args.names.split(",") if args.names else [pathlib.Path(f).resolve().name for f in (args.a, args.b)]
  if not args.names and names[0] == names[1]:  # two folders of one name
    names = ["A", "B"]
  if len(names) != 2 or names[0] == names[1] or not all(names):
    p.error(f"--names expects two distinct names A,B, got {args.names or ','.join(names)}")
  args.names = tuple(names)
  return args


def main(argv=None):
  args = parse_args(argv)
  (res_a, per_a), (res_b, per_b) = load(args.a), load(args.b)
  res = combine(res_a, per_a, res_b, per_b, args.bootstrap, names=args.names)
  out = make_out(args.out, _err)
  (out / "recipes.json").write_text(json.dumps(res, indent=1) + "\n")
  md = markdown(res)
  (out / "recipes.md").write_text(md)
  plot(res, out / "recipes.png")
  print(md)
  print(f"wrote {out}/recipes.json, recipes.md and recipes.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
