"""Held-out comparison: trained residual policies (one or several seeds) vs the zero residual (MPC only).

  python -m eval.compare --policy runs/fwd/policy.npz --episodes 32 --out out/compare_fwd
  python -m eval.compare --policy runs/pop --out out/compare_pop      # every runs/pop/seed*/policy.npz

Every episode is distinct: each draws its initial stance, its initial-state perturbation (base velocity,
yaw rate, upper-body joint angles; the task's `init_*`), the command onset (zero command until a time in
the task's `cmd_onset`) and, with --pushes, a push schedule, all from held-out keys (--seed). The
command is then held at each of --commands (default, by task: forward and no-mpc -0.9 ... 0.9 m/s in
steps of 0.1; lateral +-0.3/0.6 m/s; turning +-0.6/1.27 rad/s; push and slope -0.3 ... 0.3 m/s).
Every policy and the zero residual run the same episodes (same keys), so differences are paired.

Per command it reports, for each policy and the zero residual:
  * mean episode return with a bootstrap 95 % CI over episodes, and the paired difference to the zero
    residual with its CI (with several seeds also pooled: seeds, then episodes, resampled);
  * survival (no termination within the episode; the env's own termination rule), also per initial
    stance;
  * speed tracking as the command defines it: the command is the end-of-step speed L_y / (m z_H)
    (forward) or -L_x^offset / (m z_H) (lateral), so the error is |mean of the measured L / (m z_H) at
    the leg switches - command|, over switches from 1 s after the onset until a fall (turning: the
    heading's mean rate);
and the survival frontier: the largest forward and backward |command| up to which every command of the
grid (0 included) keeps survival >= 95 %. Writes compare.json, compare.md and compare.png in --out, and
episodes.npz (every episode's numbers), from which `python -m eval.recipes` pairs two recipes evaluated on the
same episodes.
"""

import argparse
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from eval import rollout
from eval.compare_report import fmt_ci, fmt_frontier, markdown, plot, save, seeds_table  # noqa: F401  (re-exported)
from eval.episode_stats import (  # noqa: F401  (re-exported)
  SETTLE_S,
  SURVIVAL_OK,
  bootstrap_ci,
  episode_metrics,
  frontier,
  pooled_ci,
  seed_t_ci,
  summary,
  tracking_rms,
)
from eval.heldout import (  # noqa: F401  (re-exported)
  COMPONENT,
  LAW,
  PHYSICS,
  SOLVER_KEYS,
  SPLITS,
  ZERO,
  _hold,
  dynamics,
  episode_seed,
  make_envs,
  make_runner,
)
from eval.heldout import error as _err
from mjx_draco import policy as pol
from mjx_draco import tasks
from mjx_draco.config import glue_negative_lists, make_out

# Where the pieces live: the episodes in eval.heldout, the statistics in eval.episode_stats, the files in
# eval.compare_report; every name eval.compare had stays importable from here (tests/test_train.py uses some).
_summary = summary

def _grid(top: float) -> list:
  """-top ... top in steps of 0.1."""
  return [round(v, 2) for v in np.arange(-top, top + 1e-4, 0.1)]


_GRID = _grid(0.9)
DEFAULT_COMMANDS = {
    "forward": _GRID,
    "forward-changing": _GRID,
    "no-mpc": _GRID,
    "forward-wide": _grid(1.2),
    "push": [-0.3, 0.0, 0.3],
    "slope": [-0.3, 0.0, 0.3],
    "lateral": [-0.6, -0.3, 0.3, 0.6],
    "turning": [-1.27, -0.6, 0.6, 1.27],
    "lateral-wide": [-1.0, -0.83, -0.6, -0.3, 0.3, 0.6, 0.83, 1.0],
    "turning-fast": [-2.5, -1.9, -1.27, -0.6, 0.6, 1.27, 1.9, 2.5],
    "slope-steep": [-0.3, 0.0, 0.3],
}
# per episode (episodes.npz)
EPISODE_FIELDS = ("return", "survived", "tracking_error", "stance", "tracking_bias", "tracking_rms")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--policy", required=True, action="append",
                 help="policy.npz written by train.ppo, or a run folder of --seeds (its seed*/policy.npz); "
                      "repeat or comma-separate for several seeds of one recipe")
  p.add_argument("--episodes", type=int, default=32, help="distinct episodes per command (default 32)")
  p.add_argument("--out", required=True)
  p.add_argument("--commands", default=None, help="comma-separated commanded values of the task's component")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps (0: the env's, 1120 high / 35 low)")
  p.add_argument("--split", choices=tuple(SPLITS), default="select",
                 help=f"which held-out episodes: 'select' (seed {SPLITS['select']}) to choose recipes and checkpoints "
                      f"on, 'report' (seed {SPLITS['report']}) for the numbers reported (default select)")
  p.add_argument("--seed", type=int, default=None, help="held-out seed, in place of --split's (training draws "
                 "from keys of its --seed)")
  p.add_argument("--task", default=None,
                 help="evaluate on this task (default: the policies'); it must command the same component with the "
                      "same prior, e.g. forward for a forward-changing policy")
  p.add_argument("--pushes", action="store_true", help="also push the torso (the push task's schedule)")
  p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples for the CIs (default 2000)")
  p.add_argument("--physics", choices=PHYSICS, default="trained",
                 help="MJX solver settings: 'trained', those each policy was trained with (train.apg's one Newton "
                      "iteration; the zero residual runs in the same); 'model', the model's own (what train.ppo "
                      "trains in), so policies trained in other solver settings run the same physics and their "
                      "evaluations pair with eval.recipes (default trained)")
  args = p.parse_args(glue_negative_lists(argv))
  if args.episodes < 1:
    _err("--episodes must be >= 1")
  if args.episode_length < 0:
    _err("--episode-length must be >= 0")
  if args.bootstrap < 100:
    _err("--bootstrap must be >= 100")
  try:  # before anything is built: a bad list costs nothing
    args.command_values = parse_commands(args.commands) if args.commands else None
  except ValueError as e:
    _err(str(e))
  try:  # checked, not created: the folder is made once there are results to write in it
    rollout.check_writable("--out", args.out, folder=True)
  except SystemExit as e:
    _err(str(e))
  return args


def policy_paths(specs) -> list:
  """--policy values -> policy files (a folder gives its policy.npz or its seed*/policy.npz)."""
  paths = []
  for spec in specs:
    for item in (s for s in spec.split(",") if s):
      p = pathlib.Path(item)
      if p.is_dir():
        found = sorted(p.glob("seed*/policy.npz"), key=lambda q: q.parent.name) or sorted(p.glob("policy.npz"))
        if not found:
          _err(f"{p} holds no policy.npz (nor seed*/policy.npz)")
        paths += found
      else:
        paths.append(p)
  return paths


def _load(paths, task=None, physics="trained"):
  """The policies; with `task` (eval.compare --task) they may come from several tasks that `task` can stand for."""
  pols = []
  for p in paths:
    try:
      pols.append(pol.load_policy(p))
    except (FileNotFoundError, ValueError) as e:
      _err(str(e))
  first = pols[0]
  for p, path in zip(pols[1:], paths[1:]):
    same_task = p.task == first.task or (task is not None and cross_task_error(p.task, task) is None)
    if not same_task or (p.mode, p.obs_layout) != (first.mode, first.obs_layout):
      _err(f"{path} is a policy of task {p.task} / mode {p.mode}, {paths[0]} of {first.task} / {first.mode} "
           "(or their observation layouts differ): compare seeds of one recipe (policies of tasks of one command, "
           "e.g. forward and forward-changing, together with --task)")
    if dynamics(p.env_config, physics) != dynamics(first.env_config, physics):
      _err(f"{path} was trained with other dynamics than {paths[0]} (controller, MJX solver, scripted law or action "
           "components): compare seeds of one recipe, and recipe against recipe with eval.recipes")
  return pols


def cross_task_error(trained: str, task: str) -> str | None:
  """Why a policy of task `trained` cannot be evaluated on `task` (None when it can): only tasks that command the
  same component with the same prior, e.g. a forward-changing policy on forward (eval.compare holds one command
  per episode, so the two differ only in what training drew)."""
  try:
    a, b = tasks.get_task(trained), tasks.get_task(task)
  except ValueError as e:
    return str(e)
  if a.prior != b.prior or COMPONENT.get(trained, 0) != COMPONENT.get(task, 0):
    return (f"task mismatch: the policy was trained on '{trained}', --task is '{task}' (another commanded "
            "component or prior; --task may only name a task of the same command, e.g. forward for a "
            "forward-changing policy)")
  return None


def parse_commands(text: str) -> list[float]:
  """--commands '0.3,0.6' -> [0.3, 0.6]; ValueError naming the flag on anything else."""
  try:
    return [float(v) for v in text.split(",")]
  except ValueError:
    raise ValueError(f"--commands expects comma-separated numbers, got '{text}'") from None


def compare(args):
  paths = policy_paths(args.policy)
  pols = _load(paths, args.task, args.physics)
  p0 = pols[0]
  task = args.task or p0.task
  why = cross_task_error(p0.task, task)
  if why:
    _err(why)
  env, base_env = make_envs(p0, task, args.physics, args.episode_length, _err)
  values = getattr(args, "command_values", None)  # parse_args' (a namespace made elsewhere: parsed here)
  if values is None:
    values = parse_commands(args.commands) if args.commands else DEFAULT_COMMANDS.get(task, [0.0])
  params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[p.jax_params() for p in pols])
  names = policy_names(pols, paths)
  law = bool(env.cfg.residual_law)  # trained on a scripted law: the law alone runs too
  res = evaluate(env, base_env, params, names, values, args.episodes, episode_seed(args), args.pushes,
                 args.bootstrap, law_alone=law)
  if law:
    res["residual_law"] = list(env.cfg.residual_law)
  return dict(policies=[str(p) for p in paths], **res, physics=args.physics, trained_tasks=[p.task for p in pols],
              trained_env_steps=[p.meta.get("extra", {}).get("env_steps") for p in pols])


def evaluate(env, base_env, params, names, values, episodes: int, seed: int, pushes: bool, n_boot: int,
             act=pol.jax_apply, law_alone: bool = False) -> dict:
  """Runs len(names) residual policies `act(params_i, obs) -> action` (params stacked on a leading axis) and
  the zero residual (on `base_env`, the MPC-prior env; the MPC alone) on the same `episodes` held-out episodes
  per command of `values`, and with `law_alone` the env's scripted law without a policy (LAW, which the
  policies are also paired with: `diff_vs_law`); returns the rows, the overall summary and the run's settings
  (compare.json without the paths)."""
  task = env.task.name
  comp = COMPONENT.get(task, 0)
  n, n_pol = episodes, len(names)
  cmds = np.zeros((len(values) * n, 3), np.float32)
  cmds[:, comp] = np.repeat(values, n)
  keys = jax.random.split(jax.random.PRNGKey(seed), len(values) * n)  # the same episodes for every run
  steps = env.episode_length
  t0 = time.time()
  B = len(cmds)
  runs = {}
  js = ([-2] if law_alone else []) + list(range(-1, n_pol))
  mjx_draco.compat.warn_cpu_stall(B * (len(js) if base_env is env else 1), "eval.compare")
  if base_env is env:  # one batch: (the law alone,) the zero residual, then each policy, on the same keys
    which = np.repeat(np.asarray(js), B).astype(np.int32)
    rec, draws = make_runner(env, steps, pushes, act)(params, jnp.tile(keys, (len(js), 1)),
                                                      jnp.asarray(np.tile(cmds, (len(js), 1))), jnp.asarray(which))
    rec, draws = jax.device_get((rec, draws))
    for q, j in enumerate(js):
      sl = slice(q * B, (q + 1) * B)
      runs[j] = ({k: v[sl] for k, v in rec.items()}, {k: v[sl] for k, v in draws.items()})
  else:
    for j, e in [(j, base_env if j == -1 else env) for j in js]:
      rec, draws = make_runner(e, steps, pushes, act)(params, keys, jnp.asarray(cmds), jnp.full(B, j, jnp.int32))
      runs[j] = jax.device_get((rec, draws))
  mzh = env.ap.mzh
  per = {}
  for j, (rec, draws) in runs.items():
    r, surv, bias = episode_metrics(rec, draws, cmds, comp, mzh, signed=True)
    rms = tracking_rms(rec, draws, cmds, comp, mzh)
    per[j] = (r, surv, np.abs(bias), np.asarray(draws["stance"]), bias, rms)  # as EPISODE_FIELDS
  rng = np.random.default_rng(seed)
  names = {**({-2: LAW} if law_alone else {}), -1: ZERO, **dict(enumerate(names))}
  refs = {"diff_vs_zero": -1, **({"diff_vs_law": -2} if law_alone else {})}  # paired differences: to what
  paired = lambda j: [(key, ref) for key, ref in refs.items() if j != -1 and ref != j]  # noqa: E731  (of run j)
  rows = []
  for c, v in enumerate(values):
    sl = slice(c * n, (c + 1) * n)
    row = dict(command=v)
    for j, name in names.items():
      r, surv, err, stance, bias, rms = (x[sl] for x in per[j])
      row[name] = summary(r, surv, err, stance, n_boot, rng, bias, rms)
      for key, ref in paired(j):
        m, lo, hi = bootstrap_ci(r - per[ref][0][sl], n_boot, rng)
        row[name][key] = dict(mean=m, ci=[lo, hi])
    row["seeds"] = dict(mean_return=float(np.mean([per[j][0][sl].mean() for j in range(n_pol)])),
                        survival=float(np.mean([per[j][1][sl].mean() for j in range(n_pol)])))
    for key, ref in refs.items():
      d = np.stack([per[j][0][sl] - per[ref][0][sl] for j in range(n_pol)])
      m, lo, hi = pooled_ci(d, n_boot, rng)
      row["seeds"][key] = dict(mean=m, ci=[lo, hi], t_ci=list(seed_t_ci(d)[1:]))
    rows.append(row)
  overall = {}
  for j in [k for k in names if k != -1]:
    overall[names[j]] = dict(mean_return=float(per[j][0].mean()), survival=float(per[j][1].mean()),
                             frontier=frontier(values, [r[names[j]]["survival"] for r in rows]))
    for key, ref in paired(j):
      m, lo, hi = bootstrap_ci(per[j][0] - per[ref][0], n_boot, rng)
      overall[names[j]][key] = dict(mean=m, ci=[lo, hi])
  overall[ZERO] = dict(mean_return=float(per[-1][0].mean()), survival=float(per[-1][1].mean()),
                       frontier=frontier(values, [r[ZERO]["survival"] for r in rows]))
  overall["seeds"] = dict(n=n_pol)
  for key, ref in refs.items():
    d = np.stack([per[j][0] - per[ref][0] for j in range(n_pol)])
    m, lo, hi = pooled_ci(d, n_boot, rng, strata=len(values))
    overall["seeds"][key] = dict(mean=m, ci=[lo, hi], t_ci=list(seed_t_ci(d)[1:]), stratified=True)
  unit = {0: "m/s", 1: "m/s", 2: "rad/s"}[comp]
  per_episode = {names[j]: dict(zip(EPISODE_FIELDS, x)) for j, x in per.items()}  # for eval.recipes: episodes.npz
  return dict(names=[names[i] for i in range(n_pol)], task=task, mode=env.cfg.mode, episodes_per_command=n,
              episode_length=steps, seed=seed, pushes=bool(pushes), component=["vx", "vy", "yaw_rate"][comp],
              unit=unit, rows=rows, overall=overall, wall_s=round(time.time() - t0, 1),
              per_episode=dict(per_episode, command=cmds[:, comp]))


def _name(p, path, i: int, n: int) -> str:
  """seed<S> for a policy of a --seeds run folder, else "policy" (one) or "policy<i>" (several)."""
  run = p.meta.get("extra", {}).get("run") or ""
  for part in (pathlib.Path(path).parent.name, pathlib.Path(run).name):
    if part.startswith("seed") and part[4:].isdigit():
      return part
  return "policy" if n == 1 else f"policy{i}"


def policy_names(pols, paths) -> list[str]:
  """One distinct name per policy: seed<S> when every policy has its own seed folder, else policy<i> for all
  (two run folders' seed0 would otherwise share a name, and the results keyed by it would overwrite each other)."""
  n = len(pols)
  names = [_name(pols[i], paths[i], i, n) for i in range(n)]
  if len(set(names)) < n:
    names = [f"policy{i}" for i in range(n)]
  return names


def main(argv=None):
  args = parse_args(argv)
  res = compare(args)  # --out was checked by parse_args; made now, so that an error leaves no folder behind
  out = make_out(args.out, _err)
  save(out, res)
  md = markdown(res)
  (out / "compare.md").write_text(md)
  plot(res, out / "compare.png")
  print(md)
  print(f"wrote {out}/compare.json, compare.md, compare.png and episodes.npz")
  return 0


if __name__ == "__main__":
  sys.exit(main())
