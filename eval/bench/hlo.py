"""Where the compiled program's size goes: the operations of each piece of one RL step, as XLA receives them.

  python -m eval.bench.hlo                                   # the default env (forward, high frequency)
  python -m eval.bench.hlo --pieces physics_step,tick --compile --out out/hlo.json
  python -m eval.bench.hlo --physics warp --compile            # the env on MuJoCo Warp (warp-lang)

Each piece is lowered (traced, not compiled) vmapped over --envs envs and its StableHLO operations are counted: a
loop's body counts once however many times it runs, a Python loop once per iteration, so the count is the size of
the program XLA optimises and compiles, which is what the compilation time of train.ppo's first epoch grows with.
Pieces (`--pieces`, default all):
  reset         env.reset (the episode draws, the initial-state table, the first measurement);
  step          env.step (one RL step: the episode bookkeeping, control_step, the measurement, the reward);
  control_step  the controller's RL step: plan() when due, then plan_every x (tick, physics_step) in a scan;
  plan          the MPC footstep plan (ALIP MPC QP) and the swing replan;
  tick          FSM, swing trajectories and the WBC QP of one control tick;
  physics_step  one MJX physics tick (robot.physics_step: acceleration stages, integration, position stages; on
                MuJoCo Warp, --physics warp, its step and forward, each one call into Warp);
  measure       the observation's and reward's measurements.
--compile also compiles each piece on this machine and records the seconds (CPU figures say little of a GPU's,
but the ratios between pieces carry over roughly). The JSON (--out): meta (device, versions, date) and per piece
the operation count, the module text's size and, with --compile, the compilation seconds.
"""

import argparse
import datetime
import json
import pathlib
import re
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp

PIECES = ("reset", "step", "control_step", "plan", "tick", "physics_step", "measure")
_OP = re.compile(r"\bstablehlo\.[a-z_]+")


def _err(msg):
  raise SystemExit(f"eval.bench.hlo: error: {msg}")


def op_count(text: str) -> int:
  """StableHLO operations in a lowered module's text: one per line that applies one (region terminators and
  function calls are not StableHLO operations and do not count)."""
  return sum(1 for line in text.splitlines() if _OP.search(line) and "stablehlo.return" not in line)


def lowered_size(fn, *args) -> dict:
  """The operation count and text size of `jax.jit(fn)` lowered at `args`, and the lowered object."""
  lo = jax.jit(fn).lower(*args)
  text = lo.as_text()
  return dict(ops=op_count(text), text_kb=round(len(text) / 1000.0, 1)), lo


def pieces(env, n: int) -> dict:
  """{piece: (fn, args)}: each piece of one RL step of `env`, vmapped over n envs at states from env.reset."""
  from mjx_draco import robot  # pylint: disable=import-outside-toplevel

  keys = jax.random.split(jax.random.PRNGKey(0), n)
  state = jax.jit(jax.vmap(env.reset))(keys)
  d, s, cmd = state.pipeline_state, state.info["ctrl"], state.info["cmd"]
  c, mx = env.ctrl, env.mx
  zero = jnp.zeros((n, 3), jnp.float32)
  return {
      "reset": (jax.vmap(env.reset), (keys,)),
      "step": (jax.vmap(env.step), (state, zero)),
      "control_step": (jax.vmap(lambda d, s, cmd, a: c.control_step(mx, d, s, env._command(cmd), residual=a)),  # pylint: disable=protected-access
                       (d, s, cmd, zero)),
      "plan": (jax.vmap(lambda d, s, cmd, a: c.plan(mx, d, s, env._command(cmd), a)), (d, s, cmd, zero)),  # pylint: disable=protected-access
      "tick": (jax.vmap(lambda d, s, cmd: c.tick(mx, d, s, env._command(cmd))), (d, s, cmd)),  # pylint: disable=protected-access
      "physics_step": (jax.vmap(lambda d: robot.physics_step(mx, d)), (d,)),
      "measure": (jax.vmap(lambda d, s, cmd: env.measure(mx, d, s, cmd)), (d, s, cmd)),
  }


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--task", default="forward", help="the env's task (default forward)")
  p.add_argument("--mode", default="high", choices=("high", "low"), help="the env's mode (default high)")
  p.add_argument("--envs", type=int, default=2, help="envs each piece is vmapped over (default 2)")
  p.add_argument("--physics", default="jax", choices=("jax", "warp"),
                 help="the env's physics: MJX's JAX implementation (default) or MuJoCo Warp (needs warp-lang)")
  p.add_argument("--pieces", default=",".join(PIECES), help=f"comma-separated, of {', '.join(PIECES)}")
  p.add_argument("--compile", action="store_true", help="also compile each piece and record the seconds")
  p.add_argument("--out", default=None, help="JSON file to write")
  args = p.parse_args(argv)
  if args.envs < 1:
    _err("--envs must be >= 1")
  args.piece_list = [x for x in args.pieces.split(",") if x]
  bad = [x for x in args.piece_list if x not in PIECES]
  if bad or not args.piece_list:
    _err(f"--pieces: choose from {', '.join(PIECES)} (got {args.pieces!r})")
  return args


def main(argv=None) -> int:
  args = parse_args(argv)
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  try:
    env = env_mod.make(args.task, mode=args.mode, physics=args.physics, warp_worlds=args.envs)
  except (ValueError, NotImplementedError) as e:
    _err(str(e))
  dev = jax.devices()[0]
  res = dict(meta=dict(device_kind=dev.device_kind, backend=jax.default_backend(), jax_version=jax.__version__,
                       date=datetime.date.today().isoformat(), task=args.task, mode=args.mode, envs=args.envs,
                       physics=args.physics),
             pieces={})
  table = pieces(env, args.envs)
  print(f"{'piece':>13} {'ops':>7} {'text kB':>8}" + (f" {'compile s':>9}" if args.compile else ""), flush=True)
  for name in args.piece_list:
    fn, fargs = table[name]
    rec, lo = lowered_size(fn, *fargs)
    if args.compile:
      t = time.perf_counter()
      lo.compile()
      rec["compile_s"] = round(time.perf_counter() - t, 2)
    res["pieces"][name] = rec
    print(f"{name:>13} {rec['ops']:>7} {rec['text_kb']:>8.0f}" + (f" {rec['compile_s']:>9.1f}" if args.compile else ""),
          flush=True)
  if args.out:
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {path}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
