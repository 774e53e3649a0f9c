"""Argument resolution shared by train.ppo and train.apg: the action space and controller of a run, --seeds,
the device and batch checks and --time-limit. Each function reports a bad value through `err(msg)`, the calling
CLI's one-line error (train.ppo's and train.apg's _err)."""

import dataclasses
import pathlib

import jax

from train import config as tconfig
from train import run_folder as rf


def action_space(task: str, law_arg, comp_arg, err, default: dict | None = None, recipe: str = tconfig.DEFAULT_RECIPE):
  """(residual law as a list (empty: none), action components) from --residual-law / --components, each
  falling back to `default` (a {'residual_law', 'components'} of texts, e.g. an --init policy's) or else the
  recipe's for the task (train.config.task_recipe)."""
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
  `items`, which win on a name both set."""
  from mjx_draco import controller  # pylint: disable=import-outside-toplevel  (MJX: not for --help)

  try:
    return controller.parse_overrides([*tconfig.task_recipe(task, recipe)["ctrl"], *items])
  except ValueError as e:
    err(str(e))


def parse_seeds(text: str, err) -> list:
  """--seeds' integers."""
  try:
    seeds = [int(v) for v in text.split(",") if v.strip()]
  except ValueError:
    err(f"--seeds expects comma-separated integers, got '{text}'")
  if not seeds or len(set(seeds)) != len(seeds):
    err(f"--seeds needs distinct integers, got '{text}'")
  return seeds


def parse_widths(text: str, flag: str, err) -> tuple:
  """--policy-hidden / --value-hidden: comma-separated positive layer widths."""
  try:
    widths = tuple(int(v) for v in text.split(","))
  except ValueError:
    widths = ()
  if not widths or min(widths) < 1:
    err(f"{flag} expects comma-separated positive layer widths (e.g. 64,64), got '{text}'")
  return widths


def check_devices(n_dev: int, envs: int, err, batch_size: int | None = None, num_minibatches: int | None = None):
  """One-line errors for a device count this host or the batch settings cannot split evenly."""
  msg = tconfig.device_error(n_dev, jax.local_device_count(), envs, batch_size, num_minibatches, jax.default_backend())
  if msg:
    err(msg)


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


def check_time_limit(time_limit, err):
  """--time-limit: none, or a positive number of seconds."""
  if time_limit is not None and not time_limit > 0:
    err(f"--time-limit must be > 0 seconds, got {time_limit:g}")


def check_task(task: str, mode: str, err):
  """--task and --mode: names mjx_draco.tasks knows."""
  from mjx_draco import tasks  # pylint: disable=import-outside-toplevel

  if task not in tasks.TASKS:
    err(f"unknown task '{task}'; choose from {', '.join(tasks.TASKS)}")
  if mode not in tasks.MODES:
    err(f"unknown mode '{mode}'; choose from {', '.join(tasks.MODES)}")


def resume_timesteps(run, timesteps, err):
  """--timesteps with --resume: the run (a train.run_config.RunConfig) with its new target (None: it keeps its
  own)."""
  if timesteps is None:
    return run
  if timesteps <= 0:
    err(f"--timesteps must be > 0, got {timesteps}")
  return dataclasses.replace(run, timesteps=timesteps)


def check_fresh(out: pathlib.Path, seeds: list, err):
  """A new run's folder holds no run (of one policy, or of any of --seeds' seed<S>/)."""
  if rf.has_checkpoints(out) or any(rf.has_checkpoints(out / f"seed{k}") for k in seeds):
    err(f"{out} already holds a run; pass --resume to continue it or choose another --out")


def parse_tasks(text: str, err) -> list:
  """--task's names: one task, or several comma-separated (a population over tasks, all of one mode)."""
  names = [t.strip() for t in text.split(",") if t.strip()]
  if not names or len(set(names)) != len(names):
    err(f"--task needs one task or distinct comma-separated tasks, got '{text}'")
  return names


def check_task_population(names: list, recipe: str, law_arg, comp_arg, ctrl_items, no_mpc: bool, err):
  """The tasks of a population share one compiled env: the recipe must train each, and each must get the same
  controller, action space and prior (their commands, pushes, slopes and rewards are data and may differ)."""
  from mjx_draco import controller, tasks  # pylint: disable=import-outside-toplevel

  first = None
  for t in names:
    why = tconfig.recipe_error(recipe, t)
    if why:
      err(why)
    space = action_space(t, law_arg, comp_arg, err, recipe=recipe)
    ctrl = (controller.config_with(controller_overrides(t, ctrl_items, err, recipe=recipe)), tasks.TASKS[t].prior)
    if first is None:
      first = (t, space, ctrl)
    elif (space, ctrl) != first[1:]:
      err(f"--task: '{first[0]}' and '{t}' get different controllers, priors or action spaces from --recipe {recipe}; "
          f"a population over tasks shares one (train them in separate runs)")
  if no_mpc and len(names) > 1:
    err("--no-mpc trains one task per run")


def check_ppo_numbers(args, steps: int, envs: int, std: float, schedule, err):
  """train.ppo's numeric flags (the resolved --timesteps, --envs, --init-noise-std and --noise-schedule with the
  parsed rest): each out of its range is a one-line error naming the flag."""
  if steps <= 0:
    err(f"--timesteps must be > 0, got {steps}")
  if envs < 1:
    err(f"--envs must be >= 1, got {envs}")
  if args.unroll_length < 1 or args.updates_per_batch < 1 or args.ckpt_every < 0 or args.epoch_updates < 0:
    err("--unroll-length and --updates-per-batch must be >= 1, --ckpt-every and --epoch-updates >= 0")
  if not args.ckpt_seconds > 0:
    err(f"--ckpt-seconds must be > 0, got {args.ckpt_seconds:g}")
  if args.episode_length < 0:
    err(f"--episode-length must be >= 0, got {args.episode_length}")
  if not std > 0:
    err(f"--init-noise-std must be > 0, got {std}")
  if args.snapshots < 0:
    err(f"--snapshots must be >= 0, got {args.snapshots}")
  if not 0.0 <= args.lr_end <= 1.0:
    err(f"--lr-end is a share of --learning-rate in [0, 1], got {args.lr_end}")
  try:
    tconfig.noise_schedule(schedule)
  except ValueError as e:
    err(str(e))
  if args.mjx_iterations < 0 or args.mjx_ls_iterations < 0:
    err("--mjx-iterations and --mjx-ls-iterations must be >= 0 (0: the model's)")
  if not 0.0 < args.action_filter <= 1.0 or (args.action_filter != 1.0 and args.mode != "high"):
    err(f"--action-filter is the new action's share in (0, 1] and acts at high frequency, got {args.action_filter:g}"
        f" (--mode {args.mode})")
