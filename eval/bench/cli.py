"""Throughput of the DRACO 3 stack in MJX: env ticks/s and RL steps/s per stage and batch size.

  python -m eval.bench                                   # default batches: 1,1024,4096 (GPU), 1,16 (CPU)
  python -m eval.bench --batches 1,8 --ticks 20 --repeats 3
  python -m eval.bench --stages physics,full --batches 4096 --out bench.json
  python -m eval.bench --stages ppo --batches 4096 --ppo-devices 1,2,4   # PPO scaling, 4096 envs per device

Stages (each one jitted function: vmap over B envs of a lax.scan over --ticks control ticks):
  physics  mjx.step with a joint PD towards the nominal crouch (the ratio's denominator);
  physics_split  the same with robot.physics_step, the controller's split step (fresh kinematics), in
           place of mjx.step: the cost of the split against mjx.step;
  wbc      ctrl.tick (FSM + swing + WBC QP) + mjx.step, no MPC plan;
  full     the controller as eval/rollout.py runs it: ctrl.control_step = plan() when due (one MPC
           per RL step; under vmap the cond becomes a select, so every env pays for it) + plan_every
           ticks of ctrl.tick + mjx.step (--ticks is rounded down to a multiple of plan_every);
  mpc      ctrl.mpc.solve alone on B sampled problems, one solve per "tick" (t_r varies per
           tick so nothing is loop-invariant); its rate is MPC solves/s;
  env_high, env_low  mjx_draco.env (forward task, zero residual) through brax's vmap / auto-reset wrappers;
  ppo      one epoch of train.ppo's trainer (collection + learning).

Per (stage, batch): lower + compile time, --warmup untimed calls (default 1), then --repeats timed
calls (each ends with block_until_ready); the state carries over from call to call, so envs keep
evolving (cmd = 0 by default: from the nominal pose, 0.1 s of balance, then stepping in place).
Reported: median seconds per call, ticks/s = B * ticks / median, RL steps/s = ticks/s / plan_every
(MPC: solves/s, one per RL step),
the ratio to physics at the same batch, and sanity counters: WBC fallbacks (s.n_fallback) and
non-finite MPC results during the timed calls, envs still standing (CoM z > 0.45 m) and mean
footsteps taken. A batch that runs out of memory is reported as "oom" and the run goes on.

Controller variants (--variants default,default+seg1,...): + joined ControllerConfig overrides in train.ppo --ctrl's
NAME=VALUE syntax, with short tokens segN (wbc_cfg.rho_segments), itN (wbc_cfg.iters), dot / pallas (the ADMM
loop's matvec), plan0 (the MPC once per control step); see eval/bench/variants.py.

JSON (--out): meta (device_kind, backend, jax/mujoco versions, date, cpu count, host load, args, cache),
results[stage][batch] (status, compile_s, warmup_s, times_s, median_s, ticks_per_s,
rl_steps_per_s, sanity counters), ratios[batch] (wbc/physics, full/physics in ticks/s). The file is
rewritten after every measurement, so a crash keeps what was measured so far.

PPO over several devices (--ppo-devices 1,2,...): train.ppo's PPOLearner data-parallel over d local devices
at a fixed per-device batch, each --batches entry taken as envs per device (d devices: envs = batch x d,
the update's samples and minibatches grow with d). JSON key ppo_scaling[envs per device][d]: the ppo
record (devices, envs, rl_steps_per_s = env steps/s of collection + learning, ...) plus efficiency =
(steps/s per device at d) / (steps/s per device at the smallest d measured, normally 1); 1.0 is linear
scaling. With the ppo stage also in --stages, its (one-device) result is reused for d = 1.
"""

import argparse
import gc
import glob
import json
import os
import pathlib
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax

from eval import reference
from eval.bench import accuracy, report, stages
from eval.bench.timing import failure_record, loadavg
from eval.bench.variants import Setup, parse_variant

DEFAULT_BATCHES = {"gpu": (1, 1024, 4096), "cpu": (1, 16)}


def parse_int_list(text: str, name: str) -> list[int]:
  """'1,64,1024' -> [1, 64, 1024] (order kept, duplicates dropped), with clear errors."""
  out = []
  for tok in text.split(","):
    tok = tok.strip()
    if not tok:
      continue
    try:
      v = int(tok)
    except ValueError:
      raise SystemExit(f"{name} expects comma-separated positive integers (e.g. 1,1024,4096), got '{text}'") from None
    if v < 1:
      raise SystemExit(f"{name}: every batch size must be >= 1, got {v}")
    if v not in out:
      out.append(v)
  if not out:
    raise SystemExit(f"{name} is empty")
  return out


def parse_device_list(text: str) -> list[int]:
  """'1,2,4' -> [1, 2, 4] (sorted, duplicates dropped), each between 1 and the local device count."""
  try:
    out = sorted({int(t) for t in text.split(",") if t.strip()})
  except ValueError:
    raise SystemExit(f"--ppo-devices expects comma-separated device counts (e.g. 1,2), got '{text}'") from None
  local = jax.local_device_count()
  if not out or out[0] < 1 or out[-1] > local:
    raise SystemExit(f"--ppo-devices: device counts must be between 1 and the {local} local device"
                     f"{'s' if local > 1 else ''} ({jax.default_backend()}), got '{text}'")
  return out


def parse_stages(text: str) -> list[str]:
  """'physics,full' -> ['physics', 'full'] in canonical order; physics first if present."""
  names = [t.strip() for t in text.split(",") if t.strip()]
  bad = [n for n in names if n not in stages.STAGES]
  if bad or not names:
    raise SystemExit(f"--stages: unknown stage(s) {bad or names}; choose from {','.join(stages.STAGES)}")
  return [s for s in stages.STAGES if s in names]


def _names(text: str) -> list[str]:
  return [v.strip() for v in text.split(",") if v.strip()]


def parse_args(argv=None):
  """The arguments, checked before anything is built (a bad one is a SystemExit with one line)."""
  p = argparse.ArgumentParser(prog="python -m eval.bench", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--batches", default=None,
                 help="comma-separated batch sizes (default: 1,1024,4096 on GPU, 1,16 on CPU)")
  p.add_argument("--ticks", type=int, default=50, help="control ticks per timed call (lax.scan length)")
  p.add_argument("--repeats", type=int, default=5, help="timed calls per (stage, batch); the median is reported")
  p.add_argument("--warmup", type=int, default=1,
                 help="untimed calls after the compile (more: time later in the gait, e.g. while stepping)")
  p.add_argument("--stages", default=",".join(stages.STAGES), help=f"subset of {','.join(stages.STAGES)}")
  p.add_argument("--vx", type=float, default=0.0, help="commanded forward speed (default 0: step in place)")
  p.add_argument("--vy", type=float, default=0.0)
  p.add_argument("--yaw-rate", type=float, default=0.0)
  p.add_argument("--no-donate", action="store_true",
                 help="do not donate the carry's buffers to each timed call (the default on a GPU donates them)")
  p.add_argument("--no-cache", action="store_true",
                 help="disable the persistent compilation cache (true compile times on a repeat run)")
  p.add_argument("--variants", default="default",
                 help="comma-separated WBC variants for the wbc/full/env_high/env_low/ppo stages, e.g. "
                      "default,default+seg1,default+seg1+plan0 (tokens: default segN itN dot pallas plan0, or a "
                      "ControllerConfig NAME=VALUE as in --ctrl)")
  p.add_argument("--profile", default=None,
                 help="directory: after timing, trace one call of every wbc/full stage with jax.profiler and "
                      "write the per-scope breakdown (wbc_build, wbc_solve, mpc, fsm_swing, physics, other)")
  p.add_argument("--accuracy", default=None,
                 help="npz of WBC QPs with float64 references (eval.bench --dump-problems on a host with osqp): "
                      "solve them with each variant on this device and report the torque errors")
  p.add_argument("--accuracy-variants", default=None,
                 help="comma-separated variants for --accuracy / --dump-closed-loop (default: --variants)")
  p.add_argument("--closed-loop-variants", default=None,
                 help="comma-separated variants for --dump-closed-loop (default: --accuracy-variants)")
  p.add_argument("--dump-problems", default=None, help="host with osqp: write the --accuracy npz here and exit")
  p.add_argument("--dump-closed-loop", default=None,
                 help="npz: run the 0.3 m/s closed-loop walk of the WBC test with each variant here, save its QPs")
  p.add_argument("--check-closed-loop", default=None,
                 help="host with osqp: float64 torque errors of a --dump-closed-loop npz (a file or a glob), then exit")
  p.add_argument("--mjx-iterations", type=int, default=None, help="override the model's solver iterations")
  p.add_argument("--mjx-ls-iterations", type=int, default=None, help="override the model's line-search iterations")
  p.add_argument("--ppo-devices", default=None,
                 help="comma-separated local device counts, e.g. 1,2,4: PPO env steps/s and scaling efficiency "
                      "data-parallel over that many devices, --batches envs per device (JSON key ppo_scaling)")
  p.add_argument("--out", default=None, help="write the results as JSON here")
  args = p.parse_args(argv)
  args.ppo_device_list = parse_device_list(args.ppo_devices) if args.ppo_devices else []
  args.variant_list = _names(args.variants)
  args.acc_variant_list = _names(args.accuracy_variants or ",".join(args.variant_list))
  args.cl_variant_list = _names(args.closed_loop_variants or ",".join(args.acc_variant_list))
  if not args.variant_list:
    raise SystemExit("--variants is empty")
  for v in args.variant_list + args.acc_variant_list + args.cl_variant_list:
    parse_variant(v)
  if args.ticks < 1:
    raise SystemExit("--ticks must be >= 1")
  if args.ticks % 5:
    raise SystemExit("--ticks must be a multiple of 5 (one RL step = 5 control ticks)")
  if args.repeats < 1:
    raise SystemExit("--repeats must be >= 1")
  if args.warmup < 1:
    raise SystemExit("--warmup must be >= 1 (the first call after the compile is never timed)")
  args.stage_list = parse_stages(args.stages)
  if args.batches is None:
    args.batch_list = list(DEFAULT_BATCHES.get(jax.default_backend(), DEFAULT_BATCHES["gpu"]))
  else:
    args.batch_list = parse_int_list(args.batches, "--batches")
  for flag in ("mjx_iterations", "mjx_ls_iterations"):
    if getattr(args, flag) is not None and getattr(args, flag) < 1:
      raise SystemExit(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(args, flag)}")
  if args.accuracy and not pathlib.Path(args.accuracy).is_file():
    raise SystemExit(f"--accuracy: no such file {args.accuracy}")
  if args.check_closed_loop and not any(pathlib.Path(f).is_file() for f in glob.glob(args.check_closed_loop)):
    raise SystemExit(f"--check-closed-loop: no file matches {args.check_closed_loop}")
  for flag in ("dump_problems", "check_closed_loop"):
    if getattr(args, flag):
      try:
        reference.require_osqp()
      except ImportError as e:
        raise SystemExit(f"--{flag.replace('_', '-')}: {e}") from None
  # eval.rollout pulls in mjx_draco.env and brax; only a path to check needs it.
  from eval import rollout  # pylint: disable=import-outside-toplevel

  for flag in ("out", "dump_problems", "dump_closed_loop", "profile"):
    if getattr(args, flag):
      rollout.check_writable(f"--{flag.replace('_', '-')}", getattr(args, flag), folder=flag == "profile")
  return args


def measure_point(su: Setup, stage: str, n: int, args, donate: bool) -> dict:
  """One (stage, batch) measurement, printed on the current line."""
  if stage == "ppo":
    rec = stages.measure_ppo(su, n, args.repeats)
  elif stage in stages.ENV_STAGES:
    rec = stages.measure_env(su, stage, n, args.ticks, args.repeats, args.warmup)
  else:
    prof = args.profile if stage in ("wbc", "full") else None
    rec = stages.measure(su, stage, n, args.ticks, args.repeats, args.warmup, donate, prof)
  rate = rec["solves_per_s"] if stage == "mpc" else rec["ticks_per_s"]
  extra = f", fallbacks {rec['fallback_timed']}" if "fallback_timed" in rec else ""
  if "steps_mean" in rec:
    extra += f", footsteps/env {rec['steps_mean']:.1f}"
  if "standing" in rec:
    extra += f", standing {rec['standing']}/{n}"
  print(f"; median {rec['median_s'] * 1e3:.2f} ms/call -> {report.fmt_rate(rate)} "
        f"{'solves' if stage == 'mpc' else 'ticks'}/s, {report.fmt_rate(rec['rl_steps_per_s'])} RL steps/s{extra}",
        flush=True)
  pr = rec.get("profile")
  if pr is not None and pr.get("status") == "ok":
    scopes = ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in pr["by_scope_s"].items())
    print(f"    profile (kernel time per call): {scopes}; busy {pr['kernel_busy_s'] * 1e3:.2f} of "
          f"{pr['wall_s'] * 1e3:.2f} ms wall", flush=True)
  elif pr is not None:
    print(f"    profile failed: {pr.get('message')}", flush=True)
  return rec


def ppo_scaling(su: Setup, res: dict, args, save) -> int:
  """The --ppo-devices sweep into res["ppo_scaling"]; returns the number of errors."""
  res["ppo_scaling"] = {}
  n_err = 0
  for per in args.batch_list:
    row = res["ppo_scaling"][str(per)] = {}
    for d in args.ppo_device_list:
      n = per * d
      print(f"  ppo scaling: {d} device{'s' if d > 1 else ' '} x {per} envs = {n:<6} ...", end="", flush=True)
      prev = res["results"].get("ppo", {}).get(str(per))
      try:
        if d == 1 and prev is not None and prev.get("status") == "ok":
          rec = dict(prev, reused="results.ppo")
          print(" (the ppo stage's result)", end="")
        else:
          rec = stages.measure_ppo(su, n, args.repeats, d)
        print(f"; median {rec['median_s'] * 1e3:.2f} ms/epoch -> {report.fmt_rate(rec['rl_steps_per_s'])} "
              "env steps/s", flush=True)
      except Exception as e:  # noqa: BLE001  (one bad point must not end the run)
        rec = failure_record(e, n)
        n_err += rec["status"] == "error"
        print(f"\n    {'OUT OF MEMORY' if rec['status'] == 'oom' else 'ERROR'} at {d} devices, B={n}: "
              f"{rec['message']}", flush=True)
      rec.update(devices=d, envs_per_device=per)
      row[str(d)] = rec
      for dd, eff in report.scaling_efficiency(row).items():
        row[str(dd)]["efficiency"] = eff
      gc.collect()
      save()
  return n_err


def _per_variant(res: dict, key: str, variants, setups, run, save) -> int:
  """res[key][variant] = run(setup, variant) for each variant (an error is recorded, not raised); the error count."""
  res[key] = {}
  n_err = 0
  for v in variants:
    try:
      res[key][v] = run(setups[v], v)
    except Exception as e:  # noqa: BLE001  (one variant's failure must not end the run)
      n_err += 1
      res[key][v] = dict(status="error", message=str(e)[:300])
    print(f"  {key.replace('_', ' ')} {v}: {json.dumps(res[key][v])}", flush=True)
    save()
  return n_err


def main(argv=None):
  args = parse_args(argv)
  if args.dump_problems:
    accuracy.dump_problems(args.dump_problems)
    return 0
  if args.check_closed_loop:
    for f in sorted(glob.glob(args.check_closed_loop)):
      print(f, json.dumps(accuracy.check_closed_loop(f)), flush=True)
    return 0
  if args.no_cache:
    jax.config.update("jax_enable_compilation_cache", False)
  backend = jax.default_backend()
  print(f"bench: {jax.devices()[0].device_kind} ({backend}), jax {jax.__version__}; batches {args.batch_list}, "
        f"{args.ticks} ticks/call, {args.warmup} warm-up + {args.repeats} timed calls, "
        f"stages {','.join(args.stage_list)}, WBC variants {','.join(args.variant_list)}", flush=True)
  load = loadavg()
  if backend == "cpu" and load is not None and load > 0.5 * (os.cpu_count() or 1):
    print(f"  note: host load average {load:.2f} on {os.cpu_count()} cores; other processes skew CPU timings",
          flush=True)
  if "physics" not in args.stage_list:
    print("  note: no physics stage in this run, so no ratios are reported", flush=True)
  t_start = time.perf_counter()
  cmd = (args.vx, args.vy, args.yaw_rate)
  setups = {v: Setup(cmd, v, args.mjx_iterations, args.mjx_ls_iterations)
            for v in dict.fromkeys(args.variant_list + args.acc_variant_list + args.cl_variant_list)}
  su0 = setups[args.variant_list[0]]
  res = dict(meta=report.metadata(su0, args), results={}, ratios={})
  res["meta"]["variants"] = {v: parse_variant(v) for v in args.variant_list}
  multi = len(args.variant_list) > 1
  keys = []  # (result key, stage, setup)
  for st in args.stage_list:
    if st in ("physics", "physics_split", "mpc"):
      keys.append((st, st, su0))
    else:
      keys += [(f"{st}@{v}" if multi else st, st, setups[v]) for v in args.variant_list]
  for key, _, _ in keys:
    res["results"][key] = {}
  donate = backend != "cpu" and not args.no_donate
  n_err = 0

  def save():
    if args.out:
      res["ratios"] = report.ratios(res["results"], args.batch_list)
      report.write_json(args.out, res)

  if args.accuracy:
    n_err += _per_variant(res, "accuracy", args.acc_variant_list, setups,
                          lambda su, v: accuracy.accuracy(su, args.accuracy), save)
  if args.dump_closed_loop:
    def closed_loop(su, v):
      path = args.dump_closed_loop.replace(".npz", f"_{v.replace('+', '_')}.npz")  # '+' fails some copies
      return dict(file=path, **accuracy.dump_closed_loop(su, path))
    n_err += _per_variant(res, "closed_loop", args.cl_variant_list, setups, closed_loop, save)
  for n in args.batch_list:
    for key, st, su in keys:
      print(f"  [{time.perf_counter() - t_start:6.0f} s] {key:24} B={n:<6} ...", end="", flush=True)
      try:
        rec = measure_point(su, st, n, args, donate)
      except Exception as e:  # noqa: BLE001  (one bad batch must not end the run)
        rec = failure_record(e, n)
        n_err += rec["status"] == "error"
        print(f"\n    {'OUT OF MEMORY' if rec['status'] == 'oom' else 'ERROR'} at B={n}: {rec['message']}",
              flush=True)
      res["results"][key][str(n)] = rec
      gc.collect()
      save()
    r = report.ratios(res["results"], [n]).get(str(n))
    if r:
      print(f"  B={n}: " + ", ".join(f"{k.replace('_over_', '/')} = {v:.3f}" for k, v in r.items()), flush=True)
  if args.ppo_device_list:
    n_err += ppo_scaling(su0, res, args, save)
  res["ratios"] = report.ratios(res["results"], args.batch_list)
  res["meta"]["total_s"] = round(time.perf_counter() - t_start, 1)
  res["meta"]["loadavg_1min_end"] = loadavg()
  print()
  print(report.table(res["results"], [k for k, _, _ in keys], args.batch_list))
  if args.ppo_device_list:
    print()
    print(report.scaling_table(res["ppo_scaling"]))
  print(f"total {res['meta']['total_s']:.0f} s")
  if args.out:
    report.write_json(args.out, res)
    print(f"wrote {args.out}")
  return 1 if n_err else 0
