"""The outer training loop train.ppo and train.apg share: epochs to the run's timesteps, the progress bar (or one
log line an epoch), a metrics.jsonl row and TensorBoard scalars per policy and epoch, --time-limit, SIGTERM /
SIGINT (stop after the epoch in flight), the checkpoint cadence, snapshots and the outputs of every policy at each
checkpoint and at the end. What it trains is an `Algorithm` (train.ppo.PPO, train.apg.APG): the loop knows its
epochs, rows and outputs only through it. Every run is a list of policies (train.run_folder.member_runs: the run
itself, or one run per seed of --seeds), their states stacked on a policy axis (of size 1 for one policy)."""

import dataclasses
import json
import pathlib
import sys
import time

import jax

from train import run_folder as rf


@dataclasses.dataclass
class State:
  """The loop's state: the training state as the epoch takes it (`ts`: for train.ppo on several devices one
  copy per device), its un-replicated copy (`host`: steps, checkpoints, outputs), the env states and the loop
  key, each with the policy axis (leading, but train.ppo's env states on several devices: `env_axis`)."""

  ts: object
  host: object
  env: object
  key: object


class Algorithm:
  """What `train` runs. A subclass sets `cli` (the module of its command line, for the resume hint), `run` (the
  resolved run: timesteps, the checkpoint settings, snapshot_every) and `members` (the run of each policy, in
  order; their trees carry a leading policy axis, of size 1 for one policy), and gives:

    start(mgrs) -> (State, epoch)     fresh, or restored from each policy's checkpoint manager (`mgrs`)
    header(state) -> str              the line printed before training
    prepare(state)                    before the first epoch (train.apg: the window's compilation)
    epoch(state) -> (State, stats)    one epoch; stats on the host
    rows(stats, state, epoch, dt)     each policy's metrics.jsonl row of the epoch (dt: its seconds)
    progress(rows, bar) -> str        the progress bar's text (bar) or the epoch line's after its step count
    write_outputs(i, ts, history)     policy i's outputs (policy.npz, config.json, curves)
    saved(state, histories)           after every policy's outputs (a --seeds run's own folder)
    snapshot(i, ts)                   policy i's snapshot (only with run.snapshot_every)
    finish(state)                     checks once the loop has ended
    stopped(reason, steps) -> str     the line after a stop ("": none)
    done(state, steps, seconds) -> str  the last line
  """

  cli, run, members, env_axis = "", None, (), 0  # env_axis: the policy axis of the env states

  def part(self, tree, i: int):
    """Policy i's slice of a tree of every policy."""
    return rf.member(tree, i)

  def part_env(self, env, i: int):
    """Policy i's env states (as its checkpoint holds them)."""
    return rf.member(env, i, self.env_axis)

  def prepare(self, state):
    pass

  def saved(self, state, histories: list):
    pass

  def snapshot(self, i: int, ts):
    raise NotImplementedError

  def finish(self, state):
    pass


class StopRequest:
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


def train(algo: Algorithm, progress: bool = True, time_limit: float | None = None, t_start: float | None = None,
          clock_after_compile: bool = False):
  """Train (or resume) every policy of `algo` to run.timesteps; returns (State, [history per policy]).

  time_limit (seconds of wall time from t_start, default the call; with clock_after_compile from the end of
  `algo.prepare`): the run stops, checkpointed and exported, after the last epoch expected to end inside it
  (each epoch's duration estimated by the previous one); SIGTERM and SIGINT stop it the same way after the
  epoch in flight."""
  from tensorboardX import SummaryWriter

  t_start = time.time() if t_start is None else t_start
  run = algo.run
  outs = [pathlib.Path(m.out) for m in algo.members]
  for out in outs:
    out.mkdir(parents=True, exist_ok=True)
  mgrs = [rf.manager(out) for out in outs]
  state, epoch0 = algo.start(mgrs)
  n = rf.env_steps(algo.part(state.host, 0))
  histories = [rf.load_history(out, n) for out in outs]
  tbs = [SummaryWriter(str(out / "tb")) for out in outs]
  print(algo.header(state), flush=True)
  bar = None
  if progress:
    from tqdm import tqdm

    bar = tqdm(total=run.timesteps, initial=min(n, run.timesteps), unit="step", unit_scale=True,
               dynamic_ncols=True)
  if n < run.timesteps:
    algo.prepare(state)
  if clock_after_compile:
    t_start = time.time()
  epoch, reason, t_saved = epoch0, "", time.time()
  stop = StopRequest()
  while n < run.timesteps and not reason:
    t0 = time.time()
    state, stats = algo.epoch(state)
    dt = time.time() - t0
    epoch += 1
    n_before, n = n, rf.env_steps(algo.part(state.host, 0))
    rows = algo.rows(stats, state, epoch, dt)
    for out, tb, row, history in zip(outs, tbs, rows, histories):
      history.append(row)
      with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")
      for k, v in row.items():
        if k not in ("env_steps", "epoch"):
          tb.add_scalar(k, v, n)
      tb.flush()
    if bar is not None:
      bar.update(min(n, run.timesteps) - bar.n)
      bar.set_postfix_str(algo.progress(rows, bar=True))
    else:
      print(f"epoch {epoch}: {n} steps, {algo.progress(rows, bar=False)}", flush=True)
    late = time_limit is not None and time.time() - t_start + dt > time_limit
    reason = stop.reason or (f"--time-limit {time_limit:g} s" if late else "")
    final = n >= run.timesteps or bool(reason)
    every = run.snapshot_every
    if every and (n // every > n_before // every or final):
      for i in range(len(outs)):
        algo.snapshot(i, algo.part(state.host, i))
    if rf.checkpoint_due(run, epoch, time.time() - t_saved) or final:
      _save(algo, state, mgrs, epoch, histories)
      t_saved = time.time()
  if bar is not None:
    bar.close()
  stop.restore()
  if epoch == epoch0:  # nothing left to do (resumed a finished run)
    _save(algo, state, mgrs, epoch, histories, checkpoint=False)
  algo.finish(state)
  for tb in tbs:
    tb.close()
  line = algo.stopped(reason, n) if reason else ""
  if line:
    print(line, flush=True)
  print(algo.done(state, n, time.time() - t_start), flush=True)
  return state, histories


def _save(algo: Algorithm, state: State, mgrs: list, epoch: int, histories: list, checkpoint: bool = True):
  """Every policy's checkpoint (training state, loop key and, unless run.ckpt_envs is off, env states) and
  outputs, then `algo.saved`."""
  envs = jax.device_get(state.env) if checkpoint and algo.run.ckpt_envs else None
  for i, mgr in enumerate(mgrs):
    ts = algo.part(state.host, i)
    if checkpoint:
      rf.save_checkpoint(mgr, epoch, ts, algo.part(state.key, i), None if envs is None else algo.part_env(envs, i))
    algo.write_outputs(i, ts, histories[i])
  algo.saved(state, histories)


def split(key):
  """Every policy's key (a leading policy axis) split in two: (keys, subkeys)."""
  ks = jax.vmap(jax.random.split)(key)
  return ks[:, 0], ks[:, 1]


def epoch_metrics(stats: dict) -> dict:
  """Host-side means over the episodes that ended in an epoch."""
  s = {k: float(v) for k, v in stats.items()}
  n = s.pop("episodes")
  out = {"train/reward_per_step": s.pop("reward_per_step"), "train/episodes": n}
  for k in list(s):
    if k.startswith("loss/"):
      out[f"train/{k}"] = s.pop(k)
    elif k.startswith("probe/"):
      out[k] = s.pop(k)
    elif k.startswith("count/"):  # totals over the epoch
      out[f"train/{k[len('count/'):]}"] = s.pop(k)
  if "probe/policy_reward_per_step" in out:
    out["probe/gain_per_step"] = out["probe/policy_reward_per_step"] - out["probe/zero_reward_per_step"]
  if n > 0:
    out["train/episode_reward"] = s.pop("sum_reward") / n
    out["train/episode_length"] = s.pop("length") / n
    for k, v in s.items():
      out[f"episode/{k}" if not k.startswith("reward/") else k] = v / n
  return out
