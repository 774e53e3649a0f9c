"""How far a scripted footstep residual carries the MPC (python -m tools.residual_laws --help)."""

import argparse
import pathlib
import sys

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax.numpy as jnp
import numpy as np

import tools
from eval import compare, compare_report
from mjx_draco import controller
from mjx_draco import env as menv
from mjx_draco.config import glue_negative_lists

DESCRIPTION = """\
Runs hand-written residual laws in place of a policy through eval.compare's held-out evaluation (the same distinct
episodes, survival, tracking as the command defines it, paired return differences against the zero residual).
Each law is one line of speed feedback on the forward footstep, dx = B + A v_cmd + K (v - v_cmd) metres, with
v = L_y / (m z_H) and v_cmd = L_y^des / (m z_H) read from the observation (dy = dyaw = 0), clipped to the action
range; a fourth number V gates the feed-forward, A v_cmd only at commands v_cmd >= V. It asks what
the action space allows before a policy is trained: whether a residual of the configured scale, leaving the MPC's
box as far as the controller permits, can keep the robot up at commands where the MPC alone falls. Writes
laws.json, laws.md and laws.png in --out (the layout of eval.compare's files). One batch holds (laws + 1) x
commands x episodes envs; on a 2-core CPU run a batch of 64 or more under `taskset -c 0` (docs/PERF.md, "A known
CPU problem")."""


def law(text: str) -> tuple:
  """argparse type: 'K,B[,A[,V]]' -> (K [s], B [m], A [s], V [m/s]); A = 0 and V = -inf (the feed-forward at
  every command) when left out."""
  try:
    vals = [float(tok) for tok in text.split(",")]
    if len(vals) not in (2, 3, 4):
      raise ValueError
  except ValueError:
    raise argparse.ArgumentTypeError(
        f"expected K,B[,A[,V]] (gains in s, bias in m, gate in m/s), e.g. 0.2,0.0; got '{text}'") from None
  if not np.all(np.isfinite(vals)):
    raise argparse.ArgumentTypeError(f"expected finite K,B[,A[,V]], got '{text}'")
  return tuple(vals) + (0.0, -np.inf)[len(vals) - 2:]


def parse_args(argv=None):
  p = tools.parser("residual_laws", DESCRIPTION,
                   "python -m tools.residual_laws --law 0,0.05 --law 0.2,0 --commands 0.3,0.6,0.9 --out out/laws")
  p.add_argument("--law", type=law, action="append", required=True, metavar="K,B[,A[,V]]",
                 help="a law dx = B + A v_cmd + K (v - v_cmd) [m], the A term only at v_cmd >= V if V is given; "
                      "repeat for several")
  p.add_argument("--commands", default="0.3,0.6,0.9", help="forward speeds [m/s] (default 0.3,0.6,0.9)")
  p.add_argument("--episodes", type=tools.positive_int, default=8, help="distinct episodes per command (default 8)")
  p.add_argument("--episode-length", type=tools.positive_int, default=None,
                 help="RL steps per episode (default: the env's, 1120 in high mode)")
  p.add_argument("--mode", choices=("high", "low"), default="high")
  p.add_argument("--ctrl", action="append", default=[], metavar="NAME=VALUE",
                 help="controller override, as train.ppo's (e.g. residual_scale=[0.1,0.05,0.05])")
  p.add_argument("--seed", type=int, default=10_000, help="held-out seed (default eval.compare's, 10000)")
  p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
  p.add_argument("--out", default="out/residual_laws", help="output folder (default out/residual_laws)")
  args = p.parse_args(glue_negative_lists(argv, ("--commands", "--law")))
  try:
    args.values = compare.parse_commands(args.commands)
    args.ctrl = controller.parse_overrides(args.ctrl)
    args.ctrl_cfg = controller.config_with(args.ctrl)
  except ValueError as e:
    p.error(str(e))
  if args.bootstrap < 100:
    p.error("--bootstrap must be >= 100")
  if len(set(args.law)) < len(args.law):
    p.error("--law: the same law is given twice")
  args.out = tools.check_out(p, "--out", args.out, folder=True)
  return args


def law_name(k: float, b: float, a: float, v: float = -np.inf) -> str:
  return f"K{k:g}_B{b:g}" + (f"_A{a:g}" if a else "") + (f"_V{v:g}" if np.isfinite(v) else "")


def law_text(k: float, b: float, a: float, v: float = -np.inf) -> str:
  gate = f" (the A term at v_cmd >= {v:g})" if np.isfinite(v) else ""
  return f"dx = {b:g} + {a:g} v_cmd + {k:g} (v - v_cmd) m{gate}"


def make_act(env):
  """act(params, obs) -> action for the laws, params = dict(k=(), b=(), a=(), v=()) of one law (the env's own
  `law_action`, the law a policy can be trained on top of with train.ppo --residual-law)."""

  def act(params, obs):
    return env.law_action(obs, jnp.stack([params["k"], params["b"], params["a"], params["v"]]))

  return act


def run(args) -> dict:
  over = dict(ctrl_cfg=args.ctrl_cfg)
  if args.episode_length:
    over["episode_length"] = args.episode_length
  env = menv.make("forward", mode=args.mode, **over)
  params = {name: jnp.asarray([lw[i] for lw in args.law], jnp.float32) for i, name in enumerate("kbav")}
  names = [law_name(*lw) for lw in args.law]
  res = compare.evaluate(env, env, params, names, args.values, args.episodes, args.seed, False, args.bootstrap,
                         act=make_act(env))
  res.update(laws=[dict(name=n, K=k, B=b, A=a, V=v if np.isfinite(v) else None)
                   for n, (k, b, a, v) in zip(names, args.law)], ctrl=args.ctrl,
             residual_scale=env.residual_scale.tolist(), footstep_box=list(env.ctrl.cfg.footstep_box()))
  args.out.mkdir(parents=True, exist_ok=True)
  compare_report.save(args.out, res, stem="laws")
  print(f"wrote {args.out}/laws.json")
  md = compare_report.markdown(res, noun=("law", "laws"))
  md += "\n" + "; ".join(f"{n}: {law_text(*lw)}" for n, lw in zip(names, args.law)) + "\n"
  (pathlib.Path(args.out) / "laws.md").write_text(md)
  compare_report.plot(res, args.out / "laws.png", label="MPC + law")
  print(md)
  print(f"wrote {args.out}/laws.json, laws.md and laws.png ({res['wall_s']:.0f} s)")
  return res


def main(argv=None):
  run(parse_args(argv))


if __name__ == "__main__":
  sys.exit(main())
