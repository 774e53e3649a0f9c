"""Train the residual footstep policy by analytic policy gradients through MJX, the WBC QP and the MPC QP.

  python -m train.apg --envs 1024 --task forward --horizon 32 --timesteps 16000000 --seed 0 --out runs/apg
  python -m train.apg --resume --out runs/apg [--timesteps 32000000]
  python -m train.apg --seeds 0,1,2 --out runs/apg3   # 3 policies vmapped in one program, one compile
  python -m train.apg --init ppo:runs/fwd/policy.npz --out runs/apg-ft ...   # fine-tune a PPO policy
  python -m train.apg --grad-stats 5,10,20,40 --envs 256 --out runs/apg-grads  # gradient health, no training
  python -m train.apg                        # CPU only: a small complete demo run (says so)

The algorithm is SHAC (train/shac.py): windows of --horizon high-frequency steps, the actor loss minus the
window's discounted rewards plus gamma^H V(s_H), its gradient through the differentiable env (`env.make(...,
differentiable=True)`: one MJX Newton iteration, each control step rematerialised), a critic fitted to TD-lambda
targets, gradient clipping by global norm, non-finite gradients skipped and counted. The run folder is laid out
as PPO's (train.run_folder; the loop is train.runner's): config.json, metrics.jsonl (with the gradient health:
actor gradient norm before clipping, the share of skipped non-finite gradients, critic loss),
learning_curve.png, gradients.png, tb/ (TensorBoard), checkpoints/ (orbax, the full training state, env states
and key: --resume continues exactly), policy.npz (PPO's format: `mjx_draco.policy.load_policy`, `eval.compare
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
import dataclasses
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from mjx_draco.config import make_out
from train import arguments, envs, gradients, run_config, runner, shac
from train import config as tconfig
from train import run_folder as rf
from train.run_config import APGConfig, RunConfig

CPU_DEMO = dict(envs=4, timesteps=1024, horizon=8)
DEFAULTS = APGConfig()  # the GPU defaults of the hyperparameters (train.run_config)


def _err(msg):
  raise SystemExit(f"train.apg: error: {msg}")


def parse_args(argv=None):
  d = DEFAULTS
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--envs", type=int, default=None, help="parallel envs (default 1024; 4 on a CPU-only machine)")
  p.add_argument("--task", default="forward")
  p.add_argument("--recipe", default=tconfig.DEFAULT_RECIPE, choices=tuple(tconfig.RECIPES),
                 help="PPO's named recipe whose controller and action components the run takes (an --init "
                      "policy's own win over it; default %(default)s)")
  p.add_argument("--mode", default="high", help="high (114 Hz, one MPC call) or low (one footstep)")
  p.add_argument("--no-mpc", action="store_true", help="RL only: the action is the footstep (no MPC prior)")
  p.add_argument("--horizon", type=int, default=None, help=f"RL steps per window (default {d.horizon}; "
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
  p.add_argument("--init", default="zero", help="zero (the MPC alone) or ppo:PATH (fine-tune a PPO policy.npz)")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps per episode (0: 1120 high / 35 low)")
  p.add_argument("--learning-rate", type=float, default=d.learning_rate, help="actor Adam step")
  p.add_argument("--critic-learning-rate", type=float, default=d.critic_learning_rate)
  p.add_argument("--grad-clip", type=float, default=d.grad_clip, help="global-norm clip of both gradients")
  p.add_argument("--discounting", type=float, default=d.discounting)
  p.add_argument("--td-lambda", type=float, default=d.td_lambda)
  p.add_argument("--critic-iterations", type=int, default=d.critic_iterations, help="critic passes per window")
  p.add_argument("--critic-minibatches", type=int, default=d.critic_minibatches)
  p.add_argument("--target-alpha", type=float, default=d.target_alpha,
                 help="target critic <- alpha target + (1 - alpha) critic after each update")
  p.add_argument("--epoch-updates", type=int, default=0, help="updates per epoch (0: about 1/50 of the run)")
  p.add_argument("--stagger", action=argparse.BooleanOptionalAction, default=True,
                 help="spread the envs' episode phases (PPO's --stagger)")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="ControllerConfig override (PPO's --ctrl; with --init ppo: the policy's by default)")
  p.add_argument("--residual-law", default=None, metavar="K,B[,A[,V]]|none",
                 help="the scripted forward-footstep law under the policy (PPO's --residual-law). Default: "
                      "with --init ppo: the policy's, else the task's recipe (PPO's default), so APG and PPO "
                      "train the same action space")
  p.add_argument("--components", default=None, metavar="x,y,yaw",
                 help="the residual components the policy acts on (PPO's --components; default as "
                      "--residual-law's)")
  p.add_argument("--mjx-ls-iterations", type=int, default=0, help="MJX line-search iterations (0: the model's)")
  rf.add_checkpoint_args(p)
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


def resolve(args) -> RunConfig:
  """Validate the arguments and fill in the defaults; returns the run (train.run_config.RunConfig, algo 'apg')."""
  out = pathlib.Path(args.out) if args.out else None
  if args.resume:
    if out is None or not (out / "config.json").exists() or not (rf.has_checkpoints(out) or _members(out)):
      _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {out}/config.json, or seed*/ "
           "folders of --seeds)")
    try:
      run = run_config.load(out, algo="apg")
    except ValueError as e:
      _err(f"--resume: {e}")
    if args.seeds is not None:
      _err("--resume continues the run's own seeds; drop --seeds")
    return arguments.resume_timesteps(dataclasses.replace(run, out=str(out), resume=True), args.timesteps, _err)
  cpu = jax.default_backend() == "cpu"
  demo = cpu and args.envs is None and args.timesteps is None and args.grad_stats is None
  envs = args.envs if args.envs is not None else (CPU_DEMO["envs"] if cpu else 1024)
  steps = args.timesteps if args.timesteps is not None else (CPU_DEMO["timesteps"] if cpu else 16_000_000)
  horizon = args.horizon if args.horizon is not None else (CPU_DEMO["horizon"] if cpu else DEFAULTS.horizon)
  probe = args.probe_envs if args.probe_envs is not None else (0 if cpu else 64)
  if steps <= 0:
    _err(f"--timesteps must be > 0, got {steps}")
  if envs < 1 or horizon < 1:
    _err(f"--envs and --horizon must be >= 1, got {envs}, {horizon}")
  arguments.check_task(args.task, args.mode, _err)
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
    p = shac.load_init(args.init[4:], _err)
    hidden, value_hidden = p["hidden"], p["value_hidden"]
    if (p["task"], p["mode"]) != (args.task, args.mode):
      _err(f"--init {args.init}: a policy of task {p['task']} / mode {p['mode']}, not {args.task} / {args.mode}")
    if not args.ctrl:
      ctrl = p["ctrl"]
    action = p["action"]
  why = tconfig.recipe_error(args.recipe, args.task)
  if why:
    _err(why)
  law, comps = arguments.action_space(args.task, args.residual_law, args.components, _err, default=action,
                                      recipe=args.recipe)
  if ctrl is None:  # before the folder is made: a bad value leaves nothing behind
    ctrl = arguments.controller_overrides(args.task, args.ctrl, _err, recipe=args.recipe)
  if out is None:
    out = pathlib.Path("runs") / f"apg-{args.task}-{args.mode}-{time.strftime('%Y%m%d-%H%M%S')}"
  seeds = arguments.parse_seeds(args.seeds, _err) if args.seeds is not None else [args.seed]
  if len(seeds) > 1 and grad_stats is not None:
    _err("--seeds trains policies; --grad-stats measures one initial policy (give --seed)")
  if grad_stats is None:
    arguments.check_fresh(out, seeds, _err)
  make_out(out, _err)
  apg = dataclasses.replace(
      DEFAULTS, num_envs=envs, horizon=horizon, learning_rate=args.learning_rate,
      critic_learning_rate=args.critic_learning_rate, grad_clip=args.grad_clip, discounting=args.discounting,
      td_lambda=args.td_lambda, critic_iterations=args.critic_iterations, critic_minibatches=args.critic_minibatches,
      target_alpha=args.target_alpha, hidden=hidden, value_hidden=value_hidden)
  return RunConfig(**run_config.OUTSIDE["apg"], algo="apg", task=args.task, mode=args.mode, no_mpc=bool(args.no_mpc),
                   timesteps=int(steps), seed=seeds[0], seeds=seeds, probe_envs=int(probe), out=str(out),
                   episode_length=args.episode_length, epoch_updates=args.epoch_updates, ckpt_every=args.ckpt_every,
                   ckpt_seconds=args.ckpt_seconds, ckpt_envs=args.ckpt_envs, apg=apg, init=args.init, demo=demo,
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


def make_env(run: RunConfig):
  """The run's differentiable env (one MJX Newton iteration, each control step rematerialised)."""
  return envs.make_env(run, _err, differentiable=True)


# ----------------------------------------------------------------------------- training


def _strong(tree):
  """Every leaf a strongly typed array: the compiled window takes exactly these types."""
  return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)


def _from_host(tree):
  """A restored tree as arrays of the kind the training passes (strongly typed, not committed to a device:
  orbax's committed arrays would make the compiled window lower and compile again)."""
  return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), tree)


SUMS = ("episodes", "sum_reward", "length")


def epoch_row(stats: list, trainer) -> dict:
  """The epoch's metrics from the updates' stats (host values): the episode metrics (train.runner.epoch_metrics,
  as PPO's) plus gradient health."""
  s = {k: np.asarray([x[k] for x in stats]) for k in stats[0]}
  ep = {k: float(np.sum(v)) for k, v in s.items() if k in SUMS or k in trainer.metric_keys}
  ep.update({k: float(np.mean(v)) for k, v in s.items() if k == "reward_per_step" or k.startswith("probe/")})
  row = runner.epoch_metrics(ep)
  g = s["grad/norm"][np.isfinite(s["grad/norm"])]
  row.update({"grad/norm": float(np.mean(g)) if g.size else float("nan"),
              "grad/norm_max": float(np.max(g)) if g.size else float("nan"),
              "grad/nonfinite_share": float(np.mean(s["grad/nonfinite"])),
              "train/nonfinite_grads": float(np.sum(s["grad/nonfinite"]))})
  row.update({k: float(np.mean(v)) for k, v in s.items() if k.startswith(("loss/", "critic/"))})
  return row


class APG(runner.Algorithm):
  """train.apg's algorithm for train.runner: the SHAC updates of a train.shac.SHACLearner (the members vmapped in
  one program: one run, a population of one, or the seeds of --seeds), run on the host epoch_updates at a time;
  each member keeps its own folder, metrics, TensorBoard, checkpoints and outputs."""

  cli = "train.apg"

  def __init__(self, learner, members: list, population: str | None = None, run: RunConfig | None = None):
    self.learner, self.members = learner, members
    self.run = members[0]
    self.population, self.top = population, run  # a --seeds run's own folder and run
    self.seeds = population is not None  # a --seeds run: <out>/seed<S> (its messages name the seeds)
    n_updates = -(-self.run.timesteps // learner.steps_per_update)
    self.epoch_updates = self.run.epoch_updates or max(1, -(-n_updates // 50))

  def _start(self, m: RunConfig, mgr):
    """One member's starting point (training state, key, epoch, env states), fresh or from its newest checkpoint."""
    lrn, out = self.learner, pathlib.Path(m.out)
    k_init, key = jax.random.split(jax.random.PRNGKey(m.seed))
    init = None if m.resume or m.init == "zero" else shac.init_params(lrn, m.init[4:], k_init, _err)
    ts = lrn.init_state(k_init, init)
    epoch0, env_state = 0, None
    if m.resume:
      env_shape = jax.eval_shape(lrn.reset_envs, key)
      ts, key, epoch0, env_state = rf.restore_checkpoint(mgr, ts, key, env_shape)
      ts, key, env_state = _from_host((ts, key, env_state))
      print(f"resumed {out} at {rf.env_steps(ts)} env steps (epoch {epoch0})"
            f"{rf.NEW_EPISODES if env_state is None else ''}", flush=True)
    if env_state is None:
      key, k_env = jax.random.split(jax.random.fold_in(key, epoch0))
      env_state = lrn.reset_envs(k_env)
    return ts, key, epoch0, _strong(jax.tree_util.tree_map(jnp.asarray, env_state))

  def start(self, mgrs):
    starts = [self._start(m, mgr) for m, mgr in zip(self.members, mgrs)]
    steps0 = [rf.env_steps(s[0]) for s in starts]
    if len(set(steps0)) > 1:
      _err(f"the seeds are at different env steps ({', '.join(map(str, steps0))}) and train in one program; resume "
           f"each alone with --out {pathlib.Path(self.members[0].out).parent}/seed<S>")
    ts, key, env_state = (rf.stack([s[i] for s in starts]) for i in (0, 1, 3))
    return runner.State(ts=ts, host=ts, env=env_state, key=key), starts[0][2]

  def header(self, state) -> str:
    run, lrn, c = self.run, self.learner, self.run.apg
    law = run.residual_law
    prior = f" (on the scripted law {','.join(f'{x:g}' for x in law)})" if law else ""
    if run.components and len(run.components) < 3:
      prior += f" (acting on {','.join(run.components)} only)"
    seeds = ",".join(str(m.seed) for m in self.members)
    who = f"seeds {seeds} vmapped in one program, each " if self.seeds else ""
    return (f"task {run.task} mode {run.mode}{prior}: APG (SHAC) {who}with {c.num_envs} envs"
            f"{f' + {2 * lrn.n_probe} probe envs' if lrn.n_probe else ''}, horizon {c.horizon} "
            f"({lrn.steps_per_update} env steps/update), {self.epoch_updates} updates/epoch, init {run.init}; "
            f"target {run.timesteps} env steps -> {', '.join(m.out for m in self.members)}")

  def prepare(self, state):
    """The window's trace and compilation, ahead of the first update (times and memory printed)."""
    reused = bool(self.learner.compile_info)
    info = self.learner.compile(_strong(state.ts), state.env)
    mem = (f"; memory {info['temp_mib']:.0f} MiB temporaries, {info['per_env_mib']:.2f} MiB per env"
           if "per_env_mib" in info else "")
    pols = f", {len(self.members)} policies" if self.seeds else ""
    print(f"window (forward + reverse through {self.run.apg.horizon} steps{pols}) "
          f"{'reused: ' if reused else ''}traced in {info['trace_s']:.0f} s, compiled in {info['compile_s']:.0f} s"
          f"{mem}", flush=True)

  def epoch(self, state):
    ts, env_state, key, stats = state.ts, state.env, state.key, []
    for _ in range(self.epoch_updates):
      key, k = runner.split(key)
      ts, env_state, s = self.learner.update(_strong(ts), env_state, k)
      stats.append(s)
    return runner.State(ts=ts, host=ts, env=env_state, key=key), jax.device_get(stats)

  def rows(self, stats, state, epoch: int, dt: float) -> list:
    peak = (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    rows = []
    for i in range(len(self.members)):
      row = epoch_row([self.part(s, i) for s in stats], self.learner)
      row.update(env_steps=rf.env_steps(self.part(state.host, i)), epoch=epoch,
                 sps=self.epoch_updates * self.learner.steps_per_update / dt, wall_s=dt)
      if peak is not None:
        row["device_peak_mib"] = peak / 2**20
      rows.append(row)
    return rows

  def progress(self, rows: list, bar: bool) -> str:
    msgs = []
    for m, row in zip(self.members, rows):
      msg = (f"{row['sps']:.0f} steps/s, r/step {row['train/reward_per_step']:.4f}, |g| {row['grad/norm']:.3g}, "
             f"non-finite {row['grad/nonfinite_share']:.2f}, critic {row['loss/critic']:.3g}")
      if "probe/gain_per_step" in row:
        msg += f", gain/step {row['probe/gain_per_step']:+.4f}"
      msgs.append(f"seed {m.seed}: {msg}" if self.seeds else msg)
    return (" | " if bar else "; ").join(msgs)

  def write_outputs(self, i: int, ts, history: list):
    """policy.npz (mjx_draco.policy's exporter), config.json, learning_curve.png (as PPO's) and gradients.png."""
    from mjx_draco import policy as pol

    run, lrn, out = self.members[i], self.learner, pathlib.Path(self.members[i].out)
    info = lrn.env.config_dict()
    steps = rf.env_steps(ts)
    pol.export_npz(out / "policy.npz", lrn.params(ts), info, clip_obs=run.apg.clip_obs,
                   extra=dict(env_steps=steps, run=run.out, algo="apg"))
    rf.write_config(out, run=run, env=info, env_steps=steps, skipped_updates=int(ts.skipped),
                    updates=int(ts.updates), compile=lrn.compile_info)
    rf.plot_curve(history, out / "learning_curve.png")
    gradients.plot_gradients(history, out / "gradients.png")

  def saved(self, state, histories: list):
    if self.population is not None:
      rf.write_population(pathlib.Path(self.population), self.top, self.members, histories)

  def where(self) -> str:
    out = pathlib.Path(self.members[0].out)
    return str(out.parent) if self.seeds else str(out)

  def stopped(self, reason: str, steps: int) -> str:
    return f"stopped by {reason} at {steps} env steps; continue with: python -m train.apg --resume --out {self.where()}"

  def done(self, state, steps: int, seconds: float) -> str:
    states = [self.part(state.host, i) for i in range(len(self.members))]
    skipped = ", ".join(f"{int(t.skipped)}" for t in states)
    return (f"done: {steps} env steps{' per policy' if self.seeds else ''} in {seconds:.0f} s ({skipped} of "
            f"{int(states[0].updates)} updates skipped for non-finite gradients); wrote "
            f"{self.where()}{'/seed<S>' if self.seeds else ''}/policy.npz, config.json, learning_curve.png, "
            f"gradients.png, metrics.jsonl, checkpoints/")


def train(run: RunConfig | dict, progress: bool = True, env=None, time_limit: float | None = None, trainer=None,
          clock_after_compile: bool = False):
  """Run (or resume) an APG training (train.runner's loop); returns (learner, training state, history). A learner
  built for the same settings may be passed in as `trainer` (its compiled window is reused). time_limit counts
  from the call, or with clock_after_compile from the end of the window's compilation."""
  run = run_config.coerce(run)  # a dict: config.json's "run" layout (RunConfig.from_dict)
  trainer = trainer or shac.SHACLearner(run, env or make_env(run))
  state, histories = runner.train(APG(trainer, [run]), progress, time_limit, None, clock_after_compile)
  return trainer, rf.member(state.host, 0), histories[0]  # a population of one: its state without the axis


def train_seeds(run: RunConfig | dict, progress: bool = True, env=None, time_limit: float | None = None):
  """--seeds: every seed's run (train.run_folder.member_runs: <out>/seed<S>) vmapped in one program, so the window
  is traced and compiled once and the seeds share the device (as PPO's --seeds); each seed's folder is
  its own run (resumable alone); <out>/config.json names them (for --resume) and <out>/learning_curves.png
  shows their spread. time_limit counts from the end of the compilation. Returns (learner, [training state
  per seed], [history per seed])."""
  run = run_config.coerce(run)
  out = pathlib.Path(run.out)
  members = rf.member_runs(dataclasses.replace(run, resume=False))
  for m in members:
    pathlib.Path(m.out).mkdir(parents=True, exist_ok=True)
  members = [dataclasses.replace(m, resume=run.resume and rf.has_checkpoints(pathlib.Path(m.out))) for m in members]
  trainer = shac.SHACLearner(members[0], env or make_env(run), population=len(members))
  rf.write_population(out, run, members, [])
  algo = APG(trainer, members, population=str(out), run=run)
  state, histories = runner.train(algo, progress, time_limit, clock_after_compile=True)
  print(f"done: {len(members)} seeds; wrote {out}/seed<S>/ and {out}/learning_curves.png", flush=True)
  return trainer, [algo.part(state.host, i) for i in range(len(members))], histories


def main(argv=None):
  args = parse_args(argv)
  arguments.check_time_limit(args.time_limit, _err)
  run = resolve(args)
  if run.grad_stats:
    trainer = shac.SHACLearner(dataclasses.replace(run, probe_envs=0), make_env(run))
    k_init, key = jax.random.split(jax.random.PRNGKey(run.seed))
    init = None if run.init == "zero" else shac.init_params(trainer, run.init[4:], k_init, _err)
    gradients.grad_stats(trainer, trainer.init_state(k_init, init), key, run.grad_stats, run.grad_batches,
                         pathlib.Path(run.out))
    return 0
  if run.demo:
    print(f"CPU-only machine and no --envs/--timesteps: running a small complete demo training "
          f"({run.apg.num_envs} envs, horizon {run.apg.horizon}, {run.timesteps} env steps); "
          f"pass --envs/--timesteps for a real run", flush=True)
  if len(run.seeds) > 1:
    train_seeds(run, progress=not args.no_progress, env=make_env(run), time_limit=args.time_limit)
  else:
    train(run, progress=not args.no_progress, env=make_env(run), time_limit=args.time_limit)
  return 0


if __name__ == "__main__":
  sys.exit(main())
