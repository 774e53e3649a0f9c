"""Train the residual footstep policy with brax's PPO (losses, unrolls, normaliser, wrappers).

  python -m train.ppo --envs 4096 --task forward --mode high --timesteps 16000000 --seed 0 --out runs/fwd
  python -m train.ppo --resume --out runs/fwd [--timesteps 32000000]
  python -m train.ppo --envs 8192 --devices 2 ...  # data-parallel over 2 local GPUs (default: all of them)
  python -m train.ppo                       # CPU only: a small complete demo run (says so)

The loop is brax's PPO (`ppo_losses.compute_ppo_loss`, an unroll like `acting.generate_unroll`, running
observation statistics, `envs.training.wrap`; the compiled learner is train.trainer.Trainer), driven here
instead of through `ppo.train` so that
the FULL training state (params, Adam state, normaliser, env-step count, rng) is checkpointed with
orbax and a resumed run continues where it stopped (brax's own checkpoints keep inference params
only). One jitted epoch = several updates; nothing syncs with the host inside it. After each epoch:
the progress bar (env steps/s, reward per step, episode length and reward of the episodes that
ended), TensorBoard scalars (every reward term as `reward/<term>`, episode sums), a line of
`metrics.jsonl`; at each checkpoint and at the end: `checkpoints/`, `policy.npz`, `config.json`
and `learning_curve.png` in the run folder. A checkpoint also holds the env states and the loop key, so a
resumed run continues exactly as the uninterrupted one would (checkpoints without env states, from older
runs, resume with new episodes); a damaged newest checkpoint is skipped for the one before.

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
from train.run_folder import (  # noqa: F401  (also train.ppo's API: tests and train.apg use them from here)
  CKPT_SECONDS,
  NEW_EPISODES,
  CheckpointError,
  _abstract,
  _flat_env,
  _has_checkpoints,
  _manager,
  _unflat_env,
  add_checkpoint_args,
  checkpoint_due,
  env_steps,
  load_history,
  plot_curve,
  plot_population,
  restore_checkpoint,
  save_checkpoint,
  write_config,
  write_outputs,
  write_population,
  write_snapshot,
)
from train.trainer import AXIS, Trainer, env_overrides, epoch_metrics, member_runs, stagger_reset  # noqa: F401
from train.trainer import stack as stack_trees

CPU_DEMO = dict(envs=16, timesteps=16384)
SNAPSHOTS = 12


def _err(msg):
  raise SystemExit(f"train.ppo: error: {msg}")


def action_space(task: str, law_arg, comp_arg, err, default: dict | None = None, recipe: str = tconfig.DEFAULT_RECIPE):
  """(residual law as a list (empty: none), action components) from --residual-law / --components, each
  falling back to `default` (a {'residual_law', 'components'} of texts, e.g. an --init policy's) or else the
  recipe's for the task (train.config.task_recipe). `err(msg)` reports a bad value (train.ppo's and train.apg's
  _err)."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  fallback = default if default is not None else tconfig.task_recipe(task, recipe)
  law_text = law_arg if law_arg is not None else fallback["residual_law"]
  law = []
  if law_text is not None and law_text.strip().lower() != "none":
    try:
      law = env_mod.parse_law(law_text)
    except ValueError as e:
      err(f"--residual-law: {e}")
  comps = list(env_mod.COMPONENTS)
  comp_text = comp_arg if comp_arg is not None else fallback["components"]
  if comp_text is not None:
    comps = [c.strip() for c in comp_text.split(",")]
    try:
      env_mod.component_mask(comps)
    except ValueError as e:
      err(f"--components: {e}")
  return law, comps


def controller_overrides(task: str, items, err, recipe: str = tconfig.DEFAULT_RECIPE) -> dict:
  """ControllerConfig overrides of a run: the recipe's for the task (train.config.task_recipe) and then --ctrl's
  `items`, which win on a name both set. `err(msg)` reports a bad value."""
  from mjx_draco import controller  # pylint: disable=import-outside-toplevel  (MJX: not for --help)

  try:
    return controller.parse_overrides([*tconfig.task_recipe(task, recipe)["ctrl"], *items])
  except ValueError as e:
    err(str(e))


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  d = tconfig.ppo_config()
  p.add_argument("--envs", type=int, default=None, help="parallel envs (default 4096; 16 on a CPU-only machine)")
  p.add_argument("--task", default="forward")
  p.add_argument("--recipe", default=tconfig.DEFAULT_RECIPE, choices=tuple(tconfig.RECIPES),
                 help="named recipe (train.config.RECIPES): the controller, action components, exploration and "
                      "budget a run starts from; any flag given wins over it. 'paper' (default): "
                      f"{tconfig.PAPER.about}; 'tuned' (an ablation, forward tasks): {tconfig.TUNED.about}")
  p.add_argument("--mode", default="high", help="high (114 Hz, one MPC call) or low (one footstep)")
  p.add_argument("--no-mpc", action="store_true", help="RL only: the action is the footstep (no MPC prior)")
  p.add_argument("--timesteps", type=int, default=None,
                 help=f"env steps per policy (default: the recipe's, {tconfig.PAPER.timesteps} for 'paper', "
                      f"{tconfig.TUNED.timesteps} for 'tuned'; 16384 on CPU)")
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
                      "term only at v_cmd >= V (tools.residual_laws' law): the env adds it to the action, so the "
                      "policy learns a correction on top (recorded in the run and the exported policy; eval.compare "
                      "keeps the zero residual the MPC alone; the probe envs' zero residual is the law alone, so "
                      "probe/gain_per_step is the gain over the law). Default: the recipe's (none in both); "
                      "'none': no law (the MPC alone under the policy)")
  p.add_argument("--components", default=None, metavar="x,y,yaw",
                 help="the residual components the policy acts on, the others held at zero (recorded in the run and "
                      "the exported policy). Default: the recipe's (paper: x,y,yaw; tuned: x)")
  p.add_argument("--cmd-tilt", type=float, default=0.0, metavar="K",
                 help="training commands drawn with density (or level probability) proportional to exp(K |x|), x "
                      "in [-1, 1] the command's place in the task's range: K 2 draws the forward task's +-0.925 m/s "
                      "twice as often as evenly (0: evenly, the task's own draw). The evaluation keeps its commands")
  p.add_argument("--mjx-iterations", type=int, default=0, help="MJX Newton iterations (0: the model's, 3)")
  p.add_argument("--mjx-ls-iterations", type=int, default=0, help="MJX line-search iterations (0: the model's, 5)")
  add_checkpoint_args(p)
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


def resolve(args):
  """Validate the arguments and fill in the defaults; returns a plain dict (what config.json stores)."""
  from mjx_draco import tasks

  out = pathlib.Path(args.out) if args.out else None
  if args.resume:
    if out is None:
      _err("--resume needs --out RUN_FOLDER")
    cfg_path = out / "config.json"
    if not cfg_path.exists():
      _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {cfg_path})")
    run = json.loads(cfg_path.read_text())["run"]
    run["out"] = str(out)  # the folder given now, wherever the run was made
    if not all(_has_checkpoints(pathlib.Path(m["out"])) for m in member_runs(run)):
      _err(f"--resume: no checkpoint in {out} (expected {out}/checkpoints and {cfg_path})")
    if args.timesteps is not None:
      if args.timesteps <= 0:
        _err(f"--timesteps must be > 0, got {args.timesteps}")
      run["timesteps"] = args.timesteps
    run.setdefault("devices", 1)  # runs written before --devices existed
    if args.devices is not None:  # the checkpoint is un-replicated: any count that splits the batch
      run["devices"] = args.devices
    elif run["devices"] > jax.local_device_count():
      _err(f"--resume: {out} trained on {run['devices']} devices, this host has {jax.local_device_count()}; "
           f"pass --devices N to continue on N of them")
    c = run["ppo"]
    check_devices(run["devices"], c["num_envs"], c["batch_size"], c["num_minibatches"])
    run["resume"] = True
    return run
  cpu = jax.default_backend() == "cpu"
  why = tconfig.recipe_error(args.recipe, args.task)
  if why:
    _err(why)
  recipe = tconfig.get_recipe(args.recipe, args.task)
  demo = cpu and args.envs is None and args.timesteps is None
  envs = args.envs if args.envs is not None else (CPU_DEMO["envs"] if cpu else 4096)
  steps = args.timesteps if args.timesteps is not None else (CPU_DEMO["timesteps"] if cpu else recipe.timesteps)
  std = args.init_noise_std if args.init_noise_std is not None else recipe.init_noise_std
  schedule = args.noise_schedule if args.noise_schedule is not None else recipe.noise_schedule
  if steps <= 0:
    _err(f"--timesteps must be > 0, got {steps}")
  if envs < 1:
    _err(f"--envs must be >= 1, got {envs}")
  if args.task not in tasks.TASKS:
    _err(f"unknown task '{args.task}'; choose from {', '.join(tasks.TASKS)}")
  if args.mode not in tasks.MODES:
    _err(f"unknown mode '{args.mode}'; choose from {', '.join(tasks.MODES)}")
  if args.unroll_length < 1 or args.updates_per_batch < 1 or args.ckpt_every < 0 or args.epoch_updates < 0:
    _err("--unroll-length and --updates-per-batch must be >= 1, --ckpt-every and --epoch-updates >= 0")
  if not args.ckpt_seconds > 0:
    _err(f"--ckpt-seconds must be > 0, got {args.ckpt_seconds:g}")
  if args.episode_length < 0:
    _err(f"--episode-length must be >= 0, got {args.episode_length}")
  if not std > 0:
    _err(f"--init-noise-std must be > 0, got {std}")
  if args.snapshots < 0:
    _err(f"--snapshots must be >= 0, got {args.snapshots}")
  try:
    tconfig.noise_schedule(schedule)
  except ValueError as e:
    _err(str(e))
  if (args.batch_size is None) != (args.num_minibatches is None):
    _err("give both --batch-size and --num-minibatches, or neither (then they adapt to --envs)")
  seeds = parse_seeds(args.seeds) if args.seeds is not None else [args.seed]
  if len(seeds) > 1 and args.devices is not None and args.devices > 1:
    _err("--seeds trains its policies on one device (vmapped); drop --devices or pass --devices 1")
  n_dev = 1 if len(seeds) > 1 else (args.devices if args.devices is not None else jax.local_device_count())
  check_devices(n_dev, envs)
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
    check_devices(n_dev, envs, bs, nmb)
  if args.mjx_iterations < 0 or args.mjx_ls_iterations < 0:
    _err("--mjx-iterations and --mjx-ls-iterations must be >= 0 (0: the model's)")
  from mjx_draco import config  # pylint: disable=import-outside-toplevel

  law, comps = action_space(args.task, args.residual_law, args.components, _err, recipe=args.recipe)

  ctrl = controller_overrides(args.task, args.ctrl, _err, recipe=args.recipe)  # before the folder is made
  try:
    tasks.check_task(dataclasses.replace(tasks.get_task(args.task), cmd_tilt=args.cmd_tilt))
    reward = config.parse(args.reward, tasks.RewardConfig(), "--reward")
  except ValueError as e:
    _err(str(e))
  if out is None:
    out = pathlib.Path("runs") / f"{args.task}-{args.mode}-{time.strftime('%Y%m%d-%H%M%S')}"
  if _has_checkpoints(out) or any(_has_checkpoints(out / f"seed{k}") for k in seeds):
    _err(f"{out} already holds a run; pass --resume to continue it or choose another --out")
  make_out(out, _err)
  ppo = tconfig.ppo_config().to_dict()
  ppo.update(num_envs=envs, unroll_length=args.unroll_length, batch_size=bs, num_minibatches=nmb,
             num_updates_per_batch=args.updates_per_batch, learning_rate=args.learning_rate,
             discounting=args.discounting, gae_lambda=args.gae_lambda, entropy_cost=args.entropy_cost,
             init_noise_std=std, noise=args.noise, noise_schedule=schedule)
  return dict(task=args.task, mode=args.mode, no_mpc=bool(args.no_mpc), timesteps=int(steps), seed=seeds[0],
              seeds=seeds, probe_envs=int(probe),
              out=str(out), episode_length=args.episode_length, epoch_updates=args.epoch_updates,
              ckpt_every=args.ckpt_every, ckpt_seconds=args.ckpt_seconds, ckpt_envs=args.ckpt_envs, ppo=ppo, demo=demo,
              resume=False,
              devices=n_dev, stagger=bool(args.stagger),
              ctrl=ctrl, reward=reward, residual_law=law, components=comps, cmd_tilt=float(args.cmd_tilt),
              solver_iterations=args.mjx_iterations, solver_ls_iterations=args.mjx_ls_iterations,
              recipe=recipe.to_dict(), snapshot_every=int(max(1, steps // args.snapshots)) if args.snapshots else 0,
              select=bool(args.select if args.select is not None else not cpu))


def parse_seeds(text: str, err=_err) -> list:
  """--seeds' integers; `err(msg)` reports a bad value (train.ppo's and train.apg's _err)."""
  try:
    seeds = [int(v) for v in text.split(",") if v.strip()]
  except ValueError:
    err(f"--seeds expects comma-separated integers, got '{text}'")
  if not seeds or len(set(seeds)) != len(seeds):
    err(f"--seeds needs distinct integers, got '{text}'")
  return seeds


def check_devices(n_dev: int, envs: int, batch_size: int | None = None, num_minibatches: int | None = None):
  """One-line errors for a device count this host or the batch settings cannot split evenly."""
  msg = tconfig.device_error(n_dev, jax.local_device_count(), envs, batch_size, num_minibatches, jax.default_backend())
  if msg:
    _err(msg)


def adapt_batch(envs: int, unroll_length: int, timesteps: int, n_dev: int = 1) -> tuple[int, int]:
  """tconfig.adapt_batch for envs split over n_dev devices: the global choice where its minibatch splits
  evenly over the devices, else the per-device choice (same global sample targets) times n_dev."""
  bs, nmb = tconfig.adapt_batch(envs, unroll_length, timesteps)
  if bs % n_dev:
    bs, nmb = tconfig.adapt_batch(envs // n_dev, unroll_length, max(1, timesteps // n_dev),
                                  max(1, tconfig.SAMPLES_PER_UPDATE // n_dev),
                                  max(1, tconfig.MINIBATCH_SAMPLES // n_dev))
    bs *= n_dev
  return bs, nmb


# ----------------------------------------------------------------------------- main


def train(run: dict, progress: bool = True, env=None, time_limit: float | None = None):
  """Run (or resume) a training of one policy, or of one per seed of run["seeds"] in one program; returns
  (trainer, un-replicated training state (stacked over seeds), history (a list per seed for several)).

  time_limit (seconds of wall time from the call): the run stops, checkpointed and exported, after the last
  epoch expected to end inside it (each epoch's duration estimated by the previous one); SIGTERM and SIGINT
  stop it the same way after the epoch in flight."""
  out = pathlib.Path(run["out"])
  members = member_runs(run)
  pop = len(members)
  for m in members:
    pathlib.Path(m["out"]).mkdir(parents=True, exist_ok=True)
  t_start = time.time()
  trainer = Trainer(run, env=env)
  mjx_draco.compat.warn_cpu_stall(trainer.pop * (trainer.n_envs + 2 * trainer.n_probe), "train.ppo")
  stack = stack_trees if pop > 1 else (lambda xs: xs[0])
  keys = [jax.random.split(jax.random.PRNGKey(m["seed"])) for m in members]  # (init, loop) per policy
  ts = trainer.init_state(stack([k[0] for k in keys]))
  key = stack([k[1] for k in keys])
  mgrs = [_manager(pathlib.Path(m["out"])) for m in members]
  epoch0 = 0
  split = jax.vmap(jax.random.split) if pop > 1 else jax.random.split
  env_state = None
  if run.get("resume"):
    env_shape = jax.eval_shape(trainer.reset_envs, key)  # the layout of this run's env states
    restored = [restore_checkpoint(mgr, trainer.member(ts, i), trainer.member(key, i), trainer.member(env_shape, i))
                for i, mgr in enumerate(mgrs)]
    epochs = {r[2] for r in restored}
    if len(epochs) > 1:
      _err(f"--resume: the seeds' checkpoints are at different epochs {sorted(epochs)}")
    ts, key, epoch0 = stack([r[0] for r in restored]), stack([r[1] for r in restored]), restored[0][2]
    exact = all(r[3] is not None for r in restored)
    if exact:  # the env states and the key as the uninterrupted run had them: the same continuation
      env_state = trainer.place_envs(stack([r[3] for r in restored]))
    print(f"resumed {out} at {env_steps(trainer.member(ts, 0))} env steps (epoch {epoch0})"
          f"{'' if exact else NEW_EPISODES}", flush=True)
  host_ts = ts  # un-replicated (device 0's copy): step count, checkpoints, outputs
  histories = [load_history(pathlib.Path(m["out"]), env_steps(trainer.member(ts, 0))) for m in members]
  if env_state is None:
    fold = jax.vmap(jax.random.fold_in, in_axes=(0, None)) if pop > 1 else jax.random.fold_in
    ks = split(fold(key, epoch0))
    key, k_env = (ks[:, 0], ks[:, 1]) if pop > 1 else (ks[0], ks[1])
    env_state = trainer.reset_envs(k_env)
  ts = trainer.replicate(ts)
  from tensorboardX import SummaryWriter

  tbs = [SummaryWriter(str(pathlib.Path(m["out"]) / "tb")) for m in members]
  c = run["ppo"]
  n_dev = trainer.n_devices
  on_devices = f" ({c['num_envs'] // n_dev} on each of {n_dev} devices)" if n_dev > 1 else ""
  seeds = f"{pop} policies (seeds {', '.join(str(m['seed']) for m in members)}) of " if pop > 1 else ""
  probes = f" + {2 * trainer.n_probe} probe envs" if trainer.n_probe else ""
  prior = " (no MPC prior)" if run["no_mpc"] else ""
  if run.get("residual_law"):
    prior += f" (on the scripted law {','.join(f'{x:g}' for x in run['residual_law'])})"
  if run.get("ctrl"):
    prior += f" (controller {json.dumps(run['ctrl'], separators=(',', ':'))})"
  if run.get("components") and len(run["components"]) < 3:  # (runs before --components act on all three)
    prior += f" (acting on {','.join(run['components'])} only)"
  if run.get("cmd_tilt"):
    prior += f", commands tilted to the fast end (exp({run['cmd_tilt']:g} |x|))"
  print(f"task {run['task']} mode {run['mode']}{prior}: {seeds}{c['num_envs']} envs"
        f"{probes}{on_devices}, "
        f"{trainer.steps_per_update} samples/update (batch {c['batch_size']} x {c['num_minibatches']} minibatches x "
        f"unroll {c['unroll_length']}), {trainer.epoch_updates} updates/epoch, episode {trainer.episode_length} steps"
        f"{' (staggered first episodes)' if run.get('stagger') else ''}; "
        f"target {run['timesteps']} env steps{' each' if pop > 1 else ''} -> {out}", flush=True)
  bar = None
  if progress:
    from tqdm import tqdm

    bar = tqdm(total=run["timesteps"], initial=min(env_steps(trainer.member(host_ts, 0)), run["timesteps"]),
               unit="step", unit_scale=True, dynamic_ncols=True)
  epoch = epoch0
  last = None
  t_saved = time.time()
  stop = _StopRequest()
  while env_steps(trainer.member(host_ts, 0)) < run["timesteps"] and not stop.reason:
    ks = split(key)
    key, k_ep = (ks[:, 0], ks[:, 1]) if pop > 1 else (ks[0], ks[1])
    t0 = time.time()
    ts, env_state, stats = trainer.epoch(ts, env_state, k_ep)
    stats = jax.device_get(stats)
    dt = time.time() - t0
    host_ts = trainer.unreplicate(ts)
    epoch += 1
    n = env_steps(trainer.member(host_ts, 0))
    rows = []
    for i, m in enumerate(members):
      row = epoch_metrics(trainer.member(stats, i))
      row.update(env_steps=n, epoch=epoch, sps=pop * trainer.epoch_updates * trainer.steps_per_update / dt, wall_s=dt)
      histories[i].append(row)
      with open(pathlib.Path(m["out"]) / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
      for k, v in row.items():
        if k not in ("env_steps", "epoch"):
          tbs[i].add_scalar(k, v, n)
      tbs[i].flush()
      rows.append(row)
    last = rows
    mean = lambda k: float(np.mean([r.get(k, np.nan) for r in rows]))  # noqa: E731
    gain = f", gain/step {mean('probe/gain_per_step'):+.4f}" if trainer.n_probe else ""
    if bar is not None:
      bar.update(min(n, run["timesteps"]) - bar.n)
      bar.set_postfix_str(f"{rows[0]['sps']:.0f} steps/s, r/step {mean('train/reward_per_step'):.3f}{gain}, "
                          f"ep_len {mean('train/episode_length'):.0f}, ep_r {mean('train/episode_reward'):.2f}")
    else:
      print(f"epoch {epoch}: {n} steps, {rows[0]['sps']:.0f} steps/s, r/step {mean('train/reward_per_step'):.4f}"
            f"{gain}, ep_len {mean('train/episode_length'):.1f}", flush=True)
    if time_limit is not None and time.time() - t_start + dt > time_limit:
      stop.reason = f"--time-limit {time_limit:g} s"
    final = n >= run["timesteps"] or bool(stop.reason)
    every = run.get("snapshot_every", 0)
    if every and (n // every > (n - pop_steps(trainer)) // every or final):
      for i, m in enumerate(members):
        write_snapshot(pathlib.Path(m["out"]), m, trainer, trainer.member(host_ts, i))
    if checkpoint_due(run, epoch, time.time() - t_saved) or final:
      _save_all(run, members, mgrs, trainer, host_ts, key, epoch, histories,
                env=jax.device_get(env_state) if run.get("ckpt_envs", True) else None)
      t_saved = time.time()
  if bar is not None:
    bar.close()
  stop.restore()
  if stop.reason and env_steps(trainer.member(host_ts, 0)) < run["timesteps"]:
    print(f"stopped by {stop.reason} at {env_steps(trainer.member(host_ts, 0))} of {run['timesteps']} env steps "
          f"(checkpointed); continue with: python -m train.ppo --resume --out {out}", flush=True)
  if last is None:  # nothing left to do (resumed a finished run)
    _save_all(run, members, mgrs, trainer, host_ts, None, epoch, histories, checkpoint=False)
  if trainer.axis is not None:
    from brax.training import pmap

    pmap.assert_is_replicated(ts, "train.ppo: the devices' training states diverged")
  for tb in tbs:
    tb.close()
  where = f"{out}/seed<S>/" if pop > 1 else f"{out}/"
  print(f"done: {env_steps(trainer.member(host_ts, 0))} env steps{' per policy' if pop > 1 else ''} in "
        f"{time.time() - t_start:.0f} s; wrote {where}policy.npz, config.json, learning_curve.png, metrics.jsonl, "
        f"checkpoints/{' and ' + str(out) + '/learning_curves.png' if pop > 1 else ''}", flush=True)
  return trainer, host_ts, (histories if pop > 1 else histories[0])


def pop_steps(trainer) -> int:
  """Env steps one policy makes in an epoch."""
  return trainer.epoch_updates * trainer.steps_per_update


class _StopRequest:
  """SIGTERM / SIGINT while training: remember it, so the loop ends after the epoch in flight, checkpointed."""

  def __init__(self):
    import signal

    self.reason = ""
    self._old = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
      try:
        self._old[sig] = signal.signal(sig, self._handle)
      except ValueError:  # not the main thread: signals stay as they are
        pass

  def _handle(self, signum, _frame):
    import signal

    if self.reason.startswith("signal"):  # a second one: stop now
      raise KeyboardInterrupt
    self.reason = f"signal {signal.Signals(signum).name}"
    print(f"\n{self.reason}: stopping after this epoch (send it again to stop at once)", file=sys.stderr, flush=True)

  def restore(self):
    import signal

    for sig, old in self._old.items():
      signal.signal(sig, old)


def _save_all(run, members, mgrs, trainer, host_ts, key, epoch, histories, checkpoint=True, env=None):
  """Checkpoint and outputs of every policy; with several seeds also the run's own config.json (for
  --resume) and the learning curves with their spread."""
  for i, (m, mgr) in enumerate(zip(members, mgrs)):
    ts_i = trainer.member(host_ts, i)
    if checkpoint:
      save_checkpoint(mgr, epoch, ts_i, trainer.member(key, i), None if env is None else trainer.member(env, i))
    write_outputs(pathlib.Path(m["out"]), m, trainer, ts_i, histories[i])
  if len(members) > 1:
    write_population(pathlib.Path(run["out"]), run, members, histories,
                     env_steps=env_steps(trainer.member(host_ts, 0)))


def main(argv=None):
  args = parse_args(argv)
  if args.time_limit is not None and not args.time_limit > 0:
    _err(f"--time-limit must be > 0 seconds, got {args.time_limit:g}")
  run = resolve(args)
  if run.get("demo"):
    print(f"CPU-only machine and no --envs/--timesteps: running a small complete demo training "
          f"({run['ppo']['num_envs']} envs, {run['timesteps']} env steps); pass --envs/--timesteps for a real run",
          flush=True)
  try:
    from mjx_draco import env as env_mod

    env = env_mod.make(run["task"], mode=run["mode"], **env_overrides(run))
  except (ValueError, NotImplementedError) as e:
    _err(str(e))
  try:
    train(run, progress=not args.no_progress, env=env, time_limit=args.time_limit)
  except CheckpointError as e:
    _err(str(e))
  if run.get("select") and run.get("snapshot_every"):  # eval.select in its own process: train/ imports no eval/
    import os  # pylint: disable=import-outside-toplevel
    import subprocess  # pylint: disable=import-outside-toplevel

    cmd = [sys.executable, "-m", "eval.select", "--run", run["out"], "--episode-length", str(run["episode_length"])]
    print(f"rating the snapshots on the select split: {' '.join(cmd[1:])}", flush=True)
    # this process keeps its device memory pool: the child takes what it needs rather than a preallocated share
    child_env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    if subprocess.run(cmd, check=False, env=child_env).returncode:
      _err(f"eval.select failed; the run is complete; choose by hand with python -m eval.select --run {run['out']}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
