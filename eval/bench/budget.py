"""The whole training budget of the main command on the card it runs on, in one benchmark.

  python -m eval.bench.budget --out out/budget.json                    # GPU: 4096 envs, populations 1, 3, 5
  python -m eval.bench.budget --envs 8 --pops 1,2 --repeats 1 --ticks 10   # CPU: the same measurements, tiny
  python -m eval.bench.budget --physics warp --out out/budget_warp.json   # the same on MuJoCo Warp (warp-lang)

Measured, at --envs envs per policy:
  physics     MJX physics alone (eval.bench's physics stage: the denominator of every ratio);
  env_high    the default RL env (high frequency, zero residual) through brax's wrappers, and its share of physics;
  ppo         one PPO update (collection + learning) of the main command's program for each population size in
              --pops: the run `python -m train.ppo --envs N --seeds 0,..,P-1` resolves (the default recipe, its
              probe envs, one update per compiled epoch), built by train.ppo itself; per population the first
              epoch (compilation and one epoch: the main command's start-up cost), the median epoch and the env
              steps/s of the whole program (every policy);
  probes      the smallest population again without probe envs: the probes' share of an update;
  checkpoint  the largest population's per-policy checkpoints (train.run_folder.save_checkpoint, as train.ppo
              writes them) with and without the env states, median seconds for all policies.
From these, per population, the projected wall time of P policies x --steps env steps each in one program
(`projection`): first epoch + the remaining updates at the median epoch + one checkpoint per --snapshots.

The JSON (--out, rewritten after every measurement) holds meta (card, date, versions), the records and the
projections; docs/RESULTS.md's throughput rows come from it (eval.results kind "budget"). A call cut short (a GPU
call's time limit) leaves what it finished; the same command again on the same card continues: the measurements
already in --out are kept (each record says when it was made) and only the rest run (--fresh: all again).
"""

import argparse
import json
import math
import pathlib
import shutil
import sys
import tempfile
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax

from eval.bench import budget_report, report, stages, timing
from eval.bench.variants import Setup


def _err(msg):
  raise SystemExit(f"eval.bench.budget: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--envs", type=int, default=4096, help="envs per policy (default 4096)")
  p.add_argument("--pops", default="1,3,5", help="population sizes (policies in one program), default 1,3,5")
  p.add_argument("--repeats", type=int, default=3, help="timed calls (epochs) per measurement (default 3)")
  p.add_argument("--ticks", type=int, default=50, help="control ticks per physics/env call (multiple of 5)")
  p.add_argument("--steps", type=float, default=16e6, help="env steps per policy to project (default 16e6)")
  p.add_argument("--snapshots", type=int, default=12, help="checkpoints in the projected run (default 12)")
  p.add_argument("--physics", default="jax", choices=("jax", "warp"),
                 help="the physics of every measurement: MJX's JAX implementation (default) or MuJoCo Warp "
                      "(train.ppo --physics)")
  p.add_argument("--out", default=None, help="JSON file to write")
  p.add_argument("--fresh", action="store_true",
                 help="measure everything again, even what an earlier call on this card left in --out")
  args = p.parse_args(argv)
  try:
    args.pop_list = sorted({int(x) for x in args.pops.split(",") if x.strip()})
  except ValueError:
    _err(f"--pops expects comma-separated population sizes, e.g. 1,3,5; got '{args.pops}'")
  if not args.pop_list or min(args.pop_list) < 1:
    _err(f"--pops: population sizes must be >= 1, got '{args.pops}'")
  for flag in ("envs", "repeats", "snapshots"):
    if getattr(args, flag) < 1:
      _err(f"--{flag} must be >= 1, got {getattr(args, flag)}")
  if args.ticks < 5 or args.ticks % 5:
    _err(f"--ticks must be a positive multiple of 5 (one RL step = 5 control ticks), got {args.ticks}")
  if not args.steps > 0:
    _err(f"--steps must be > 0, got {args.steps}")
  if args.physics == "warp":
    from mjx_draco import robot  # pylint: disable=import-outside-toplevel

    why = robot.warp_available()
    if why:
      _err(f"--physics warp: {why}")
  if args.out:
    from eval import rollout  # pylint: disable=import-outside-toplevel

    rollout.check_writable("--out", args.out)
  return args


def projection(first_epoch_s: float, epoch_s: float, steps_per_epoch: int, steps: float, pop: int,
               snapshots: int, checkpoint_s: float | None) -> dict:
  """Wall time of `pop` policies x `steps` env steps in one program: the first epoch (compilation + one epoch),
  then the remaining epochs at `epoch_s` each, plus `snapshots` checkpoints of `checkpoint_s` (None: not counted).
  `steps_per_epoch` is one policy's env steps per epoch."""
  epochs = max(1, math.ceil(steps / steps_per_epoch))
  train_s = first_epoch_s + (epochs - 1) * epoch_s
  ckpt = 0.0 if checkpoint_s is None else snapshots * checkpoint_s
  total = train_s + ckpt
  return dict(pop=pop, steps_per_policy=int(epochs * steps_per_epoch), epochs=epochs, first_epoch_s=first_epoch_s,
              epochs_s=train_s, checkpoints_s=ckpt, total_s=total,
              env_steps_per_s=pop * epochs * steps_per_epoch / total)


KEPT_ARGS = ("envs", "ticks", "repeats", "physics")  # what makes earlier records comparable (not steps, pops)
ARG_DEFAULTS = dict(physics="jax")  # in the JSONs written before the argument existed


def kept(previous: dict | None, meta: dict) -> dict:
  """The records of an earlier call's JSON (`previous`) that this call keeps: {"results": {...}, "ppo": {...}},
  only "ok" ones, and nothing unless it ran on the same card and backend with the same envs, ticks and repeats."""
  empty = dict(results={}, ppo={})
  if not previous or "meta" not in previous:
    return empty
  pm = previous["meta"]
  same = (pm.get("device_kind"), pm.get("backend")) == (meta["device_kind"], meta["backend"]) and all(
      pm.get("args", {}).get(k, ARG_DEFAULTS.get(k)) == meta["args"].get(k, ARG_DEFAULTS.get(k)) for k in KEPT_ARGS)
  if not same:
    return empty
  return dict(results={k: v for k, v in previous.get("results", {}).items() if budget_report.ok(v)},
              ppo={k: v for k, v in previous.get("ppo", {}).items() if budget_report.ok(v)})


def _utc() -> str:
  return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _load(path) -> dict | None:
  try:
    return json.loads(pathlib.Path(path).read_text())
  except (OSError, ValueError):
    return None


def _ppo_run(envs: int, pop: int, out: pathlib.Path, probe: bool, physics: str = "jax") -> dict:
  """The run dict train.ppo resolves for the main command with `pop` seeds (one update per compiled epoch) on
  `physics`."""
  from train import ppo as tppo  # pylint: disable=import-outside-toplevel

  argv = ["--envs", str(envs), "--seeds", ",".join(str(k) for k in range(pop)), "--out", str(out),
          "--epoch-updates", "1", "--no-progress", "--no-select", "--physics", physics] + (
              [] if probe else ["--probe-envs", "0"])
  return tppo.resolve(tppo.parse_args(argv))


def measure_update(run: dict, repeats: int) -> tuple[dict, tuple]:
  """First epoch and median epoch of train.ppo's learner for `run`; (record, (learner, training state, env states,
  key) after the timed epochs)."""
  from train import trainer as ttrainer  # pylint: disable=import-outside-toplevel

  trainer = ttrainer.PPOLearner(run)
  pop = trainer.pop
  keys = jax.random.split(jax.random.PRNGKey(0), pop)
  key = keys if pop > 1 else keys[0]
  t0 = time.perf_counter()
  ts, env_state = trainer.replicate(trainer.init_state(key)), trainer.reset_envs(key)
  jax.block_until_ready((ts, env_state))
  init_s = time.perf_counter() - t0
  t = stages.time_epochs(trainer, key, ts, env_state, repeats)
  per_epoch = trainer.steps_per_update * trainer.epoch_updates  # one policy's env steps
  rec = dict(status="ok", pop=pop, envs=trainer.n_envs, probe_envs=2 * trainer.n_probe, init_s=init_s,
             first_epoch_s=t.compile_s, times_s=t.times_s, median_s=t.median_s, steps_per_epoch=per_epoch,
             env_steps_per_s=pop * per_epoch / t.median_s, env_steps_per_s_per_policy=per_epoch / t.median_s)
  return rec, (trainer, t.carry[0], t.carry[1], key)


def measure_checkpoint(trainer, ts, env_state, key, folder: pathlib.Path, repeats: int) -> dict:
  """Median seconds to checkpoint every policy of a population (as train.ppo does after an epoch), with and
  without the env states (--no-ckpt-envs)."""
  from train import run_folder  # pylint: disable=import-outside-toplevel

  out, host = {}, jax.device_get(ts)
  for with_env in (False, True):
    times = []
    for r in range(repeats):
      mgrs = [run_folder.manager(folder / f"{'env' if with_env else 'noenv'}{r}" / f"seed{i}")
              for i in range(trainer.pop)]
      t0 = time.perf_counter()
      for i, mgr in enumerate(mgrs):
        env_i = trainer.member(env_state, i) if with_env else None
        run_folder.save_checkpoint(mgr, 1, trainer.member(host, i), trainer.member(key, i), env_i)
      times.append(time.perf_counter() - t0)
    out["with_env_s" if with_env else "without_env_s"] = sorted(times)[len(times) // 2]
  return out


def main(argv=None):
  args = parse_args(argv)
  res = dict(meta=dict(device_kind=jax.devices()[0].device_kind, backend=jax.default_backend(),
                       jax_version=jax.__version__, date=time.strftime("%Y-%m-%d"),
                       time_utc=_utc(), loadavg_1min_start=timing.loadavg(),
                       args=dict(envs=args.envs, pops=args.pop_list, repeats=args.repeats, ticks=args.ticks,
                                 steps=args.steps, snapshots=args.snapshots, physics=args.physics)),
             results={}, ppo={}, projection={})
  if args.out and not args.fresh:
    previous = _load(args.out)
    old = kept(previous, res["meta"])
    res["results"], res["ppo"] = old["results"], old["ppo"]
    if old["results"] or old["ppo"]:
      res["meta"]["continues"] = previous["meta"].get("time_utc")

  def save():
    if args.out:
      report.write_json(args.out, res)

  def record(rec):
    return dict(rec, measured_utc=_utc())

  def have(rec, what):
    if budget_report.ok(rec):
      print(f"  {what}: kept from {rec.get('measured_utc', res['meta'].get('continues'))}", flush=True)
      return True
    return False

  print(f"budget: {res['meta']['device_kind']} ({res['meta']['backend']}), {args.envs} envs per policy, "
        f"populations {args.pop_list}, physics {args.physics}", flush=True)
  su = Setup((0.0, 0.0, 0.0), impl=args.physics)
  donate = jax.default_backend() != "cpu"
  n = args.envs
  if not have(res["results"].get("physics"), "physics"):
    print("  physics ...", end="", flush=True)
    res["results"]["physics"] = record(stages.measure(su, "physics", n, args.ticks, args.repeats, 1, donate, None))
    print(f" {report.fmt_rate(res['results']['physics']['rl_steps_per_s'])} RL steps/s", flush=True)
    save()
  phys = res["results"]["physics"]
  if not have(res["results"].get("env_high"), "env_high"):
    print("  env_high ...", end="", flush=True)
    env = stages.measure_env(su, "env_high", n, args.ticks, args.repeats, 1)
    env["of_physics"] = env["rl_steps_per_s"] / phys["rl_steps_per_s"]
    res["results"]["env_high"] = record(env)
    print(f" {report.fmt_rate(env['rl_steps_per_s'])} RL steps/s ({env['of_physics']:.3f} of physics)", flush=True)
    save()
  tmp = pathlib.Path(tempfile.mkdtemp(prefix="mjx_draco_budget_"))
  big, small = args.pop_list[-1], args.pop_list[0]
  try:
    last = None  # the largest population's learner and state, for the checkpoint measurement
    for pop in args.pop_list:
      name = f"ppo, {pop} polic{'y' if pop == 1 else 'ies'}"
      if have(res["ppo"].get(str(pop)), name):
        continue
      last = None  # the previous population's learner and state go before the next one is built
      print(f"  {name} ...", end="", flush=True)
      rec, state = measure_update(_ppo_run(n, pop, tmp / f"pop{pop}", True, args.physics), args.repeats)
      last = state if pop == big else None
      res["ppo"][str(pop)] = record(rec)
      print(f"; first epoch {rec['first_epoch_s']:.1f} s, median {rec['median_s']:.2f} s -> "
            f"{report.fmt_rate(rec['env_steps_per_s'])} env steps/s", flush=True)
      save()
    if not have(res["results"].get("checkpoint"), "checkpoint"):
      if last is None:  # its population was kept from an earlier call: built again (not timed) for its state
        print(f"  ({big} policies built again for the checkpoint)", end="", flush=True)
        _, last = measure_update(_ppo_run(n, big, tmp / f"pop{big}b", True, args.physics), 1)
      print("  checkpoint ...", end="", flush=True)
      ck = measure_checkpoint(*last, tmp / "ckpt", args.repeats)  # the largest population, after its epochs
      ck["pop"] = big
      res["results"]["checkpoint"] = record(dict(ck, status="ok"))
      print(f" {ck['without_env_s']:.2f} s ({ck['with_env_s']:.2f} s with env states) for {big} policies", flush=True)
      save()
    del last
    if not have(res["results"].get("ppo_no_probes"), "ppo without probes"):
      print(f"  ppo without probes, {small} polic{'y' if small == 1 else 'ies'} ...", end="", flush=True)
      nop, _ = measure_update(_ppo_run(n, small, tmp / "noprobe", False, args.physics), args.repeats)
      nop["probe_share"] = 1.0 - nop["median_s"] / res["ppo"][str(small)]["median_s"]
      res["results"]["ppo_no_probes"] = record(nop)
      print(f"; median {nop['median_s']:.2f} s: the probes take {100 * nop['probe_share']:.1f} % of an update",
            flush=True)
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  ck_all = res["results"]["checkpoint"]
  for p in args.pop_list:
    rec = res["ppo"][str(p)]
    ck = ck_all["without_env_s"] * p / ck_all["pop"]
    res["projection"][str(p)] = projection(rec["first_epoch_s"], rec["median_s"], rec["steps_per_epoch"], args.steps,
                                           p, args.snapshots, ck)
  save()
  print(f"\nprojected wall time of P policies x {args.steps / 1e6:g} M env steps in one program "
        f"({args.snapshots} checkpoints):")
  for p, pr in res["projection"].items():
    print(f"  {p} polic{'y' if p == '1' else 'ies'}: {pr['total_s']:.0f} s (first epoch {pr['first_epoch_s']:.0f} s, "
          f"{pr['epochs'] - 1} more epochs {pr['epochs_s'] - pr['first_epoch_s']:.0f} s, checkpoints "
          f"{pr['checkpoints_s']:.0f} s) = {report.fmt_rate(pr['env_steps_per_s'])} env steps/s end to end")
  if args.out:
    print(f"wrote {args.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
