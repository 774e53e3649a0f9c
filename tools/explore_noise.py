"""What exploration noise alone costs the MPC: survival and return per noise level (python -m tools.explore_noise)."""

import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

import tools
from eval.episodes import masked_episode
from mjx_draco import env as menv
from mjx_draco import tasks
from mjx_draco.config import glue_negative_lists

DESCRIPTION = """\
Drives an RL env with zero-mean Gaussian residuals of a fixed standard deviation (in action units: x 0.05 m for
the footstep, x 0.05 rad for the heading) instead of a policy, for each of several standard deviations, and
reports survival over a whole episode, mean episode length and mean return. A fresh draw is made every RL step,
or with --noise footstep one held from a leg switch to the next (train.ppo's default exploration). It measures
how much PPO's exploration noise alone costs the MPC before any learning: the cost train/config.py cites for its
exploration settings (std 0.5, held for a footstep). With --law K,B[,A[,V]] the noise is added to a scripted
footstep law (train.ppo --residual-law), as a policy that starts at that law explores, and std 0 is the law alone.
Every std runs the same episodes (the same reset keys), so the rows differ by the noise alone."""


def parse_args(argv=None):
  p = tools.parser("explore_noise", DESCRIPTION,
                   "python -m tools.explore_noise --envs-per-std 16 --stds 0,0.3,0.6,1.0 --out out/explore_noise.json")
  p.add_argument("--envs-per-std", type=tools.positive_int, default=16, help="episodes per std (default 16)")
  p.add_argument("--stds", type=tools.float_list, default=[0.0, 0.3, 0.6, 1.0],
                 help="comma-separated standard deviations >= 0 (default 0,0.3,0.6,1.0)")
  p.add_argument("--task", choices=sorted(tasks.TASKS), default="forward", help="task (default forward)")
  p.add_argument("--mode", choices=tasks.MODES, default="high", help="control mode (default high)")
  p.add_argument("--length", type=tools.positive_int, default=None,
                 help="RL steps per episode (default: the task's episode length)")
  p.add_argument("--seed", type=int, default=3, help="seed of the episode draws and the noise (default 3)")
  p.add_argument("--noise", choices=("step", "footstep"), default="step",
                 help="a fresh draw every RL step (default) or one held for a footstep (train.ppo's default)")
  p.add_argument("--components", default="x,y,yaw", metavar="C,...",
                 help="the action components that get noise, of x (forward footstep), y (lateral), yaw (heading); "
                      "the others stay 0 (default x,y,yaw)")
  p.add_argument("--law", type=tools.law, default=None, metavar="K,B[,A[,V]]",
                 help="add the noise to this scripted law (train.ppo --residual-law; default: none, the MPC alone)")
  p.add_argument("--out", default="out/explore_noise.json", help="JSON result (default out/explore_noise.json)")
  args = p.parse_args(glue_negative_lists(argv, ("--law",)))
  comps = [c for c in args.components.split(",") if c]
  try:
    menv.component_mask(comps)
  except ValueError:
    p.error(f"--components: expected distinct names of {', '.join(menv.COMPONENTS)}, got '{args.components}'")
  args.components = comps
  args.out = tools.check_out(p, "--out", args.out)
  return args


def run(args) -> dict:
  env = menv.make(args.task, args.mode, **(dict(residual_law=tuple(args.law)) if args.law else {}))
  length = args.length or env.episode_length
  n_per = args.envs_per_std
  mask = jnp.asarray(menv.component_mask(args.components))

  def one(key, std):
    k_reset, k_steps = jax.random.split(key)
    noise = lambda obs, k: std * mask * jax.random.normal(k, (env.action_size,))  # noqa: E731
    alive, ret, steps, _ = masked_episode(env, k_reset, noise, step_keys=jax.random.split(k_steps, length),
                                          hold=args.noise == "footstep")
    return alive, ret, steps

  std_b = jnp.repeat(jnp.asarray(args.stds, jnp.float32), n_per)
  keys = jnp.tile(jax.random.split(jax.random.PRNGKey(args.seed), n_per), (len(args.stds), 1))
  t0 = time.time()
  alive, ret, steps = jax.block_until_ready(jax.jit(jax.vmap(one))(keys, std_b))
  print(f"{std_b.shape[0]} episodes of up to {length} steps in {time.time() - t0:.0f} s (compile included)")
  rows = []
  for i, std in enumerate(args.stds):
    sl = slice(i * n_per, (i + 1) * n_per)
    rows.append(dict(std=std, survival=float(np.mean(alive[sl])), mean_length=float(np.mean(steps[sl])),
                     mean_return=float(np.mean(ret[sl]))))
    print(f"std {std:4.2f}: survival {rows[-1]['survival']:.2f}  mean length {rows[-1]['mean_length']:6.0f}  "
          f"mean return {rows[-1]['mean_return']:7.2f}")
  res = dict(task=args.task, mode=args.mode, episodes_per_std=n_per, length=length, seed=args.seed,
             noise=args.noise, components=args.components, law=args.law, rows=rows)
  tools.write_json(args.out, res)
  return res


def main(argv=None):
  run(parse_args(argv))


if __name__ == "__main__":
  sys.exit(main())
