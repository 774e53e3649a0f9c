"""What the paper's Section V experiments share (eval.lateral, eval.turning, eval.pushes, eval.slopes): the command
line (--policy / --mpc-only, --split, --episodes, --out), the envs and policies, one batched run of the MPC alone and
every policy on the same held-out episodes (eval.compare's runner, in eval.heldout), the statistics and the files
written.

Every experiment runs the zero residual (the MPC alone, `eval.heldout.ZERO`) and each policy of --policy (one file, or
every seed of a run folder, as eval.compare) in one jitted program on the same episodes (the same keys: each its own
initial stance, perturbed start and command onset, from --split's seed). With --mpc-only there is no policy: the MPC
alone of --mode runs by itself (what the experiments measure before any policy of theirs is trained).
"""

import datetime
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from eval import compare, episode_stats, heldout
from mjx_draco import env as env_mod
from mjx_draco import policy as pol
from mjx_draco import tasks
from mjx_draco.config import glue_negative_lists, make_out

ZERO = heldout.ZERO


def add_args(p, episodes: int, seconds: float | None):
  """The flags every experiment has (--seconds unless `seconds` is None: the experiment sets its episodes' length)."""
  p.add_argument("--policy", action="append", default=[],
                 help="policy.npz, or a run folder of seeds (its seed*/policy.npz); repeat or comma-separate")
  p.add_argument("--mpc-only", action="store_true", help="no policy: the MPC alone of --mode")
  p.add_argument("--mode", choices=tasks.MODES, default="high", help="with --mpc-only: high or low (default high)")
  p.add_argument("--episodes", type=int, default=episodes, help=f"distinct episodes per case (default {episodes})")
  if seconds is not None:
    p.add_argument("--seconds", type=float, default=seconds, help=f"episode length [s] (default {seconds:g})")
  p.add_argument("--split", choices=tuple(heldout.SPLITS), default="select",
                 help="held-out episodes: select (to choose on) or report (the numbers reported; default select)")
  p.add_argument("--seed", type=int, default=None, help="held-out seed, in place of --split's")
  p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples for the CIs (default 1000)")
  p.add_argument("--out", required=True, help="output folder")


def parse(p, argv, err, lists=("--commands",)):
  """Parsed and checked arguments; --out is created first, so that an unwritable one fails before anything runs."""
  args = p.parse_args(glue_negative_lists(argv, lists))
  args.argv = list(sys.argv[1:] if argv is None else argv)  # the result's command: what was parsed, in-process too
  make_out(args.out, err)
  if bool(args.policy) == bool(args.mpc_only):
    err("pass either --policy P (a policy.npz or a run folder of seeds) or --mpc-only")
  if args.episodes < 1:
    err("--episodes must be >= 1")
  sec = getattr(args, "seconds", 1.0)
  if not (sec > 0 and np.isfinite(sec)):
    err("--seconds must be a number > 0")
  if args.bootstrap < 100:
    err("--bootstrap must be >= 100")
  return args


def numbers(text: str, flag: str, err, positive: bool = False) -> list[float]:
  """'0.3,0.6' -> [0.3, 0.6], err(message) on anything else (or on a value <= 0 with `positive`)."""
  try:
    vals = [float(v) for v in text.split(",")]
  except ValueError:
    err(f"{flag} expects comma-separated numbers, got '{text}'")
  if not vals or not all(np.isfinite(vals)) or (positive and min(vals) <= 0):
    err(f"{flag} expects {'positive ' if positive else ''}finite numbers, got '{text}'")
  return vals


def steps_for(env, seconds: float) -> int:
  """RL steps that cover `seconds`: control steps at high frequency; at low, footsteps (each at least T_s), plus
  the initial balance."""
  if env.high:
    return int(np.ceil(seconds / env.dt_plan))
  return int(np.ceil(seconds / env.ctrl.cfg.t_s)) + 1


class Runs:
  """The env, the stacked policy parameters, their names and the action function of one experiment."""

  def __init__(self, args, task: str, err):
    if args.mpc_only:
      env = env_mod.make(task, mode=args.mode)
      self.env = env_mod.make(task, mode=args.mode, episode_length=steps_for(env, args.seconds))
      self.params, self.names, self.paths = jnp.zeros((1, 1), jnp.float32), [], []
      self.act = lambda params, obs: jnp.zeros(3, jnp.float32)  # never used: every episode is the MPC alone
      return
    self.paths = compare.policy_paths(args.policy)
    pols = compare._load(paths=self.paths, task=task)
    why = compare.cross_task_error(pols[0].task, task)
    if why:
      err(why)
    env, _ = heldout.make_envs(pols[0], task, "trained", 0, err)
    self.env, base = heldout.make_envs(pols[0], task, "trained", steps_for(env, args.seconds), err)
    if base is not self.env:
      err("these experiments compare residual policies with the MPC alone; an RL-only policy has no zero residual")
    self.params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[p.jax_params() for p in pols])
    self.names = compare.policy_names(pols, self.paths)
    self.act = pol.jax_apply

  def run(self, runner, keys, cmds, knobs=None, what: str = "eval") -> dict:
    """Every run (the MPC alone, then each policy) on the same episodes in one call of `runner`
    (eval.heldout.make_runner); {run name: (records, draws)}, host arrays."""
    js = [-1] + list(range(len(self.names)))
    B = len(keys)
    which = jnp.asarray(np.repeat(np.asarray(js, np.int32), B))
    args = [self.params, jnp.tile(keys, (len(js), 1)), jnp.asarray(np.tile(cmds, (len(js), 1)), jnp.float32), which]
    if knobs is not None:
      args.append(jnp.asarray(np.tile(knobs, (len(js), 1)), jnp.float32))
    mjx_draco.compat.warn_cpu_stall(B * len(js), what)
    t0 = time.time()
    print(f"{what}: {B} episodes x {len(js)} run(s) of {self.env.episode_length} steps (compiling first) ...",
          flush=True)
    rec, draws = jax.device_get(runner(*args))
    print(f"{what}: ran in {time.time() - t0:.0f} s", flush=True)
    out = {}
    for q, j in enumerate(js):
      sl = slice(q * B, (q + 1) * B)
      out[ZERO if j == -1 else self.names[j]] = ({k: v[sl] for k, v in rec.items()},
                                                 {k: v[sl] for k, v in draws.items()})
    return out


def keys_for(args, n: int):
  return jax.random.split(jax.random.PRNGKey(heldout.episode_seed(args)), n)


def mean_ci(x, n_boot: int, rng) -> dict:
  """{"mean", "ci"} of the finite values of x (None where there is none)."""
  x = np.asarray(x, np.float64)
  x = x[np.isfinite(x)]
  if len(x) == 0:
    return dict(mean=None, ci=[None, None], n=0)
  m, lo, hi = episode_stats.bootstrap_ci(x, n_boot, rng)
  return dict(mean=m, ci=[lo, hi], n=int(len(x)))


def across_seeds(values) -> dict | None:
  """A per-seed scalar (e.g. a frontier; None counts as 0) over the seeds: mean, 95 % t interval, the values."""
  if not values:
    return None
  v = np.array([0.0 if x is None else x for x in values], np.float64)
  m, lo, hi = episode_stats.seed_t_ci(v[:, None])
  return dict(mean=m, t_ci=[None if np.isnan(lo) else lo, None if np.isnan(hi) else hi], seeds=values)


def boot_frontier(groups: list, stat, n_boot: int, rng) -> list:
  """A 95 % percentile interval of `stat(groups)` (a number or None, counted as 0) over resamples of each group's
  episodes within the group (groups: one array of per-episode rows per grid point)."""
  vals = []
  for _ in range(n_boot):
    v = stat([g[rng.integers(0, len(g), len(g))] for g in groups])
    vals.append(0.0 if v is None else v)
  return [float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))]


def meta(args, runs: Runs, experiment: str) -> dict:
  """What every result file records: the experiment, the runs, the episodes, the card and the date."""
  return dict(experiment=experiment, names=runs.names, policies=[str(p) for p in runs.paths],
              mode=runs.env.cfg.mode, task=runs.env.task.name, split=args.split, seed=heldout.episode_seed(args),
              episodes=args.episodes, seconds=args.seconds, episode_steps=runs.env.episode_length,
              card=jax.devices()[0].device_kind, date=datetime.date.today().isoformat(),
              command="python -m eval." + experiment + " " + " ".join(getattr(args, "argv", sys.argv[1:])))


def write(out, stem: str, res: dict, md: str, plot, table: bool = True) -> None:
  """<stem>.json, <stem>.png (plot(res, plt) -> the figure) and (with `table`) the markdown table <stem>.md in
  `out`; prints the table."""
  out = pathlib.Path(out)
  (out / f"{stem}.json").write_text(json.dumps(res, indent=1, default=_plain) + "\n")
  if table:
    (out / f"{stem}.md").write_text(md)
  import matplotlib  # pylint: disable=import-outside-toplevel

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

  fig = plot(res, plt)
  fig.tight_layout()
  fig.savefig(out / f"{stem}.png", dpi=100)
  plt.close(fig)
  print(md)
  print(f"wrote {out}/{stem}.json{f', {stem}.md' if table else ''}, {stem}.png")


def _plain(x):
  if isinstance(x, np.generic):
    return x.item()
  if isinstance(x, np.ndarray):
    return x.tolist()
  raise TypeError(f"not JSON: {type(x)}")


def fmt(d, digits: int = 2) -> str:
  """{"mean", "ci"} -> '0.83 [0.80, 0.85]' ('–' for None)."""
  if d is None or d.get("mean") is None:
    return "–"
  ci = d.get("ci") or d.get("t_ci") or [None, None]
  tail = "" if ci[0] is None else f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
  return f"{d['mean']:.{digits}f}{tail}"


def label(name: str) -> str:
  return "MPC alone" if name == ZERO else f"MPC+RL {name}"
