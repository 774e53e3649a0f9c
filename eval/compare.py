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
import dataclasses
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from eval import rollout
from mjx_draco import controller, geometry, tasks
from mjx_draco import env as env_mod
from mjx_draco import policy as pol
from mjx_draco.config import glue_negative_lists, make_out

_GRID = [round(v, 2) for v in np.arange(-0.9, 0.9001, 0.1)]
DEFAULT_COMMANDS = {
    "forward": _GRID,
    "forward-changing": _GRID,
    "no-mpc": _GRID,
    "push": [-0.3, 0.0, 0.3],
    "slope": [-0.3, 0.0, 0.3],
    "lateral": [-0.6, -0.3, 0.3, 0.6],
    "turning": [-1.27, -0.6, 0.6, 1.27],
}
COMPONENT = {"lateral": 1, "turning": 2}  # index of the commanded component (default vx)
SETTLE_S = 1.0  # tracking is measured from this long after the command onset
SURVIVAL_OK = 0.95
ZERO = "zero_residual"
# per episode (episodes.npz)
EPISODE_FIELDS = ("return", "survived", "tracking_error", "stance", "tracking_bias", "tracking_rms")
SPLITS = {"select": 10_000, "report": 20_000}  # held-out episode seeds: choose on one, report on the other
LAW = "law_alone"  # the scripted law a policy was trained on top of (train.ppo --residual-law), without the policy


def _err(msg):
  raise SystemExit(f"eval.compare: error: {msg}")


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


PHYSICS = ("trained", "model")
SOLVER_KEYS = ("solver_iterations", "solver_ls_iterations", "differentiable")


def dynamics(env_config: dict, physics: str = "trained") -> dict:
  """env.make overrides for a policy's exported env config: env.dynamics_overrides, without its MJX solver settings
  for physics 'model' (the model's own solver) and with the WBC's default kernel for its matrix products (the
  differentiable env records 'dot', since the Pallas kernel has no reverse-mode rule: the same product)."""
  over = env_mod.dynamics_overrides(env_config)
  if physics == "model":
    over = {k: v for k, v in over.items() if k not in SOLVER_KEYS}
    c = over.get("ctrl_cfg")
    if c is not None:
      kernel = controller.ControllerConfig().wbc_cfg.matvec
      over["ctrl_cfg"] = dataclasses.replace(c, wbc_cfg=dataclasses.replace(c.wbc_cfg, matvec=kernel))
  return over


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


def _hold(env, state, cmd, t_on):
  """Zero command until t_on (inf: never), then `cmd` (3,) for the rest of the episode; no command changes."""
  spec = dict(state.info["spec"], lo=cmd, hi=cmd, levels=jnp.int32(0), gap=jnp.full(2, jnp.inf, jnp.float32))
  delayed = t_on > 0.0
  info = dict(state.info, spec=spec, cmd=jnp.where(delayed, 0.0, cmd), cmd_t=jnp.where(delayed, t_on, jnp.inf))
  obs = env.observation(env.measure(env.model(info["pitch"]), state.pipeline_state, info["ctrl"], info["cmd"]))
  return state.replace(info=info, obs=obs)


def parse_commands(text: str) -> list[float]:
  """--commands '0.3,0.6' -> [0.3, 0.6]; ValueError naming the flag on anything else."""
  try:
    return [float(v) for v in text.split(",")]
  except ValueError:
    raise ValueError(f"--commands expects comma-separated numbers, got '{text}'") from None


def make_runner(env, n_steps, pushes: bool, act=pol.jax_apply, terms: bool = False, prepare=None, after=None):
  """jitted (stacked policy params (P, ...), keys (B,), cmds (B, 3), which (B,): policy index, -1 for the
  zero residual (the MPC alone) or -2 for the env's scripted law alone) -> per-step records (B, n_steps) and
  per-episode draws. act(params, obs) -> action. With `terms`, the records also hold every reward term
  (`reward/<term>`, zero after a fall) and the action taken (`action`).

  An experiment's own episode (eval.pushes, eval.slopes) comes through two hooks, and the jitted function then takes
  a fifth argument, knobs (B, K) float32, one row per episode: prepare(state, key, knob) -> state, after the reset
  (and --pushes' schedule) and before the command is held (e.g. another floor); after(prev, next, knob) -> (next,
  extra records), after every env step (e.g. the next push of a schedule)."""
  lay = env.obs_layout
  i_lx, i_ly = lay.index("L_x"), lay.index("L_y")
  idx = env.idx

  def one(params, key, cmd, which, knob=None):
    k_reset, k_on = jax.random.split(key)
    st = env.reset(k_reset)
    if pushes:
      spec = dict(st.info["spec"], push=jnp.float32(1.0))
      st = st.replace(info=dict(st.info, spec=spec, **env._draw_push(jax.random.fold_in(key, 7),
                                                                     jnp.float32(env.ctrl.cfg.balance_time), spec)))
    if prepare is not None:
      st = prepare(st, jax.random.fold_in(key, 11), knob)
    onset = st.info["spec"]["onset"]
    t_on = jax.random.uniform(k_on, (), jnp.float32, onset[0], onset[1])
    st = _hold(env, st, cmd, t_on)
    st = env.with_law(st, which != -1)  # the zero residual is the MPC alone: a policy's scripted law is off too
    mine = jax.tree_util.tree_map(lambda x: x[jnp.maximum(which, 0)], params)

    def body(carry, _):
      st, alive = carry
      a = jnp.where(which >= 0, act(mine, st.obs), 0.0)
      nxt = env.step(st, a)
      extra = {}
      if after is not None:
        nxt, extra = after(st, nxt, knob)
      d = nxt.pipeline_state
      alive_new = alive & (nxt.done == 0)
      rec = dict(r=jnp.where(alive, nxt.reward, 0.0), alive=alive_new, switch=nxt.metrics["switch"] > 0,
                 lx=nxt.obs[i_lx], ly=nxt.obs[i_ly], yaw=geometry.heading(d.site_xmat[idx.torso_site].reshape(3, 3)),
                 t=d.time)
      if terms:
        rec.update({k: jnp.where(alive, v, 0.0) for k, v in nxt.metrics.items() if k.startswith("reward/")})
        rec["action"] = a
      rec.update(extra)
      return (nxt, alive_new), rec

    _, rec = jax.lax.scan(body, (st, jnp.array(True)), None, length=n_steps)
    return rec, dict(stance=st.info["ctrl"].stance, t_on=t_on)

  if prepare is None and after is None:
    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
  return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0)))


def episode_metrics(rec, draws, cmds, comp: int, mzh: float, signed: bool = False):
  """Per episode: return, survived, tracking error (as the command defines it; NaN without enough switches):
  |measured - command|, or with `signed` measured - command (negative: slower than commanded)."""
  r = np.asarray(rec["r"]).sum(1)
  alive = np.asarray(rec["alive"])
  survived = alive[:, -1]
  t = np.asarray(rec["t"])
  t_on = np.asarray(draws["t_on"])
  err = np.full(len(r), np.nan)
  for e in range(len(r)):
    win = alive[e] & (t[e] >= t_on[e] + SETTLE_S)
    if comp == 2:
      if win.sum() < 2:
        continue
      meas = rollout.mean_rate(t[e][win], np.unwrap(np.asarray(rec["yaw"][e])[win]))
    else:
      at = win & np.asarray(rec["switch"][e])
      if comp == 1:  # L_x alternates +-main about the offset: an even number of switches
        lx = np.asarray(rec["lx"][e])[at]
        lx = lx[:len(lx) // 2 * 2]
        if len(lx) < 2:
          continue
        meas = -lx.mean() / mzh
      else:
        ly = np.asarray(rec["ly"][e])[at]
        if len(ly) < 2:
          continue
        meas = ly.mean() / mzh
    err[e] = meas - float(cmds[e, comp])
  return r, survived.astype(bool), (err if signed else np.abs(err))


def tracking_rms(rec, draws, cmds, comp: int, mzh: float):
  """Per episode: the RMS over its footsteps of (end-of-step speed - command), over the switches from SETTLE_S after
  the onset until a fall (forward: L_y / (m z_H) at each switch; lateral: -L_x / (m z_H) averaged over each pair of
  switches, since L_x alternates +-main about the offset). An oscillating gait shows here and not in the bias. NaN
  with fewer than 2 values, and for the turning task (its command is a rate over the episode)."""
  out = np.full(len(cmds), np.nan)
  if comp == 2:
    return out
  alive, t, t_on = np.asarray(rec["alive"]), np.asarray(rec["t"]), np.asarray(draws["t_on"])
  sw, val = np.asarray(rec["switch"]), np.asarray(rec["lx" if comp == 1 else "ly"])
  for e in range(len(out)):
    v = val[e][alive[e] & (t[e] >= t_on[e] + SETTLE_S) & sw[e]] / mzh
    if comp == 1:
      v = -v[:len(v) // 2 * 2].reshape(-1, 2).mean(1)
    if len(v) >= 2:
      out[e] = float(np.sqrt(np.mean((v - float(cmds[e, comp])) ** 2)))
  return out


def seed_t_ci(diffs) -> tuple:
  """(mean, lo, hi): the mean over seeds of per-seed mean differences and its 95 % Student-t interval over the seed
  means (k - 1 degrees of freedom), which, unlike a bootstrap of k seeds, can reach beyond the seeds' range.
  diffs: (seeds, episodes). NaN bounds with one seed."""
  from scipy import stats  # pylint: disable=import-outside-toplevel

  m = np.asarray(diffs, np.float64).mean(1)
  if len(m) < 2:
    return float(m.mean()), float("nan"), float("nan")
  half = stats.t.ppf(0.975, len(m) - 1) * m.std(ddof=1) / np.sqrt(len(m))
  return float(m.mean()), float(m.mean() - half), float(m.mean() + half)


def bootstrap_ci(x, n_boot: int, rng) -> tuple:
  """(mean, lo, hi): the mean of x and its 95 % percentile-bootstrap interval."""
  x = np.asarray(x, np.float64)
  if len(x) == 0:
    return (float("nan"),) * 3
  means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(1)
  return float(x.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def pooled_ci(diffs, n_boot: int, rng, strata: int = 1) -> tuple:
  """(mean, lo, hi) of the mean over seeds of per-seed mean differences, resampling seeds and then episodes
  within each drawn seed; with `strata` > 1 the episodes are that many equal consecutive blocks (the commands,
  command-major) and each is resampled within its block, so every resample keeps the grid's commands.
  diffs: (seeds, episodes)."""
  d = np.asarray(diffs, np.float64)
  k, n = d.shape
  s = rng.integers(0, k, (n_boot, k))
  if strata > 1 and n % strata == 0:
    w = n // strata
    e = (rng.integers(0, w, (n_boot, k, strata, w)) + w * np.arange(strata)[:, None]).reshape(n_boot, k, n)
  else:
    e = rng.integers(0, n, (n_boot, k, n))
  means = d[s[..., None], e].mean((1, 2))
  return float(d.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def frontier(values, survival) -> dict:
  """The largest forward (> 0) and backward (< 0) |command| up to which every grid command, 0 included,
  survives >= SURVIVAL_OK (None: already the smallest one, or 0, does not)."""
  surv = dict(zip(values, survival))
  out = {}
  for name, sign in (("forward", 1), ("backward", -1)):
    best = None
    if surv.get(0.0, 1.0) >= SURVIVAL_OK:
      for v in sorted((v for v in values if sign * v > 0), key=abs):
        if surv[v] < SURVIVAL_OK:
          break
        best = abs(v)
    out[name] = best
  return out


def _summary(r, surv, err, stance, n_boot, rng, bias=None, rms=None) -> dict:
  """One run at one command; `bias`: the signed tracking errors (measured - command), whose mean tells a slow
  policy from a fast one (the error alone does not)."""
  m, lo, hi = bootstrap_ci(r, n_boot, rng)
  fin = np.isfinite(err)
  out = dict(mean_return=m, return_ci=[lo, hi], survival=float(surv.mean()),
             tracking_error=float(err[fin].mean()) if fin.any() else None, episodes=int(len(r)))
  if bias is not None:
    out["tracking_bias"] = float(bias[fin].mean()) if fin.any() else None
  if rms is not None:
    ok = np.isfinite(rms)
    out["tracking_rms"] = float(np.sqrt(np.mean(rms[ok] ** 2))) if ok.any() else None
  for name, sign in (("right", 1.0), ("left", -1.0)):
    sel = stance == sign
    if sel.any():
      out[f"survival_{name}_stance"] = float(surv[sel].mean())
  return out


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


def make_envs(p0, task: str, physics: str, episode_length: int, err=_err):
  """(env, base_env) to evaluate policy p0 (a pol.Policy) on `task`: the env with the controller (and solver) it was
  trained with, and the MPC-prior env of the zero residual (the same env unless p0 is an RL-only policy)."""
  over = dict(episode_length=episode_length) if episode_length else {}
  over.update(dynamics(p0.env_config, physics))
  try:
    env = env_mod.make(task, mode=p0.mode, **over)
    p0.check_env(env.obs_layout, mode=env.cfg.mode)
  except (ValueError, NotImplementedError) as e:
    err(str(e))
  base_env = env if env.task.prior == "mpc" else env_mod.make("forward" if task == "no-mpc" else task, mode=p0.mode,
                                                               prior="mpc", **over)
  return env, base_env


def episode_seed(args) -> int:
  """The held-out episodes' seed: --seed if given, else the --split's."""
  return args.seed if args.seed is not None else SPLITS[args.split]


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
      row[name] = _summary(r, surv, err, stance, n_boot, rng, bias, rms)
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


def save(out: pathlib.Path, res: dict, stem: str = "compare") -> None:
  """Writes <stem>.json (res without its per-episode arrays) and episodes.npz (each run's per-episode return,
  survival, tracking error and initial stance, command-major as res['rows'], under '<run>/<field>', and the
  episodes' commands under 'command'), which eval.recipes pairs across evaluations."""
  per = res.pop("per_episode")
  flat = {"command": np.asarray(per.pop("command"))}
  flat.update({f"{name}/{k}": np.asarray(v) for name, d in per.items() for k, v in d.items()})
  np.savez(out / "episodes.npz", **flat)
  (out / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")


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


def fmt_ci(d) -> str:
  """{"mean": m, "ci": [lo, hi]} -> '+1.2 [+0.3, +2.0]' (compare.json's and recipes.json's differences)."""
  return f"{d['mean']:+.1f} [{d['ci'][0]:+.1f}, {d['ci'][1]:+.1f}]"


def fmt_frontier(d) -> str:
  """A survival frontier {"forward": v, "backward": v} -> 'forward 0.9, backward 0.9' ('–' where none survives)."""
  return (f"forward {d['forward'] if d['forward'] is not None else '–'}, backward "
          f"{d['backward'] if d['backward'] is not None else '–'}")


def markdown(res, noun: tuple = ("policy", "policies")) -> str:
  c, names = res["component"], res["names"]
  pooled = len(names) > 1 and noun[0] == "policy"  # seeds of one recipe
  law = LAW in res["overall"]  # the policies' scripted law alone ran too
  cols = ([LAW] if law else []) + names
  f = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731

  def trk(d):  # the tracking error, and its signed mean where the evaluation has it
    b = d.get("tracking_bias")
    return f(d["tracking_error"]) + ("" if b is None else f" ({b:+.3f})")

  ci = fmt_ci
  trained = ", ".join(dict.fromkeys(res.get("trained_tasks", [res["task"]])))
  on = res["task"] if trained == res["task"] else f"{res['task']} (trained on {trained})"
  lines = [f"{len(names)} {noun[len(names) > 1]} ({', '.join(names)}; task {on}, mode "
           f"{res['mode']}) vs the zero residual, {res['episodes_per_command']} distinct held-out episodes of "
           f"{res['episode_length']} steps per command (seed {res['seed']}{', with pushes' if res['pushes'] else ''}). "
           f"Return difference: policy - zero residual, mean [bootstrap 95 % CI]"
           f"{'; seeds pooled (seeds, then episodes resampled)' if pooled else ''}. Tracking error: "
           f"|measured - command| [{res['unit']}] as the command is defined, from {SETTLE_S:.0f} s after the onset, "
           f"in brackets the mean of measured - command (negative: slower than commanded)."
           + (f" The policies act on top of the scripted law {','.join(f'{x:g}' for x in res['residual_law'])} "
              f"(K,B[,A[,V]], train.ppo --residual-law); {LAW} is that law without a policy, and 'vs law' the "
              f"paired difference policy - law." if law else ""),
           "",
           f"| {c} | zero-res. return | zero-res. survival | zero-res. track err | "
           + " | ".join(f"{n} return diff | {n} survival | {n} track err" for n in cols)
           + (" | seeds: return diff" if pooled else "") + (" | seeds: vs law" if law else "") + " |",
           "|---" * (4 + 3 * len(cols) + pooled + law) + "|"]
  for r in res["rows"]:
    z = r[ZERO]
    cells = [f"{r['command']:+.2f}", f"{z['mean_return']:.1f}", f"{z['survival']:.2f}", trk(z)]
    for n in cols:
      a = r[n]
      cells += [ci(a["diff_vs_zero"]), f"{a['survival']:.2f}", trk(a)]
    if pooled:
      cells.append(ci(r["seeds"]["diff_vs_zero"]))
    if law:
      cells.append(ci(r["seeds"]["diff_vs_law"]))
    lines.append("| " + " | ".join(cells) + " |")
  o = res["overall"]
  fr = fmt_frontier
  lines += ["", f"All commands: zero residual mean return {o[ZERO]['mean_return']:.1f}, survival "
            f"{o[ZERO]['survival']:.2f}, survival frontier ({SURVIVAL_OK:.0%}) {fr(o[ZERO]['frontier'])}."]
  for n in cols:
    vs_law = f", vs law {ci(o[n]['diff_vs_law'])}" if "diff_vs_law" in o[n] else ""
    lines.append(f"{n}: mean return {o[n]['mean_return']:.1f}, difference {ci(o[n]['diff_vs_zero'])}{vs_law}, "
                 f"survival {o[n]['survival']:.2f}, frontier {fr(o[n]['frontier'])}.")
  if pooled or law:
    vs_law = f", vs law {ci(o['seeds']['diff_vs_law'])}" if law else ""
    lines.append(f"Seeds pooled: difference {ci(o['seeds']['diff_vs_zero'])}{vs_law}.")
  split = [f"{n} at {r['command']:+.2f}: right stance {r[n]['survival_right_stance']:.2f}, left "
           f"{r[n]['survival_left_stance']:.2f}" for r in res["rows"] for n in [ZERO] + cols
           if "survival_right_stance" in r[n] and "survival_left_stance" in r[n]
           and abs(r[n]["survival_right_stance"] - r[n]["survival_left_stance"]) >= 0.25]
  if split:
    lines += ["", f"Survival that depends on the initial stance (a difference of 0.25 or more): {'; '.join(split)}."]
  if pooled and all("t_ci" in r["seeds"]["diff_vs_zero"] for r in res["rows"]):
    lines += ["", seeds_table(res)]
  return "\n".join(lines) + "\n"


def seeds_table(res) -> str:
  """The seeds of one recipe against the MPC alone, per command: the pooled difference with its bootstrap CI and the
  t interval over the seed means, as a share of the MPC's return, and the worst seed's survival, |tracking bias| and
  tracking RMS (end-of-step speed against the command)."""
  names, u = res["names"], res["unit"]
  f = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731

  def worst(r, k, fn):  # over the seeds that have the value (None: none has)
    vals = [r[n][k] for n in names if r[n].get(k) is not None]
    return fn(vals) if vals else None
  lines = [f"{len(names)} seeds against the MPC alone: the pooled difference [bootstrap 95 % CI] and [95 % t interval "
           f"over the {len(names)} seed means], that as a share of the MPC's return, and the worst seed's survival, "
           f"|tracking bias| and tracking RMS [{u}] (the end-of-step speed at each footstep against the command).", "",
           "| command | MPC return | MPC survival | MPC bias, RMS | seeds: difference | t interval | share of MPC "
           "return | survival (worst seed) | bias, abs (worst seed) | RMS (worst seed) |", "|---" * 10 + "|"]
  for r in res["rows"]:
    z, d = r[ZERO], r["seeds"]["diff_vs_zero"]
    b = worst(r, "tracking_bias", lambda v: max(abs(x) for x in v))
    zb = "–" if z.get("tracking_bias") is None else f"{z['tracking_bias']:+.3f}"
    lines.append(f"| {r['command']:+.2f} | {z['mean_return']:.1f} | {z['survival']:.2f} | {zb}, "
                 f"{f(z.get('tracking_rms'))} | {fmt_ci(d)} | [{d['t_ci'][0]:+.1f}, {d['t_ci'][1]:+.1f}] | "
                 f"{100 * d['mean'] / z['mean_return']:+.1f} % | {worst(r, 'survival', min):.2f} | {f(b)} | "
                 f"{f(worst(r, 'tracking_rms', max))} |")
  o = res["overall"]["seeds"]["diff_vs_zero"]
  if "t_ci" in o:
    lines += ["", f"All commands, seeds pooled: {fmt_ci(o)} (episodes resampled within each command), t interval over "
              f"the seed means [{o['t_ci'][0]:+.1f}, {o['t_ci'][1]:+.1f}]."]
  return "\n".join(lines)


def plot(res, path, label: str = "MPC+RL"):
  # matplotlib only here (a slow import, and its backend must be chosen before pyplot is imported)
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = np.array([r["command"] for r in res["rows"]])
  fig, ax = plt.subplots(1, 3, figsize=(15, 4))
  styles = [(ZERO, dict(color="k", lw=2, label="zero residual (MPC)"))]
  if LAW in res["overall"]:
    styles.append((LAW, dict(color="grey", lw=2, label="MPC + scripted law (no policy)")))
  styles += [(n, dict(color=f"C{i}", label=f"{label} {n}")) for i, n in enumerate(res["names"])]
  for k, (name, style) in enumerate(styles):
    ret = np.array([r[name]["mean_return"] for r in res["rows"]])
    lo = np.array([r[name]["return_ci"][0] for r in res["rows"]])
    hi = np.array([r[name]["return_ci"][1] for r in res["rows"]])
    ax[0].plot(x, [r[name]["survival"] for r in res["rows"]], "o-", ms=3, **style)
    ax[1].errorbar(x + 0.006 * k, ret, yerr=[ret - lo, hi - ret], fmt="o-", ms=3, capsize=2, **style)
    ax[2].plot(x, [np.nan if r[name]["tracking_error"] is None else r[name]["tracking_error"] for r in res["rows"]],
               "o-", ms=3, **style)
  ax[0].axhline(SURVIVAL_OK, color="grey", ls=":", lw=1)
  for a, lab in zip(ax, ("survival", "mean episode return (95 % CI)", f"tracking error [{res['unit']}]")):
    a.set_xlabel(f"command {res['component']} [{res['unit']}]")
    a.set_ylabel(lab)
    a.grid(alpha=0.3)
  ax[0].legend(fontsize=8)
  fig.suptitle(f"{res['task']} ({res['mode']}): {res['episodes_per_command']} distinct held-out episodes per command",
               fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)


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
