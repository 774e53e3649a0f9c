"""A training run's folder: orbax checkpoints (training state, loop key, env states), policy.npz, config.json,
metrics.jsonl and the learning curves, and the layout of a --seeds run (one folder per seed). In training every
run's states carry a leading policy axis (of size 1 for one policy); each policy's checkpoint holds its slice.
Shared by train.ppo and train.apg; nothing here knows the algorithm beyond `trainer.env`, `trainer.params(ts)` and
a training state with `env_steps`."""

import dataclasses
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from train import envs
from train.run_config import RunConfig


def member_runs(run: RunConfig) -> list:
  """The run of each policy: the run itself for one seed; for several (--seeds) one run per seed, in
  <out>/seed<S> (what that policy's config.json records, so each can also be resumed on its own): the run with
  seed, seeds, out and population replaced; for several tasks (--task A,B: run.tasks) one per task and seed, in
  <out>/<task>/seed<S>, task-major, each with its own task."""
  seeds = run.seeds or (run.seed,)
  out = pathlib.Path(run.out)
  if len(run.tasks) > 1:
    return [dataclasses.replace(run, task=t, tasks=(t,), seed=k, seeds=(k,), out=str(out / t / f"seed{k}"),
                                population=str(out)) for t in run.tasks for k in seeds]
  if len(seeds) == 1:
    return [run]
  return [dataclasses.replace(run, seed=k, seeds=(k,), out=str(out / f"seed{k}"), population=str(out))
          for k in seeds]


def task_groups(run: RunConfig) -> list:
  """A population over tasks as one population over seeds per task: [(run of <out>/<task>, indices of its
  members in member_runs)], which train.ppo --resume and eval.select take on their own; [] for one task."""
  if len(run.tasks) < 2:
    return []
  n, out = len(run.seeds or (run.seed,)), pathlib.Path(run.out)
  return [(dataclasses.replace(run, task=t, tasks=(t,), out=str(out / t), population=str(out)),
           list(range(i * n, (i + 1) * n))) for i, t in enumerate(run.tasks)]


def stack(trees: list, axis: int = 0):
  """Pytrees of one layout stacked on a new (policy) axis, the leading one unless `axis` (MuJoCo Warp's batch-wide
  data fields, which have no such axis, from the first tree: robot.map_envs)."""
  from mjx_draco import robot  # pylint: disable=import-outside-toplevel  (MJX)

  return robot.map_envs(lambda *x: jnp.stack(x, axis), *trees, keep=0)


def member(tree, k: int, axis: int = 0):
  """Slice k of the (policy) axis of a pytree (of arrays or of jax.ShapeDtypeStructs), the leading one unless
  `axis` (train.trainer's env states on several devices: (device, policy, env, ...))."""
  def take(x):
    if isinstance(x, jax.ShapeDtypeStruct):
      return jax.ShapeDtypeStruct(x.shape[:axis] + x.shape[axis + 1:], x.dtype)
    return x[(slice(None),) * axis + (k,)]
  from mjx_draco import robot  # pylint: disable=import-outside-toplevel  (MJX)

  return robot.map_envs(take, tree)


class CheckpointError(Exception):
  """No checkpoint of a run folder restores (the CLIs print it as a one-line error)."""


def has_checkpoints(folder: pathlib.Path) -> bool:
  return (folder / "checkpoints").is_dir() and any((folder / "checkpoints").iterdir())


def manager(out: pathlib.Path):
  import orbax.checkpoint as ocp

  with _quiet_orbax():  # it reads every checkpoint's metadata: a damaged one is restore_checkpoint's to report
    return ocp.CheckpointManager(str((out / "checkpoints").resolve()),
                                 options=ocp.CheckpointManagerOptions(max_to_keep=3, create=True),
                                 item_handlers=ocp.StandardCheckpointHandler())  # item_metadata reads the layout


class _quiet_orbax:
  """Silences orbax's logging (absl's logger: an ERROR line, often with a traceback, for every damaged file it
  reads) while a checkpoint is opened or restored; restore_checkpoint reports each damaged checkpoint in one line."""

  def __enter__(self):
    import logging

    self._loggers = [logging.getLogger(n) for n in ("absl", "orbax", "tensorstore")]
    self._was = [lg.disabled for lg in self._loggers]
    for lg in self._loggers:
      lg.disabled = True
    return self

  def __exit__(self, *exc):
    for lg, was in zip(self._loggers, self._was):
      lg.disabled = was
    return False


def save_checkpoint(mgr, epoch: int, ts, key, env=None):
  """The training state, the loop key and (for an exact continuation) the env states after `epoch`."""
  import orbax.checkpoint as ocp

  tree = dict(ts=ts, key=jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key,
              epoch=np.int64(epoch))
  if env is not None:
    tree["env"] = _flat_env(env)
  mgr.save(epoch, args=ocp.args.StandardSave(tree))
  mgr.wait_until_finished()


def _flat_env(env) -> dict:
  """Env states as {leaf index: array} without the empty leaves (orbax cannot store zero-size arrays; MJX
  data has some), `_unflat_env` restores the tree from a template of the same layout."""
  return {str(i): x for i, x in enumerate(jax.tree_util.tree_leaves(env))
          if int(np.prod(getattr(x, "shape", np.shape(x)))) > 0}


def _unflat_env(flat: dict, template):
  leaves, treedef = jax.tree_util.tree_flatten(template)
  return jax.tree_util.tree_unflatten(treedef, [flat[str(i)] if str(i) in flat else np.zeros(x.shape, x.dtype)
                                                for i, x in enumerate(leaves)])


def _abstract(tree):
  return jax.tree_util.tree_map(
      lambda x: x if isinstance(x, jax.ShapeDtypeStruct) else jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype),
      tree)


def _stored_env(mgr, step):
  """The abstract env states a checkpoint holds, read from its metadata (None: none, or unreadable). Lets a
  checkpoint whose env states have another layout than this code's (written before a leaf was added to the
  state) restore its training state: orbax restores only a tree of exactly the stored structure."""
  try:
    env = mgr.item_metadata(step)["env"]
    return {k: jax.ShapeDtypeStruct(tuple(v.shape), v.dtype) for k, v in env.items()}
  except Exception:  # noqa: BLE001  (no metadata, no env states, an older orbax layout)
    return None


def _layouts(mgr, step, layouts):
  """The layouts to try restoring `step` with: with this code's env states first; without any (checkpoints
  written before they were saved hold none); last, and only read from the checkpoint's metadata when the
  others failed, the env states it stores (another layout, from older code)."""
  yield from layouts
  stored = _stored_env(mgr, step)
  if stored is not None:
    yield dict(layouts[-1], env=stored)


NEW_EPISODES = "; the checkpoint holds no env states of this layout: new episodes"  # the resume line's tail


def restore_checkpoint(mgr, ts_template, key_template, env_template):
  """(training state, key, epoch, env states or None) of the newest checkpoint that restores completely; the
  templates give the layout (env_template: `jax.eval_shape(trainer.reset_envs, key)`; checkpoints of older runs
  hold no env states: None; env states of another layout, from older code, are read and dropped: None, and
  the run continues from the training state with new episodes). A damaged newer checkpoint is reported in
  one line and deleted (the run continues from the older one and writes its epochs again)."""
  import orbax.checkpoint as ocp

  steps = sorted(mgr.all_steps(), reverse=True)
  if not steps:
    raise CheckpointError("--resume: the checkpoint folder holds no complete checkpoint")
  base = dict(ts=ts_template, key=key_template, epoch=np.int64(0))
  layouts = [dict(base, env=_flat_env(env_template)), base]
  damaged = []  # (step, why) of the newer checkpoints that did not restore
  for i, step in enumerate(steps):
    why = None
    with _quiet_orbax():
      for layout in _layouts(mgr, step, layouts):
        try:
          tree = mgr.restore(step, args=ocp.args.StandardRestore(_abstract(layout)))
        except Exception as e:  # noqa: BLE001  (orbax raises many kinds; each one means "not this layout")
          lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()] or [type(e).__name__]
          why = why or next((ln for ln in lines if "OUT_OF_RANGE" in ln or "not valid" in ln
                             or "corrupt" in ln.lower()), lines[-1])
          continue
        break
      else:
        damaged.append((step, why[:200]))
        continue
    for (bad, why), j in zip(damaged, range(len(damaged), 0, -1)):  # the damaged ones are newer: reported, deleted
      print(f"train: checkpoint {bad} in {mgr.directory} does not restore ({why}); "
            f"{'trying the one before' if j > 1 else f'taking checkpoint {step}'}", file=sys.stderr, flush=True)
    for bad in steps[:i]:
      mgr.delete(bad)
    env = _unflat_env(tree["env"], env_template) if layout is layouts[0] else None
    # orbax's arrays are committed to a device, a fresh run's are not: jit keys its cache on that, so arrays
    # taken as they come would compile the epoch once more. Through the host they are placed as a fresh run's.
    ts, key = jax.tree_util.tree_map(jnp.asarray, jax.device_get((tree["ts"], tree["key"])))
    return ts, key, int(tree["epoch"]), env
  raise CheckpointError(f"--resume: none of the checkpoints {sorted(steps)} in {mgr.directory} restores: "
                        + "; ".join(f"{s}: {w}" for s, w in sorted(damaged)))


CKPT_SECONDS = 60.0  # default checkpoint cadence in wall time (--ckpt-seconds)


def add_checkpoint_args(p):
  """--ckpt-every and --ckpt-seconds (train.ppo's and train.apg's): read by `checkpoint_due` from the run."""
  p.add_argument("--ckpt-every", type=int, default=0,
                 help="checkpoint every N epochs (default 0: by wall time, --ckpt-seconds)")
  p.add_argument("--ckpt-seconds", type=float, default=CKPT_SECONDS,
                 help=f"with --ckpt-every 0: checkpoint after the first epoch that ends this many seconds after "
                      f"the last checkpoint (default {CKPT_SECONDS:g}); the end of a run and a stop by signal or "
                      f"--time-limit are always checkpointed")
  p.add_argument("--no-ckpt-envs", dest="ckpt_envs", action="store_false",
                 help="checkpoints hold no env states (they take about 0.1 MiB an env; without them a checkpoint "
                      "is the networks and optimiser states, small enough to carry a run to another machine); "
                      "--resume then continues the training state with new episodes")


def checkpoint_due(run: RunConfig, epoch: int, since_last: float) -> bool:
  """Whether the epoch just ended is checkpointed: every run.ckpt_every epochs when that is > 0, else
  once run.ckpt_seconds of wall time have passed since the last checkpoint (or the start). On a GPU an
  epoch takes seconds and a checkpoint (env states included) about as long, so checkpointing by the clock
  keeps what an interruption can lose to a minute without doubling the wall time."""
  every = int(run.ckpt_every)
  if every > 0:
    return epoch % every == 0
  return since_last >= float(run.ckpt_seconds)


def env_steps(ts) -> int:
  return int(np.asarray(ts.env_steps.hi, np.uint64) << np.uint64(32) | np.asarray(ts.env_steps.lo, np.uint64))


def write_config(out: pathlib.Path, **fields):
  """out/config.json (atomic): the fields (a train.run_config.RunConfig as its to_dict), then the time written."""
  fields = {k: v.to_dict() if isinstance(v, RunConfig) else v for k, v in fields.items()}
  tmp = out / "config.json.tmp"
  tmp.write_text(json.dumps(dict(fields, written=time.strftime("%Y-%m-%d %H:%M:%S")), indent=1, default=str))
  os.replace(tmp, out / "config.json")


def write_population(out: pathlib.Path, run: RunConfig, members: list, histories: list, **extra):
  """A --seeds run's own folder: config.json naming the seeds' folders (for --resume) and, once every seed so far
  has a history, learning_curves.png with their spread (histories: one per seed trained so far, in order)."""
  write_config(out, run=run, members=[m.out for m in members], **extra)
  if histories and all(histories):
    plot_population(histories, [m.seed for m in members[:len(histories)]], out / "learning_curves.png")


def write_outputs(out: pathlib.Path, run: RunConfig, trainer, ts, history: list):
  """policy.npz, config.json and learning_curve.png (atomic writes)."""
  from mjx_draco import policy as pol

  info = envs.env_info(trainer.env, run)
  steps = env_steps(ts)
  pol.export_npz(out / "policy.npz", trainer.params(ts), info, clip_obs=run.ppo.clip_obs,
                 extra=dict(env_steps=steps, run=run.out, recipe=run.recipe.name if run.recipe else None))
  write_config(out, run=run, env=info, env_steps=steps)
  plot_curve(history, out / "learning_curve.png")


SNAPSHOTS = "snapshots"


def write_snapshot(out: pathlib.Path, run: RunConfig, trainer, ts) -> pathlib.Path:
  """The policy as it is now, as snapshots/policy_<env steps>.npz (the candidates eval.select rates)."""
  from mjx_draco import policy as pol

  steps = env_steps(ts)
  path = out / SNAPSHOTS / f"policy_{steps:09d}.npz"
  path.parent.mkdir(parents=True, exist_ok=True)
  pol.export_npz(path, trainer.params(ts), envs.env_info(trainer.env, run), clip_obs=run.ppo.clip_obs,
                 extra=dict(env_steps=steps, run=run.out, recipe=run.recipe.name if run.recipe else None))
  return path


def _curve_axes(plt):
  fig, ax = plt.subplots(1, 2, figsize=(12, 4))
  ax[0].set_ylabel("reward per env step")
  ax[0].set_title("training envs (exploring) and probes (deterministic / zero residual)", fontsize=9)
  ax[1].set_ylabel("deterministic policy - zero residual, per step")
  ax[1].axhline(0.0, color="k", lw=0.8)
  for a in ax:
    a.set_xlabel("env steps (per policy)")
    a.grid(alpha=0.3)
  return fig, ax


def save_fig(fig, plt, path: pathlib.Path):
  fig.tight_layout()
  tmp = pathlib.Path(str(path) + ".tmp.png")
  fig.savefig(tmp, dpi=100)
  plt.close(fig)
  os.replace(tmp, path)


CURVES = (("train/reward_per_step", "training (with exploration noise)", "C0"),
          ("probe/policy_reward_per_step", "deterministic policy (probe)", "C2"),
          ("probe/zero_reward_per_step", "zero residual (probe: the MPC, with the run's scripted law if any)", "C3"))


def plot_curve(history: list, path: pathlib.Path):
  """learning_curve.png of one policy: reward per step of the training envs and of the probes, and the gain."""
  plot_population([history], None, path)


def plot_population(histories: list, seeds, path: pathlib.Path):
  """The learning curves of one policy (seeds None) or of several seeds: their mean and min-max band."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  n = min(len(h) for h in histories)
  if n == 0:
    return
  x = np.array([h["env_steps"] for h in histories[0][:n]])
  fig, ax = _curve_axes(plt)
  series = [(ax[0], k, label, col) for k, label, col in CURVES] + [(ax[1], "probe/gain_per_step", "gain", "C2")]
  for a, k, label, col in series:
    if k not in histories[0][n - 1]:
      continue
    y = np.array([[r.get(k, np.nan) for r in h[:n]] for h in histories])
    if seeds is None:
      a.plot(x, y[0], "o-", ms=2, color=col, label=label)
      continue
    a.plot(x, np.nanmean(y, 0), "-", color=col, label=f"{label}, mean of {len(seeds)} seeds")
    a.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), color=col, alpha=0.2)
  ax[0].legend(fontsize=8)
  if seeds is not None:
    ax[0].set_title(f"seeds {', '.join(map(str, seeds))}: mean and min-max band", fontsize=9)
  save_fig(fig, plt, path)


def load_history(out: pathlib.Path, upto_steps: int) -> list:
  path = out / "metrics.jsonl"
  if not path.exists():
    return []
  rows = []
  for line in path.read_text().splitlines():
    try:
      rows.append(json.loads(line))
    except json.JSONDecodeError:  # a line torn by a power loss or a full disk: the rows after it are lost too
      print(f"train: {path}: an unreadable line after {len(rows)} rows; keeping those", file=sys.stderr)
      break
  rows = [r for r in rows if r["env_steps"] <= upto_steps]
  path.write_text("".join(json.dumps(r) + "\n" for r in rows))  # drop epochs after the checkpoint
  return rows
