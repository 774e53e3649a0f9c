"""Train the residual footstep policy by analytic policy gradients through MJX, the WBC QP and the MPC QP.

  python -m train.apg --envs 1024 --task forward --horizon 32 --timesteps 16000000 --seed 0 --out runs/apg
  python -m train.apg --resume --out runs/apg [--timesteps 32000000]
  python -m train.apg --seeds 0,1,2 --out runs/apg3   # 3 policies vmapped in one program, one compile
  python -m train.apg --init ppo:runs/fwd/policy.npz --out runs/apg-ft ...   # fine-tune a PPO policy
  python -m train.apg --grad-stats 5,10,20,40 --envs 256 --out runs/apg-grads  # gradient health, no training
  python -m train.apg                        # CPU only: a small complete demo run (says so)

The algorithm is SHAC (train/shac.py): windows of --horizon high-frequency steps, the actor loss minus the
window's discounted rewards plus gamma^H V(s_H), its gradient through the differentiable env
(`env.make(..., differentiable=True)`: one MJX Newton iteration, each control step rematerialised), a
critic fitted to TD-lambda targets, gradient clipping by global norm, non-finite gradients skipped and
counted. The run folder is train.ppo's: config.json, metrics.jsonl (with the gradient health: actor
gradient norm before clipping, the share of skipped non-finite gradients, critic loss), learning_curve.png,
gradients.png, tb/ (TensorBoard), checkpoints/ (orbax, the full training state, env states and key: --resume
continues exactly), policy.npz (the format train.ppo exports: `mjx_draco.policy.load_policy`, `eval.compare
--policy` read it unchanged). The policy records the env it was trained in, the differentiable one, so
eval.compare evaluates it with one MJX Newton iteration too.

--grad-stats H1,H2,... measures, at the initial policy (zero, or --init), the plain APG gradient of a window
(no critic) for each horizon and each batch of envs (--grad-batches), all horizons through one program (the
window of the largest, the horizon traced; one run per horizon gives every batch's gradient): the gradient
norm's mean and spread across batches, the variance it implies for one env and for all of them, the share of
non-finite gradients, trace and compile times and the program's memory (per env); it writes grad_stats.json and
grad_stats.png to --out (calls with other horizons add to the table). On a 2-core CPU its program can stall
after compiling (no CPU used; docs/PERF.md, "A known CPU problem"): run it under `taskset -c 0`.
"""

import argparse
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from mjx_draco.config import make_out
from train import config as tconfig
from train import ppo
from train.run_folder import _save_fig
from train.trainer import member, member_runs, stack

CPU_DEMO = dict(envs=4, timesteps=1024, horizon=8)
DEFAULTS = dict(horizon=32, learning_rate=1e-3, critic_learning_rate=5e-4, grad_clip=1.0, discounting=0.99,
                td_lambda=0.95, critic_iterations=16, critic_minibatches=4, target_alpha=0.9, betas=(0.7, 0.95),
                reward_scaling=1.0, clip_obs=60.0)


def _err(msg):
  raise SystemExit(f"train.apg: error: {msg}")


def parse_args(argv=None):
  d = DEFAULTS
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--envs", type=int, default=None, help="parallel envs (default 1024; 4 on a CPU-only machine)")
  p.add_argument("--task", default="forward")
  p.add_argument("--recipe", default=tconfig.DEFAULT_RECIPE, choices=tuple(tconfig.RECIPES),
                 help="train.ppo's named recipe whose controller and action components the run takes (an --init "
                      "policy's own win over it; default %(default)s)")
  p.add_argument("--mode", default="high", help="high (114 Hz, one MPC call) or low (one footstep)")
  p.add_argument("--no-mpc", action="store_true", help="RL only: the action is the footstep (no MPC prior)")
  p.add_argument("--horizon", type=int, default=None, help=f"RL steps per window (default {d['horizon']}; "
                 f"{CPU_DEMO['horizon']} on CPU); a footstep is about 31 high-frequency steps")
  p.add_argument("--timesteps", type=int, default=None, help="env steps in all (default 16M; 1024 on CPU)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--seeds", default=None, metavar="S0,S1,...",
                 help="train one policy per seed, vmapped in ONE program (traced and compiled once; the seeds "
                      "share the device, --envs each); --out DIR gets DIR/seed<S>/ per seed (each a run folder of "
                      "its own, resumable alone) and DIR/learning_curves.png with their spread; --resume --out DIR "
                      "continues every seed; --time-limit then counts from the end of the compilation")
  p.add_argument("--probe-envs", type=int, default=None,
                 help="extra envs stepped with the zero residual and with the policy outside the loss (probe/*, "
                      "the gain over the MPC; default 64; 0 on a CPU-only machine)")
  p.add_argument("--out", default=None, help="run folder (default runs/apg-<task>-<mode>-<time>)")
  p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  p.add_argument("--init", default="zero", help="zero (the MPC alone) or ppo:PATH (fine-tune a train.ppo policy.npz)")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps per episode (0: 1120 high / 35 low)")
  p.add_argument("--learning-rate", type=float, default=d["learning_rate"], help="actor Adam step")
  p.add_argument("--critic-learning-rate", type=float, default=d["critic_learning_rate"])
  p.add_argument("--grad-clip", type=float, default=d["grad_clip"], help="global-norm clip of both gradients")
  p.add_argument("--discounting", type=float, default=d["discounting"])
  p.add_argument("--td-lambda", type=float, default=d["td_lambda"])
  p.add_argument("--critic-iterations", type=int, default=d["critic_iterations"], help="critic passes per window")
  p.add_argument("--critic-minibatches", type=int, default=d["critic_minibatches"])
  p.add_argument("--target-alpha", type=float, default=d["target_alpha"],
                 help="target critic <- alpha target + (1 - alpha) critic after each update")
  p.add_argument("--epoch-updates", type=int, default=0, help="updates per epoch (0: about 1/50 of the run)")
  p.add_argument("--stagger", action=argparse.BooleanOptionalAction, default=True,
                 help="spread the envs' episode phases (train.ppo's --stagger)")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="ControllerConfig override (train.ppo's --ctrl; with --init ppo: the policy's by default)")
  p.add_argument("--residual-law", default=None, metavar="K,B[,A[,V]]|none",
                 help="the scripted forward-footstep law under the policy (train.ppo's --residual-law). Default: "
                      "with --init ppo: the policy's, else the task's recipe (train.ppo's default), so APG and PPO "
                      "train the same action space")
  p.add_argument("--components", default=None, metavar="x,y,yaw",
                 help="the residual components the policy acts on (train.ppo's --components; default as "
                      "--residual-law's)")
  p.add_argument("--mjx-ls-iterations", type=int, default=0, help="MJX line-search iterations (0: the model's)")
  ppo.add_checkpoint_args(p)
  p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines instead)")
  p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                 help="stop after the epoch that would otherwise end past SECONDS of wall time, checkpointed")
  p.add_argument("--grad-stats", default=None, metavar="H1,H2,...",
                 help="no training: gradient statistics at the initial policy for these horizons")
  p.add_argument("--grad-batches", type=int, default=None,
                 help="--grad-stats: disjoint batches the envs are split into, one window run each (default 8, at "
                      "most --envs)")
  from mjx_draco.config import glue_negative_lists  # pylint: disable=import-outside-toplevel

  return p.parse_args(glue_negative_lists(argv, ("--residual-law",)))


def _ints(text: str, what: str) -> list:
  try:
    vals = [int(v) for v in text.split(",") if v.strip()]
  except ValueError:
    _err(f"{what} expects comma-separated integers, got '{text}'")
  if not vals or min(vals) < 1:
    _err(f"{what} needs integers >= 1, got '{text}'")
  return vals


def resolve(args):
  """Validate the arguments and fill in the defaults; returns a plain dict (what config.json stores)."""
  from mjx_draco import tasks

  out = pathlib.Path(args.out) if args.out else None
  if args.resume:
    if out is None or not (out / "config.json").exists() or not (_has_checkpoints(out) or _members(out)):
      _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {out}/config.json, or seed*/ "
           "folders of --seeds)")
    run = json.loads((out / "config.json").read_text())["run"]
    if run.get("algo") != "apg":
      _err(f"--resume: {out} is not a train.apg run")
    if args.seeds is not None:
      _err("--resume continues the run's own seeds; drop --seeds")
    run.update(out=str(out), resume=True)
    if args.timesteps is not None:
      if args.timesteps <= 0:
        _err(f"--timesteps must be > 0, got {args.timesteps}")
      run["timesteps"] = args.timesteps
    return run
  cpu = jax.default_backend() == "cpu"
  demo = cpu and args.envs is None and args.timesteps is None and args.grad_stats is None
  envs = args.envs if args.envs is not None else (CPU_DEMO["envs"] if cpu else 1024)
  steps = args.timesteps if args.timesteps is not None else (CPU_DEMO["timesteps"] if cpu else 16_000_000)
  horizon = args.horizon if args.horizon is not None else (CPU_DEMO["horizon"] if cpu else DEFAULTS["horizon"])
  probe = args.probe_envs if args.probe_envs is not None else (0 if cpu else 64)
  if steps <= 0:
    _err(f"--timesteps must be > 0, got {steps}")
  if envs < 1 or horizon < 1:
    _err(f"--envs and --horizon must be >= 1, got {envs}, {horizon}")
  if args.task not in tasks.TASKS:
    _err(f"unknown task '{args.task}'; choose from {', '.join(tasks.TASKS)}")
  if args.mode not in tasks.MODES:
    _err(f"unknown mode '{args.mode}'; choose from {', '.join(tasks.MODES)}")
  if probe < 0 or args.episode_length < 0 or args.epoch_updates < 0 or args.mjx_ls_iterations < 0:
    _err("--probe-envs, --episode-length, --epoch-updates and --mjx-ls-iterations must be >= 0")
  if args.ckpt_every < 0 or args.critic_iterations < 1 or args.critic_minibatches < 1:
    _err("--critic-iterations and --critic-minibatches must be >= 1, --ckpt-every >= 0")
  if not args.ckpt_seconds > 0:
    _err(f"--ckpt-seconds must be > 0, got {args.ckpt_seconds:g}")
  if not (args.learning_rate > 0 and args.critic_learning_rate > 0 and args.grad_clip > 0):
    _err("--learning-rate, --critic-learning-rate and --grad-clip must be > 0")
  if not (0 < args.discounting <= 1 and 0 <= args.td_lambda < 1 and 0 <= args.target_alpha < 1):
    _err("--discounting must be in (0, 1], --td-lambda and --target-alpha in [0, 1)")
  if (envs * horizon) % args.critic_minibatches:
    _err(f"--critic-minibatches {args.critic_minibatches} does not divide the {envs * horizon} samples of a window "
         f"(--envs {envs} x --horizon {horizon})")
  grad_stats = _ints(args.grad_stats, "--grad-stats") if args.grad_stats is not None else None
  grad_batches = args.grad_batches if args.grad_batches is not None else min(8, envs)
  if grad_stats is not None and not 1 <= grad_batches <= envs:
    _err(f"--grad-batches must be in [1, --envs {envs}], got {grad_batches}")
  from mjx_draco import policy as pol

  hidden, value_hidden, ctrl, action = list(pol.POLICY_HIDDEN), list(pol.VALUE_HIDDEN), None, None
  if args.init != "zero":
    if not args.init.startswith("ppo:"):
      _err(f"--init must be 'zero' or 'ppo:PATH', got '{args.init}'")
    p = _load_init(args.init[4:])
    hidden, value_hidden = p["hidden"], p["value_hidden"]
    if (p["task"], p["mode"]) != (args.task, args.mode):
      _err(f"--init {args.init}: a policy of task {p['task']} / mode {p['mode']}, not {args.task} / {args.mode}")
    if not args.ctrl:
      ctrl = p["ctrl"]
    action = p["action"]
  why = tconfig.recipe_error(args.recipe, args.task)
  if why:
    _err(why)
  law, comps = ppo.action_space(args.task, args.residual_law, args.components, _err, default=action,
                                recipe=args.recipe)
  if ctrl is None:  # before the folder is made: a bad value leaves nothing behind
    ctrl = ppo.controller_overrides(args.task, args.ctrl, _err, recipe=args.recipe)
  if out is None:
    out = pathlib.Path("runs") / f"apg-{args.task}-{args.mode}-{time.strftime('%Y%m%d-%H%M%S')}"
  seeds = ppo.parse_seeds(args.seeds, _err) if args.seeds is not None else [args.seed]
  if len(seeds) > 1 and grad_stats is not None:
    _err("--seeds trains policies; --grad-stats measures one initial policy (give --seed)")
  if grad_stats is None and (_has_checkpoints(out) or any(_has_checkpoints(out / f"seed{k}") for k in seeds)):
    _err(f"{out} already holds a run; pass --resume to continue it or choose another --out")
  make_out(out, _err)
  apg = dict(DEFAULTS, num_envs=envs, horizon=horizon, learning_rate=args.learning_rate,
             critic_learning_rate=args.critic_learning_rate, grad_clip=args.grad_clip, discounting=args.discounting,
             td_lambda=args.td_lambda, critic_iterations=args.critic_iterations,
             critic_minibatches=args.critic_minibatches, target_alpha=args.target_alpha, hidden=hidden,
             value_hidden=value_hidden)
  return dict(algo="apg", task=args.task, mode=args.mode, no_mpc=bool(args.no_mpc), timesteps=int(steps),
              seed=seeds[0], seeds=seeds, probe_envs=int(probe), out=str(out), episode_length=args.episode_length,
              epoch_updates=args.epoch_updates, ckpt_every=args.ckpt_every, ckpt_seconds=args.ckpt_seconds,
              ckpt_envs=args.ckpt_envs,
              apg=apg, init=args.init, demo=demo,
              resume=False, stagger=bool(args.stagger), ctrl=ctrl, solver_iterations=1,
              solver_ls_iterations=args.mjx_ls_iterations, grad_stats=grad_stats, grad_batches=grad_batches,
              residual_law=law, components=comps)


def _members(out: pathlib.Path) -> list:
  """The seed folders of a --seeds run in `out` (its config.json's members), [] for a run of one policy."""
  try:
    members = json.loads((out / "config.json").read_text()).get("members") or []
  except (OSError, json.JSONDecodeError):
    return []
  return [out / pathlib.Path(m).name for m in members]


def _load_init(path: str) -> dict:
  """A train.ppo policy.npz as (architecture, task, mode, controller, arrays) for --init ppo:PATH."""
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  try:
    p = pol.load_policy(path)
    with np.load(path, allow_pickle=False) as f:
      arrays = {k: f[k] for k in f.files if k != "meta_json"}
  except (FileNotFoundError, ValueError) as e:
    _err(f"--init ppo:{path}: {e}")
  n_value = len([k for k in arrays if k.startswith("value/params/hidden_") and k.endswith("/kernel")])
  value_hidden = [int(arrays[f"value/params/hidden_{i}/kernel"].shape[1]) for i in range(n_value - 1)]
  env = p.env_config.get("env", {})  # the action space it acts in (exports before the law: none, all three)
  law = env.get("residual_law") or []
  action = dict(residual_law=",".join(repr(float(x)) for x in law) if law else "none",  # exact: parsed again
                components=",".join(env.get("action_components", env_mod.COMPONENTS)))
  return dict(hidden=[int(w.shape[1]) for w, _ in p.layers], value_hidden=value_hidden, task=p.task, mode=p.mode,
              ctrl=env_mod.policy_ctrl(p.env_config), action=action, policy=p, arrays=arrays)


def init_params(trainer, path: str, key):
  """(normalizer, policy, value) from a train.ppo policy.npz, laid out as the trainer's networks: same keys as
  export_npz wrote them; the normaliser's running sums are rebuilt from its mean, std and count."""
  from brax.training import types

  p = _load_init(path)
  p["policy"].check_env(trainer.env.obs_layout, task=trainer.env.task.name, mode=trainer.env.cfg.mode)
  arrays = p["arrays"]
  k_pol, k_val = jax.random.split(key)

  def fill(tree, prefix):
    def leaf(path, x):
      name = prefix + "/".join(str(getattr(q, "key", getattr(q, "idx", q))) for q in path)
      if name not in arrays or arrays[name].shape != x.shape:
        _err(f"--init: {path} has no {name} of shape {x.shape} (not a train.ppo policy of this architecture)")
      return jnp.asarray(arrays[name], x.dtype)
    return jax.tree_util.tree_map_with_path(leaf, tree)

  policy = fill(trainer.nets.policy_network.init(k_pol), "policy/")
  value = fill(trainer.nets.value_network.init(k_val), "value/")
  norm = trainer.rs.init_state(jax.ShapeDtypeStruct((trainer.env.observation_size,), jnp.float32))
  count = int(arrays["obs_count"])
  std = jnp.asarray(arrays["obs_std"])
  norm = norm.replace(mean=jnp.asarray(arrays["obs_mean"]), std=std, summed_variance=jnp.square(std) * count,
                      count=types.UInt64(hi=jnp.uint32(count >> 32), lo=jnp.uint32(count & 0xFFFFFFFF)))
  return norm, policy, value


def make_env(run: dict):
  from mjx_draco import env as env_mod

  try:
    return env_mod.make(run["task"], mode=run["mode"], differentiable=True, **ppo.env_overrides(run))
  except (ValueError, NotImplementedError) as e:
    _err(str(e))


# ----------------------------------------------------------------------------- training


def _has_checkpoints(out: pathlib.Path) -> bool:
  return (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir())


def _manager(out: pathlib.Path):
  import orbax.checkpoint as ocp

  from train.run_folder import _quiet_orbax

  with _quiet_orbax():  # a damaged checkpoint's metadata: restore_checkpoint's one line, not orbax's log
    return ocp.CheckpointManager(str((out / "checkpoints").resolve()),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=3, create=True))


def _strong(tree):
  """Every leaf a strongly typed array: the compiled window takes exactly these types."""
  return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def _from_host(tree):
  """A restored tree as arrays of the kind the training passes (strongly typed, not committed to a device:
  orbax's committed arrays would make the compiled window lower and compile again)."""
  return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), tree)


SUMS = ("episodes", "sum_reward", "length")


def epoch_row(stats: list, trainer) -> dict:
  """The epoch's metrics from the updates' stats (host values): train.ppo's episode metrics plus gradient health."""
  s = {k: np.asarray([x[k] for x in stats]) for k in stats[0]}
  ep = {k: float(np.sum(v)) for k, v in s.items() if k in SUMS or k in trainer.metric_keys}
  ep.update({k: float(np.mean(v)) for k, v in s.items() if k == "reward_per_step" or k.startswith("probe/")})
  row = ppo.epoch_metrics(ep)
  g = s["grad/norm"][np.isfinite(s["grad/norm"])]
  row.update({"grad/norm": float(np.mean(g)) if g.size else float("nan"),
              "grad/norm_max": float(np.max(g)) if g.size else float("nan"),
              "grad/nonfinite_share": float(np.mean(s["grad/nonfinite"])),
              "train/nonfinite_grads": float(np.sum(s["grad/nonfinite"]))})
  row.update({k: float(np.mean(v)) for k, v in s.items() if k.startswith(("loss/", "critic/"))})
  return row


def write_outputs(out: pathlib.Path, run: dict, trainer, ts, history: list):
  """policy.npz (mjx_draco.policy's exporter), config.json, learning_curve.png (train.ppo's) and gradients.png."""
  from mjx_draco import policy as pol

  info = trainer.env.config_dict()
  steps = ppo.env_steps(ts)
  pol.export_npz(out / "policy.npz", trainer.params(ts), info, clip_obs=run["apg"]["clip_obs"],
                 extra=dict(env_steps=steps, run=run["out"], algo="apg"))
  ppo.write_config(out, run=run, env=info, env_steps=steps, skipped_updates=int(ts.skipped), updates=int(ts.updates),
                   compile=trainer.compile_info)
  ppo.plot_curve(history, out / "learning_curve.png")
  plot_gradients(history, out / "gradients.png")


def plot_gradients(history: list, path: pathlib.Path):
  """Actor gradient norm (before clipping), share of non-finite gradients and critic loss per epoch."""
  if not history:
    return
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = [r["env_steps"] for r in history]
  fig, ax = plt.subplots(1, 3, figsize=(14, 3.6))
  for a, (k, label) in zip(ax, (("grad/norm", "actor gradient norm (mean; before clipping)"),
                                ("grad/nonfinite_share", "share of non-finite gradients (skipped)"),
                                ("loss/critic", "critic loss (TD-lambda, last pass)"))):
    a.plot(x, [r.get(k, np.nan) for r in history], "o-", ms=2)
    if k == "grad/norm":
      a.plot(x, [r.get("grad/norm_max", np.nan) for r in history], ".", ms=3, label="max")
      a.legend(fontsize=8)
    a.set_title(label, fontsize=9)
    a.set_xlabel("env steps")
    a.grid(alpha=0.3)
    if k != "grad/nonfinite_share" and any(r.get(k, 0) > 0 for r in history):
      a.set_yscale("log")
  _save_fig(fig, plt, path)


def _start(m: dict, trainer):
  """One member's starting point: (training state, key, epoch, env states, checkpoint manager, history), fresh
  or from its newest checkpoint."""
  out = pathlib.Path(m["out"])
  k_init, key = jax.random.split(jax.random.PRNGKey(m["seed"]))
  init = None if m.get("resume") or m["init"] == "zero" else init_params(trainer, m["init"][4:], k_init)
  ts = trainer.init_state(k_init, init)
  mgr = _manager(out)
  epoch0, env_state = 0, None
  if m.get("resume"):
    env_shape = jax.eval_shape(trainer.reset_envs, key)
    ts, key, epoch0, env_state = ppo.restore_checkpoint(mgr, ts, key, env_shape)
    ts, key, env_state = _from_host((ts, key, env_state))
    print(f"resumed {out} at {ppo.env_steps(ts)} env steps (epoch {epoch0})"
          f"{ppo.NEW_EPISODES if env_state is None else ''}", flush=True)
  if env_state is None:
    key, k_env = jax.random.split(jax.random.fold_in(key, epoch0))
    env_state = trainer.reset_envs(k_env)
  env_state = _strong(jax.tree_util.tree_map(jnp.asarray, env_state))
  return ts, key, epoch0, env_state, mgr, ppo.load_history(out, ppo.env_steps(ts))


def _loop(trainer, members: list, progress: bool, time_limit, clock_after_compile: bool, on_epoch=None):
  """Train the members (one run, or the seeds of --seeds vmapped in one program when trainer.population) to
  their timesteps; each member keeps its own folder, metrics, TensorBoard, checkpoints and outputs. Returns
  ([training state], [history])."""
  from tensorboardX import SummaryWriter

  t_start = time.time()
  pop = trainer.population > 0

  def part(tree, i):  # member i's slice of a stacked pytree (the tree itself for one run)
    return member(tree, i) if pop else tree

  starts = [_start(m, trainer) for m in members]
  steps0 = [ppo.env_steps(s[0]) for s in starts]
  if len(set(steps0)) > 1:
    _err(f"the seeds are at different env steps ({', '.join(map(str, steps0))}) and train in one program; resume "
         f"each alone with --out {pathlib.Path(members[0]['out']).parent}/seed<S>")
  outs = [pathlib.Path(m["out"]) for m in members]
  mgrs, histories = [s[4] for s in starts], [s[5] for s in starts]
  epoch0 = starts[0][2]
  ts, key, env_state = ((stack([s[i] for s in starts]) for i in (0, 1, 3)) if pop else
                        (starts[0][0], starts[0][1], starts[0][3]))
  run = members[0]
  n_updates = -(-run["timesteps"] // trainer.steps_per_update)
  epoch_updates = run["epoch_updates"] or max(1, -(-n_updates // 50))
  tbs = [SummaryWriter(str(o / "tb")) for o in outs]
  c = run["apg"]
  prior = f" (on the scripted law {','.join(f'{x:g}' for x in run['residual_law'])})" if run.get("residual_law") else ""
  if run.get("components") and len(run["components"]) < 3:
    prior += f" (acting on {','.join(run['components'])} only)"
  who = f"seeds {','.join(str(m['seed']) for m in members)} vmapped in one program, each " if pop else ""
  print(f"task {run['task']} mode {run['mode']}{prior}: APG (SHAC) {who}with {c['num_envs']} envs"
        f"{f' + {2 * trainer.n_probe} probe envs' if trainer.n_probe else ''}, horizon {c['horizon']} "
        f"({trainer.steps_per_update} env steps/update), {epoch_updates} updates/epoch, init {run['init']}; "
        f"target {run['timesteps']} env steps -> {', '.join(map(str, outs))}", flush=True)
  bar = None
  if progress:
    from tqdm import tqdm

    bar = tqdm(total=run["timesteps"], initial=min(steps0[0], run["timesteps"]), unit="step", unit_scale=True,
               dynamic_ncols=True)
  if steps0[0] < run["timesteps"]:
    reused = bool(trainer.compile_info)
    info = trainer.compile(_strong(ts), env_state)
    mem = (f"; memory {info['temp_mib']:.0f} MiB temporaries, {info['per_env_mib']:.2f} MiB per env"
           if "per_env_mib" in info else "")
    print(f"window (forward + reverse through {c['horizon']} steps{f', {len(members)} policies' if pop else ''}) "
          f"{'reused: ' if reused else ''}traced in {info['trace_s']:.0f} s, compiled in {info['compile_s']:.0f} s"
          f"{mem}", flush=True)
  if clock_after_compile:
    t_start = time.time()
  split = jax.vmap(jax.random.split) if pop else jax.random.split
  epoch, stop, t_saved, n = epoch0, "", time.time(), steps0[0]
  signals = ppo._StopRequest()  # SIGTERM / SIGINT: stop after the epoch in flight, checkpointed
  while n < run["timesteps"] and not stop:
    t0 = time.time()
    stats = []
    for _ in range(epoch_updates):
      ks = split(key)
      key, k = (ks[:, 0], ks[:, 1]) if pop else (ks[0], ks[1])
      ts, env_state, s = trainer.update(_strong(ts), env_state, k)
      stats.append(s)
    stats = jax.device_get(stats)
    dt = time.time() - t0
    epoch += 1
    peak = (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    msgs = []
    for i, (m, out, tb) in enumerate(zip(members, outs, tbs)):
      ts_i = part(ts, i)
      n = ppo.env_steps(ts_i)
      row = epoch_row([part(s, i) for s in stats], trainer)
      row.update(env_steps=n, epoch=epoch, sps=epoch_updates * trainer.steps_per_update / dt, wall_s=dt)
      if peak is not None:
        row["device_peak_mib"] = peak / 2**20
      histories[i].append(row)
      with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
      for k_, v in row.items():
        if k_ not in ("env_steps", "epoch"):
          tb.add_scalar(k_, v, n)
      tb.flush()
      msg = (f"{row['sps']:.0f} steps/s, r/step {row['train/reward_per_step']:.4f}, |g| {row['grad/norm']:.3g}, "
             f"non-finite {row['grad/nonfinite_share']:.2f}, critic {row['loss/critic']:.3g}")
      if "probe/gain_per_step" in row:
        msg += f", gain/step {row['probe/gain_per_step']:+.4f}"
      msgs.append(f"seed {m['seed']}: {msg}" if pop else msg)
    if bar is not None:
      bar.update(min(n, run["timesteps"]) - bar.n)
      bar.set_postfix_str(" | ".join(msgs))
    else:
      print(f"epoch {epoch}: {n} steps, " + "; ".join(msgs), flush=True)
    if time_limit is not None and time.time() - t_start + dt > time_limit:
      stop = f"--time-limit {time_limit:g} s"
    stop = signals.reason or stop
    if ppo.checkpoint_due(run, epoch, time.time() - t_saved) or n >= run["timesteps"] or stop:
      host_env = jax.device_get(env_state) if run.get("ckpt_envs", True) else None
      for i, (m, out, mgr) in enumerate(zip(members, outs, mgrs)):
        ts_i = part(ts, i)
        ppo.save_checkpoint(mgr, epoch, ts_i, part(key, i), env=part(host_env, i))
        write_outputs(out, m, trainer, ts_i, histories[i])
      if on_epoch is not None:
        on_epoch(histories)
      t_saved = time.time()
  signals.restore()
  if bar is not None:
    bar.close()
  states = [part(ts, i) for i in range(len(members))]
  if epoch == epoch0:  # nothing left to do (resumed a finished run)
    for m, out, ts_i, h in zip(members, outs, states, histories):
      write_outputs(out, m, trainer, ts_i, h)
  for tb in tbs:
    tb.close()
  where = str(outs[0].parent) if pop else str(outs[0])
  if stop:
    print(f"stopped by {stop} at {n} env steps; continue with: python -m train.apg --resume --out {where}",
          flush=True)
  skipped = ", ".join(f"{int(t.skipped)}" for t in states)
  print(f"done: {n} env steps{' per policy' if pop else ''} in {time.time() - t_start:.0f} s ({skipped} of "
        f"{int(states[0].updates)} updates skipped for non-finite gradients); wrote "
        f"{where}{'/seed<S>' if pop else ''}/policy.npz, config.json, learning_curve.png, gradients.png, "
        f"metrics.jsonl, checkpoints/", flush=True)
  return states, histories


def train(run: dict, progress: bool = True, env=None, time_limit: float | None = None, trainer=None,
          clock_after_compile: bool = False):
  """Run (or resume) an APG training; returns (trainer, training state, history). A trainer built for the
  same settings may be passed in (its compiled window is reused). time_limit counts from the call, or with
  clock_after_compile from the end of the window's compilation."""
  from train import shac

  trainer = trainer or shac.Trainer(run, env or make_env(run))
  states, histories = _loop(trainer, [run], progress, time_limit, clock_after_compile)
  return trainer, states[0], histories[0]


def train_seeds(run: dict, progress: bool = True, env=None, time_limit: float | None = None):
  """--seeds: every seed's run (train.trainer.member_runs: <out>/seed<S>) vmapped in one program, so the window
  is traced and compiled once and the seeds share the device (as train.ppo's --seeds); each seed's folder is
  its own run (resumable alone); <out>/config.json names them (for --resume) and <out>/learning_curves.png
  shows their spread. time_limit counts from the end of the compilation. Returns (trainer, [training state
  per seed], [history per seed])."""
  from train import shac

  out = pathlib.Path(run["out"])
  members = member_runs(dict(run, resume=False))
  for m in members:
    pathlib.Path(m["out"]).mkdir(parents=True, exist_ok=True)
  members = [dict(m, resume=bool(run.get("resume")) and _has_checkpoints(pathlib.Path(m["out"]))) for m in members]
  trainer = shac.Trainer(members[0], env or make_env(run), population=len(members))
  ppo.write_population(out, run, members, [])
  states, histories = _loop(trainer, members, progress, time_limit, True,
                            on_epoch=lambda hs: ppo.write_population(out, run, members, hs))
  print(f"done: {len(members)} seeds; wrote {out}/seed<S>/ and {out}/learning_curves.png", flush=True)
  return trainer, states, histories


def main(argv=None):
  args = parse_args(argv)
  if args.time_limit is not None and not args.time_limit > 0:
    _err(f"--time-limit must be > 0 seconds, got {args.time_limit:g}")
  run = resolve(args)
  if run.get("grad_stats"):
    from train import shac

    trainer = shac.Trainer(dict(run, probe_envs=0), make_env(run))
    k_init, key = jax.random.split(jax.random.PRNGKey(run["seed"]))
    init = None if run["init"] == "zero" else init_params(trainer, run["init"][4:], k_init)
    shac.grad_stats(trainer, trainer.init_state(k_init, init), key, run["grad_stats"], run["grad_batches"],
                    pathlib.Path(run["out"]))
    return 0
  if run.get("demo"):
    print(f"CPU-only machine and no --envs/--timesteps: running a small complete demo training "
          f"({run['apg']['num_envs']} envs, horizon {run['apg']['horizon']}, {run['timesteps']} env steps); "
          f"pass --envs/--timesteps for a real run", flush=True)
  if len(run.get("seeds") or [run["seed"]]) > 1:
    train_seeds(run, progress=not args.no_progress, env=make_env(run), time_limit=args.time_limit)
  else:
    train(run, progress=not args.no_progress, env=make_env(run), time_limit=args.time_limit)
  return 0


if __name__ == "__main__":
  sys.exit(main())
