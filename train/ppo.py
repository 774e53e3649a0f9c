"""Train the residual footstep policy with brax's PPO (losses, unrolls, normaliser, wrappers).

  python -m train.ppo --envs 4096 --task forward --mode high --timesteps 16000000 --seed 0 --out runs/fwd
  python -m train.ppo --resume --out runs/fwd [--timesteps 32000000]
  python -m train.ppo --envs 8192 --devices 2 ...  # data-parallel over 2 local GPUs (default: all of them)
  python -m train.ppo                       # CPU only: a small complete demo run (says so)

The loop is brax's PPO (`ppo_losses.compute_ppo_loss`, an unroll like `acting.generate_unroll`, running
observation statistics, `envs.training.wrap`; the compiled learner is train.trainer.PPOLearner), driven by
train.runner's loop (shared with train.apg) instead of through `ppo.train` so that the FULL training state
(params, Adam state, normaliser, env-step count, rng) is checkpointed with orbax and a resumed run continues
where it stopped (brax's own checkpoints keep inference params only). One jitted epoch = several updates;
nothing syncs with the host inside it. After each epoch: the progress bar (env steps/s, reward per step, episode
length and reward of the episodes that ended), TensorBoard scalars (every reward term as `reward/<term>`,
episode sums), a line of `metrics.jsonl`; at each checkpoint and at the end: `checkpoints/`, `policy.npz`,
`config.json` and `learning_curve.png` in the run folder. A checkpoint also holds the env states and the loop
key, so a resumed run continues exactly as the uninterrupted one would (checkpoints without env states, from
older runs, resume with new episodes); a damaged newest checkpoint is skipped for the one before.

Several local devices (`--devices N`, default all of them) train data-parallel the way brax's
`ppo.train` does: each device steps envs / N envs, the epoch is `jax.pmap`ed over the axis `i`,
every minibatch of batch_size trajectories is split evenly over the devices, gradients and the
observation statistics are averaged across devices, and the params stay replicated. The
hyperparameters keep their global meaning (--envs, --batch-size and env steps count all devices),
so N devices run the same algorithm on N times the hardware. Checkpoints and `policy.npz` hold
one un-replicated copy (device 0), whatever N; one device takes the plain `jax.jit` path.
"""

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import numpy as np

from mjx_draco.config import make_out
from train import config as tconfig
from train import run_config, runner
from train import run_folder as rf
from train.arguments import (
  action_space,
  adapt_batch,
  check_devices,
  check_fresh,
  check_ppo_numbers,
  check_task,
  check_task_population,
  check_time_limit,
  controller_overrides,
  parse_seeds,
  parse_tasks,
  parse_widths,
  resume_timesteps,
)
from train.envs import make_env
from train.run_config import RunConfig
from train.trainer import PPOLearner

CPU_DEMO = dict(envs=16, timesteps=16384)
SNAPSHOTS = run_config.SNAPSHOTS


def _err(msg):
  raise SystemExit(f"train.ppo: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  d = tconfig.ppo_config()
  p.add_argument("--envs", type=int, default=None, help="parallel envs (default 4096; 16 on a CPU-only machine)")
  p.add_argument("--task", default="forward", metavar="TASK[,TASK...]",
                 help="the task (mjx_draco.tasks.TASKS), or several of one controller and action space: a population "
                      "over tasks x --seeds in one program, each policy in <out>/<task>/seed<S> (default forward)")
  p.add_argument("--recipe", default=tconfig.DEFAULT_RECIPE, choices=tuple(tconfig.RECIPES),
                 help="named recipe (train.config.RECIPES): the controller, action components, exploration and "
                      "budget a run starts from; any flag given wins over it. 'paper' (default): "
                      f"{tconfig.PAPER.about}; 'tuned' (an ablation, forward tasks): {tconfig.TUNED.about}")
  p.add_argument("--mode", default="high", help="high (114 Hz, one MPC call) or low (one footstep)")
  p.add_argument("--no-mpc", action="store_true", help="RL only: the action is the footstep (no MPC prior)")
  p.add_argument("--timesteps", type=int, default=None,
                 help=f"env steps per policy (default: the recipe's, {tconfig.PAPER.timesteps} for 'paper', "
                      f"{tconfig.TUNED.timesteps} for 'tuned'; {tconfig.LOW_TIMESTEPS} with --mode low; 16384 on CPU)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--seeds", default=None, metavar="S0,S1,...",
                 help="train one independent policy per seed in ONE compiled program (vmapped training states, "
                      "--envs envs each); --out DIR gets DIR/seed<S>/ per seed and DIR/learning_curves.png")
  p.add_argument("--probe-envs", type=int, default=None,
                 help="extra envs per policy stepped with the zero residual and with the deterministic policy, "
                      "their reward per step logged (probe/*) so the curve shows the gain over the MPC "
                      "(default 64; 4 on a CPU-only machine; 0: none)")
  p.add_argument("--out", default=None, help="run folder (default runs/<task>-<mode>-<time>)")
  p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps per episode (0: 1120 high / 35 low)")
  p.add_argument("--unroll-length", type=int, default=d.unroll_length)
  p.add_argument("--batch-size", type=int, default=None, help=f"trajectories per minibatch (default {d.batch_size} "
                 "at 4096 envs; adapted to the env count unless given)")
  p.add_argument("--num-minibatches", type=int, default=None)
  p.add_argument("--updates-per-batch", type=int, default=d.num_updates_per_batch)
  p.add_argument("--learning-rate", type=float, default=d.learning_rate)
  p.add_argument("--lr-end", type=float, default=d.lr_end, metavar="F",
                 help="learning rate linear in env steps to F x --learning-rate at --timesteps (default 1: constant)")
  p.add_argument("--policy-hidden", default=",".join(map(str, d.policy_hidden)), metavar="W,W",
                 help="the policy MLP's hidden layer widths (default %(default)s)")
  p.add_argument("--value-hidden", default=",".join(map(str, d.value_hidden)), metavar="W,W",
                 help="the value MLP's hidden layer widths (default %(default)s)")
  p.add_argument("--discounting", type=float, default=d.discounting)
  p.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
  p.add_argument("--entropy-cost", type=float, default=d.entropy_cost)
  p.add_argument("--init-noise-std", type=float, default=None,
                 help="initial exploration std in action units, x the residual scale (default: the recipe's, "
                      f"{tconfig.PAPER.init_noise_std} for 'paper', {tconfig.TUNED.init_noise_std} for 'tuned')")
  p.add_argument("--noise", default=d.noise, choices=("footstep", "step"),
                 help=f"exploration noise held for a footstep (redrawn after each leg switch) or drawn every RL "
                      f"step as in brax (default {d.noise})")
  p.add_argument("--noise-schedule", default=None, metavar="START:END",
                 help="exploration std annealed linearly from START to END (action units) over --timesteps and not "
                      "learned (the paper's scheduled sigma); default: a learned std from --init-noise-std")
  p.add_argument("--epoch-updates", type=int, default=0, help="updates per jitted epoch (0: about 1/50 of the run)")
  p.add_argument("--devices", type=int, default=None,
                 help="local devices to spread the envs over (default: all, jax.local_device_count())")
  p.add_argument("--stagger", action=argparse.BooleanOptionalAction, default=True,
                 help="spread the envs' episode phases (default on): each first episode is cut after a random "
                      "share of --episode-length, so later resets (and an update's samples) are out of phase")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="ControllerConfig override, e.g. --ctrl wbc_cfg.rho_segments=1 (repeatable; recorded in the "
                      "run and the exported policy, so eval.compare / eval.rollout --policy use the same controller). "
                      "After the recipe's (paper: " f"{' '.join(tconfig.PAPER.ctrl)}; tuned: "
                      f"{' '.join(tconfig.TUNED.ctrl)}), which --ctrl can set back")
  p.add_argument("--reward", action="append", default=[], metavar="NAME=VALUE",
                 help="training reward override, a tasks.RewardConfig field, e.g. --reward s_pi=0.1 (the authors' "
                      "r_pi width; repeatable; recorded in the run). Evaluations score every policy with the "
                      "task's own reward, so returns stay comparable across recipes")
  p.add_argument("--residual-law", default=None, metavar="K,B[,A[,V]]|none",
                 help="a scripted forward-footstep law under the policy, dx = B + A v_cmd + K (v - v_cmd) m, the A "
                      "term only at v_cmd >= V (tools.residual_laws): the env adds it to the action, the policy "
                      "learns a correction on top (recorded; eval.compare's zero residual stays the MPC alone, the "
                      "probes' is the law). Default: the recipe's (none in both); 'none': no law")
  p.add_argument("--components", default=None, metavar="x,y,yaw",
                 help="the residual components the policy acts on, the others held at zero (recorded in the run and "
                      "the exported policy). Default: the recipe's (paper: x,y,yaw; tuned: x)")
  p.add_argument("--cmd-tilt", type=float, default=0.0, metavar="K",
                 help="training commands drawn with density (or level probability) exp(K |x|), x in [-1, 1] the "
                      "command's place in the task's range (0: evenly, the task's own draw; evaluations keep theirs)")
  p.add_argument("--action-filter", type=float, default=1.0, metavar="ALPHA",
                 help="high frequency: the action low-pass filtered before it acts, alpha new + (1 - alpha) previous "
                      "(recorded; evaluations apply it too; default 1: none)")
  p.add_argument("--mjx-iterations", type=int, default=0, help="MJX Newton iterations (0: the model's, 3)")
  p.add_argument("--mjx-ls-iterations", type=int, default=0, help="MJX line-search iterations (0: the model's, 5)")
  p.add_argument("--physics", default="jax", choices=("jax", "warp"),
                 help="the training env's physics: MJX's JAX implementation (default) or MuJoCo Warp through MJX "
                      "(needs warp-lang; one device, flat-floor tasks; evaluations run the JAX physics)")
  rf.add_checkpoint_args(p)
  p.add_argument("--snapshots", type=int, default=SNAPSHOTS, metavar="N",
                 help=f"export the policy N times, evenly over --timesteps, to snapshots/policy_<env steps>.npz "
                      f"(default {SNAPSHOTS}; 0: none), the candidates eval.select rates on held-out episodes")
  p.add_argument("--select", action=argparse.BooleanOptionalAction, default=None,
                 help="after training, rate every snapshot on the select split's held-out episodes (eval.select) and "
                      "make the best one policy.npz (default: on a GPU; off on a CPU-only machine)")
  p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines instead)")
  p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                 help="stop after the epoch that would otherwise end past SECONDS of wall time (compile included), "
                      "checkpointed and exported; --resume continues it. SIGTERM/SIGINT stop the same way")
  from mjx_draco.config import glue_negative_lists  # pylint: disable=import-outside-toplevel

  return p.parse_args(glue_negative_lists(argv, ("--residual-law",)))


def _resume(args, out) -> RunConfig:
  """--resume: the run of `out`'s config.json (train.run_config.load), its folder now `out`, with the new target and
  device count (runs before --devices trained on one: run_config.LEGACY)."""
  cfg_path = out / "config.json"
  if not cfg_path.exists():
    _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {cfg_path})")
  try:
    run = run_config.load(out, algo="ppo")
  except ValueError as e:
    _err(f"--resume: {e}")
  run = dataclasses.replace(run, out=str(out))  # the folder given now, wherever the run was made
  if not all(rf.has_checkpoints(pathlib.Path(m.out)) for m in rf.member_runs(run)):
    _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {cfg_path})")
  run = resume_timesteps(run, args.timesteps, _err)
  if args.devices is not None:  # the checkpoint is un-replicated: any count that splits the batch
    run = dataclasses.replace(run, devices=args.devices)
  elif run.devices > jax.local_device_count():
    _err(f"--resume: {out} trained on {run.devices} devices, this host has {jax.local_device_count()}; "
         f"pass --devices N to continue on N of them")
  c = run.ppo
  check_devices(run.devices, c.num_envs, _err, c.batch_size, c.num_minibatches)
  return dataclasses.replace(run, resume=True)


def resolve(args) -> RunConfig:
  """Validate the arguments and fill in the defaults; returns the run (train.run_config.RunConfig, whose to_dict
  config.json stores)."""
  from mjx_draco import tasks

  out = pathlib.Path(args.out) if args.out else None
  if args.resume:
    if out is None:
      _err("--resume needs --out RUN_FOLDER")
    return _resume(args, out)
  cpu = jax.default_backend() == "cpu"
  names = parse_tasks(args.task, _err)
  task = names[0]
  for t in names:
    check_task(t, args.mode, _err)
  if len(names) > 1:
    check_task_population(names, args.recipe, args.residual_law, args.components, args.ctrl, args.no_mpc, _err)
  why = tconfig.recipe_error(args.recipe, task)
  if why:
    _err(why)
  recipe = tconfig.get_recipe(args.recipe, task)
  demo = cpu and args.envs is None and args.timesteps is None
  envs = args.envs if args.envs is not None else (CPU_DEMO["envs"] if cpu else 4096)
  gpu_steps = recipe.timesteps if args.mode == "high" else tconfig.LOW_TIMESTEPS
  steps = args.timesteps if args.timesteps is not None else (CPU_DEMO["timesteps"] if cpu else gpu_steps)
  std = args.init_noise_std if args.init_noise_std is not None else recipe.init_noise_std
  schedule = args.noise_schedule if args.noise_schedule is not None else recipe.noise_schedule
  check_ppo_numbers(args, steps, envs, std, schedule, _err)
  if (args.batch_size is None) != (args.num_minibatches is None):
    _err("give both --batch-size and --num-minibatches, or neither (then they adapt to --envs)")
  seeds = parse_seeds(args.seeds, _err) if args.seeds is not None else [args.seed]
  if len(seeds) > 1 and args.devices is not None and args.devices > 1:
    _err("--seeds trains its policies on one device (vmapped); drop --devices or pass --devices 1")
  n_dev = 1 if len(seeds) > 1 else (args.devices if args.devices is not None else jax.local_device_count())
  if args.physics == "warp":
    from mjx_draco import robot  # pylint: disable=import-outside-toplevel

    for t in names:
      if tasks.get_task(t).slope_deg:
        _err(f"--physics warp runs flat floors only; task '{t}' tilts the floor (train it with --physics jax)")
    if n_dev > 1:
      _err("--physics warp trains on one device (pass --devices 1)")
    why = robot.warp_available()
    if why:
      _err(f"--physics warp: {why}")
  check_devices(n_dev, envs, _err)
  probe = args.probe_envs if args.probe_envs is not None else (4 if cpu else 64)
  if probe < 0:
    _err(f"--probe-envs must be >= 0, got {probe}")
  if args.batch_size is None:
    bs, nmb = adapt_batch(envs, args.unroll_length, steps, n_dev)
  else:
    bs, nmb = args.batch_size, args.num_minibatches
    msg = tconfig.batch_error(envs, bs, nmb)
    if msg:
      _err(msg)
    check_devices(n_dev, envs, _err, bs, nmb)
  from mjx_draco import config  # pylint: disable=import-outside-toplevel

  law, comps = action_space(task, args.residual_law, args.components, _err, recipe=args.recipe)

  ctrl = controller_overrides(task, args.ctrl, _err, recipe=args.recipe)  # before the folder is made
  try:
    for t in names:
      tasks.check_task(dataclasses.replace(tasks.get_task(t), cmd_tilt=args.cmd_tilt))
    reward = config.parse(args.reward, tasks.RewardConfig(), "--reward")
  except ValueError as e:
    _err(str(e))
  if out is None:
    out = pathlib.Path("runs") / f"{'_'.join(names)}-{args.mode}-{time.strftime('%Y%m%d-%H%M%S')}"
  check_fresh(out, seeds, _err)
  make_out(out, _err)
  ppo = dataclasses.replace(
      tconfig.ppo_config(), num_envs=envs, unroll_length=args.unroll_length, batch_size=bs, num_minibatches=nmb,
      num_updates_per_batch=args.updates_per_batch, learning_rate=args.learning_rate, discounting=args.discounting,
      gae_lambda=args.gae_lambda, entropy_cost=args.entropy_cost, init_noise_std=std, noise=args.noise,
      noise_schedule=schedule, lr_end=float(args.lr_end),
      policy_hidden=parse_widths(args.policy_hidden, "--policy-hidden", _err),
      value_hidden=parse_widths(args.value_hidden, "--value-hidden", _err))
  population = tuple(names) if len(names) > 1 else ()  # --task A,B
  return RunConfig(task=task, tasks=population, mode=args.mode, no_mpc=bool(args.no_mpc), timesteps=int(steps),
                   seed=seeds[0], seeds=seeds, probe_envs=int(probe), out=str(out), episode_length=args.episode_length,
                   epoch_updates=args.epoch_updates, ckpt_every=args.ckpt_every, ckpt_seconds=args.ckpt_seconds,
                   ckpt_envs=args.ckpt_envs, ppo=ppo, demo=demo, resume=False, devices=n_dev,
                   stagger=bool(args.stagger), ctrl=ctrl, reward=reward, residual_law=law, components=comps,
                   cmd_tilt=float(args.cmd_tilt), action_filter=float(args.action_filter),
                   solver_iterations=args.mjx_iterations,
                   solver_ls_iterations=args.mjx_ls_iterations, physics=args.physics, recipe=recipe,
                   snapshot_every=int(max(1, steps // args.snapshots)) if args.snapshots else 0,
                   select=bool(args.select if args.select is not None else not cpu))


# ----------------------------------------------------------------------------- main


class PPO(runner.Algorithm):
  """train.ppo's algorithm for train.runner: the epochs of a train.trainer.PPOLearner (one jitted or pmapped
  epoch of several updates), its metrics rows, progress text, snapshots and outputs."""

  cli = "train.ppo"

  def __init__(self, run: RunConfig, learner: PPOLearner):
    self.run, self.learner = run, learner
    self.members, self.env_axis = rf.member_runs(run), learner.env_axis

  def start(self, mgrs):
    """Every tree with the policy axis; each policy's checkpoint holds its slice (the layout of a run before it)."""
    lrn, members = self.learner, self.members
    keys = [jax.random.split(jax.random.PRNGKey(m.seed)) for m in members]  # (init, loop) per policy
    ts = lrn.init_state(rf.stack([k[0] for k in keys]))
    key = rf.stack([k[1] for k in keys])
    epoch0, env_state = 0, None
    if self.run.resume:
      env_shape = jax.eval_shape(lrn.reset_envs, key)  # the layout of this run's env states
      restored = [rf.restore_checkpoint(mgr, rf.member(ts, i), rf.member(key, i), lrn.env_member(env_shape, i))
                  for i, mgr in enumerate(mgrs)]
      epochs = {r[2] for r in restored}
      if len(epochs) > 1:
        _err(f"--resume: the seeds' checkpoints are at different epochs {sorted(epochs)}")
      ts, key, epoch0 = rf.stack([r[0] for r in restored]), rf.stack([r[1] for r in restored]), restored[0][2]
      exact = all(r[3] is not None for r in restored)
      if exact:  # the env states and the key as the uninterrupted run had them: the same continuation
        env_state = lrn.place_envs([r[3] for r in restored])
      print(f"resumed {self.run.out} at {rf.env_steps(rf.member(ts, 0))} env steps (epoch {epoch0})"
            f"{'' if exact else rf.NEW_EPISODES}", flush=True)
    if env_state is None:
      key, k_env = runner.split(jax.vmap(jax.random.fold_in, in_axes=(0, None))(key, epoch0))
      env_state = lrn.reset_envs(k_env)
    return runner.State(ts=lrn.replicate(ts), host=ts, env=env_state, key=key), epoch0

  def header(self, state) -> str:
    run, lrn, c, pop = self.run, self.learner, self.run.ppo, len(self.members)
    n_dev = lrn.n_devices
    on_devices = f" ({c.num_envs // n_dev} on each of {n_dev} devices)" if n_dev > 1 else ""
    who = ", ".join(f"{m.task} {m.seed}" if run.tasks else str(m.seed) for m in self.members)
    seeds = f"{pop} policies ({'' if run.tasks else 'seeds '}{who}) of " if pop > 1 else ""
    probes = f" + {2 * lrn.n_probe} probe envs" if lrn.n_probe else ""
    prior = " (no MPC prior)" if run.no_mpc else ""
    if run.residual_law:
      prior += f" (on the scripted law {','.join(f'{x:g}' for x in run.residual_law)})"
    if run.ctrl:
      prior += f" (controller {json.dumps(run.ctrl, separators=(',', ':'))})"
    if run.components and len(run.components) < 3:  # (runs before --components act on all three)
      prior += f" (acting on {','.join(run.components)} only)"
    if run.cmd_tilt:
      prior += f", commands tilted to the fast end (exp({run.cmd_tilt:g} |x|))"
    if run.action_filter != 1.0:
      prior += f", actions low-pass filtered (alpha {run.action_filter:g})"
    if run.physics != "jax":
      prior += f", physics MuJoCo Warp (contact buffer of {lrn.env.worlds} envs)"
    task = ",".join(run.tasks or (run.task,))
    return (f"task {task} mode {run.mode}{prior}: {seeds}{c.num_envs} envs{probes}{on_devices}, "
            f"{lrn.steps_per_update} samples/update (batch {c.batch_size} x {c.num_minibatches} minibatches x "
            f"unroll {c.unroll_length}), {lrn.epoch_updates} updates/epoch, episode {lrn.episode_length} steps"
            f"{' (staggered first episodes)' if run.stagger else ''}; "
            f"target {run.timesteps} env steps{' each' if pop > 1 else ''} -> {run.out}")

  def epoch(self, state):
    key, k_ep = runner.split(state.key)
    ts, env_state, stats = self.learner.epoch(state.ts, state.env, k_ep)
    stats = jax.device_get(stats)
    return runner.State(ts=ts, host=self.learner.unreplicate(ts), env=env_state, key=key), stats

  def rows(self, stats, state, epoch: int, dt: float) -> list:
    lrn, n = self.learner, rf.env_steps(self.part(state.host, 0))
    rows = []
    for i in range(len(self.members)):
      row = runner.epoch_metrics(rf.member(stats, i))
      row.update(env_steps=n, epoch=epoch, sps=len(self.members) * lrn.epoch_updates * lrn.steps_per_update / dt,
                 wall_s=dt)
      rows.append(row)
    return rows

  def progress(self, rows: list, bar: bool) -> str:
    mean = lambda k: float(np.mean([r.get(k, np.nan) for r in rows]))  # noqa: E731
    gain = f", gain/step {mean('probe/gain_per_step'):+.4f}" if self.learner.n_probe else ""
    if bar:
      return (f"{rows[0]['sps']:.0f} steps/s, r/step {mean('train/reward_per_step'):.3f}{gain}, "
              f"ep_len {mean('train/episode_length'):.0f}, ep_r {mean('train/episode_reward'):.2f}")
    return (f"{rows[0]['sps']:.0f} steps/s, r/step {mean('train/reward_per_step'):.4f}{gain}, "
            f"ep_len {mean('train/episode_length'):.1f}")

  def snapshot(self, i: int, ts):
    rf.write_snapshot(pathlib.Path(self.members[i].out), self.members[i], self.learner, ts)

  def write_outputs(self, i: int, ts, history: list):
    rf.write_outputs(pathlib.Path(self.members[i].out), self.members[i], self.learner, ts, history)

  def saved(self, state, histories: list):
    """With several seeds also the run's own config.json (for --resume) and the learning curves with their spread."""
    if len(self.members) > 1:  # a --seeds (or --task A,B) run's own folder
      steps = rf.env_steps(self.part(state.host, 0))
      groups = rf.task_groups(self.run)  # --task A,B: curves per task only (a band over tasks would mean nothing)
      rf.write_population(pathlib.Path(self.run.out), self.run, self.members, [] if groups else histories,
                          env_steps=steps)
      for sub, idx in groups:  # <out>/<task> as a --seeds run of its own
        rf.write_population(pathlib.Path(sub.out), sub, [self.members[i] for i in idx],
                            [histories[i] for i in idx if i < len(histories)], env_steps=steps)

  def finish(self, state):
    if self.learner.axis is not None:
      from brax.training import pmap

      pmap.assert_is_replicated(state.ts, "train.ppo: the devices' training states diverged")

  def stopped(self, reason: str, steps: int) -> str:
    if steps >= self.run.timesteps:
      return ""
    return (f"stopped by {reason} at {steps} of {self.run.timesteps} env steps (checkpointed); continue with: "
            f"python -m train.ppo --resume --out {self.run.out}")

  def done(self, state, steps: int, seconds: float) -> str:
    pop, out = len(self.members), self.run.out
    where = f"{out}/<task>/seed<S>/" if rf.task_groups(self.run) else f"{out}/seed<S>/" if pop > 1 else f"{out}/"
    return (f"done: {steps} env steps{' per policy' if pop > 1 else ''} in {seconds:.0f} s; wrote {where}policy.npz, "
            f"config.json, learning_curve.png, metrics.jsonl, "
            f"checkpoints/{' and ' + str(out) + '/learning_curves.png' if pop > 1 else ''}")


def train(run: RunConfig | dict, progress: bool = True, env=None, time_limit: float | None = None):
  """Run (or resume) a training of one policy, or of one per seed of run.seeds in one program (train.runner's
  loop); returns (learner, un-replicated training state (stacked over seeds; one policy's alone), history (a list
  per seed for several)). time_limit: seconds of wall time from the call, compilation included (runner.train)."""
  t_start = time.time()
  run = run_config.coerce(run)  # a dict: config.json's "run" layout (RunConfig.from_dict)
  for m in rf.member_runs(run):
    pathlib.Path(m.out).mkdir(parents=True, exist_ok=True)
  learner = PPOLearner(run, env=env)
  mjx_draco.compat.warn_cpu_stall(learner.pop * (learner.n_envs + 2 * learner.n_probe), "train.ppo")
  state, histories = runner.train(PPO(run, learner), progress=progress, time_limit=time_limit, t_start=t_start)
  one = len(histories) == 1  # one policy: its state without the policy axis, as before the axis
  return learner, (rf.member(state.host, 0) if one else state.host), (histories[0] if one else histories)


def main(argv=None):
  args = parse_args(argv)
  check_time_limit(args.time_limit, _err)
  run = resolve(args)
  if run.demo:
    print(f"CPU-only machine and no --envs/--timesteps: running a small complete demo training "
          f"({run.ppo.num_envs} envs, {run.timesteps} env steps); pass --envs/--timesteps for a real run",
          flush=True)
  env = make_env(run, _err)
  try:
    train(run, progress=not args.no_progress, env=env, time_limit=args.time_limit)
  except rf.CheckpointError as e:
    _err(str(e))
  if run.select and run.snapshot_every:  # eval.select in its own process: train/ imports no eval/
    import os  # pylint: disable=import-outside-toplevel
    import subprocess  # pylint: disable=import-outside-toplevel

    for folder in [sub.out for sub, _ in rf.task_groups(run)] or [run.out]:  # --task A,B: each task's seeds
      cmd = [sys.executable, "-m", "eval.select", "--run", folder, "--episode-length", str(run.episode_length)]
      print(f"rating the snapshots on the select split: {' '.join(cmd[1:])}", flush=True)
      # this process keeps its device memory pool: the child takes what it needs rather than a preallocated share
      child_env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
      if subprocess.run(cmd, check=False, env=child_env).returncode:
        _err(f"eval.select failed; the run is complete; choose by hand with python -m eval.select --run {folder}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
