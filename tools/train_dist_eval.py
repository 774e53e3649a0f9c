"""A policy against the zero residual on its own training distribution (python -m tools.train_dist_eval --help)."""

import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

import tools
from eval import compare, episode_stats
from eval.episodes import masked_episode
from mjx_draco import env as menv
from mjx_draco import policy as pol
from mjx_draco import tasks

DESCRIPTION = """\
Runs a policy and the zero residual on the training distribution itself: the task's own episode draws (commands
over the whole range, command changes, pushes and slopes where the task has them), the same keys for both, and
full-length episodes counted up to the first termination. Prints and writes the mean return, length and survival,
the paired return difference and the episode sum of each reward term. eval.compare holds one command per episode
instead; this is the check that a policy improves on what it was trained on. The env is rebuilt with the dynamics
the policy was trained under (its exported config). For a policy it also reports its own actions per RL step, the
mean |a| and the mean step-to-step change |a - previous a| of each component it acts on (action units, the law
left out): a policy that jitters pays the smoothness term r_pi. With --law K,B[,A[,V]] instead of a policy, the scripted
forward-footstep law of tools.residual_laws (train.ppo --residual-law) runs alone on the forward task's
distribution: how much the training reward favours it over the MPC alone, and in how many episodes."""


def parse_args(argv=None):
  p = tools.parser("train_dist_eval", DESCRIPTION,
                   "python -m tools.train_dist_eval policies/forward_hf.npz --episodes 32 --out out/train_dist.json\n"
                   "  python -m tools.train_dist_eval --law 0,0,0.05,0.45 --out out/train_dist_law.json")
  p.add_argument("policy", nargs="?", help="the exported policy (.npz of train.ppo)")
  p.add_argument("--law", type=tools.law, default=None, metavar="K,B[,A[,V]]",
                 help="instead of a policy: a scripted law dx = B + A v_cmd + K (v - v_cmd) m (the A term at "
                      "v_cmd >= V), alone on the forward task")
  p.add_argument("--episodes", type=tools.positive_int, default=32, help="episodes for each of the two (default 32)")
  p.add_argument("--task", default=None,
                 help="draw this task's episodes (default: the policy's own, forward for --law); a policy runs only "
                      "on a task of its own command and prior, e.g. forward for a forward-changing policy")
  p.add_argument("--seed", type=int, default=20000, help="seed of the episode draws (default 20000)")
  p.add_argument("--out", default="out/train_dist_eval.json", help="JSON result (default out/train_dist_eval.json)")
  from mjx_draco.config import glue_negative_lists  # pylint: disable=import-outside-toplevel

  args = p.parse_args(glue_negative_lists(argv, ("--law",)))
  if (args.policy is None) == (args.law is None):
    p.error("give a policy file or --law K,B[,A[,V]] (one of them)")
  if args.law is None and not pathlib.Path(args.policy).is_file():
    p.error(f"no such policy file: {args.policy}")
  if args.task is not None:
    try:
      tasks.get_task(args.task)
    except ValueError as e:
      p.error(f"--task: {e}")
  args.out = tools.check_out(p, "--out", args.out)
  args.parser = p
  return args


def run(args) -> dict:
  if args.law is not None:  # the law alone: a zero action on the env that adds it
    env = menv.make(args.task or "forward", "high", residual_law=tuple(args.law))
    act = lambda params, obs: jnp.zeros(3)  # noqa: E731
    params = None
  else:
    try:
      p = pol.load_policy(args.policy)
      task = args.task or p.task
      why = compare.cross_task_error(p.task, task)
      if why:
        raise ValueError(why)
      env = menv.make(task, p.mode, **menv.dynamics_overrides(p.env_config))  # the controller it trained on
      p.check_env(env.obs_layout, mode=p.mode)
    except (ValueError, KeyError, OSError) as e:
      args.parser.error(f"{args.policy}: {e}")
    act, params = pol.jax_apply, p.jax_params()
  n_ep, length = args.episodes, env.episode_length

  def one(key, use_policy):
    return masked_episode(env, key, lambda obs, _: jnp.where(use_policy, act(params, obs), 0.0),
                          length=length, law=use_policy, action_stats=True)  # the zero residual: the MPC alone

  keys = jax.random.split(jax.random.PRNGKey(args.seed), n_ep)
  flags = jnp.concatenate([jnp.ones(n_ep, bool), jnp.zeros(n_ep, bool)])
  t0 = time.time()
  alive, ret, steps, terms = jax.block_until_ready(jax.jit(jax.vmap(one))(jnp.concatenate([keys, keys]), flags))
  print(f"{2 * n_ep} episodes of up to {length} steps in {time.time() - t0:.0f} s (compile included)")
  res = dict(file=args.policy, law=args.law, task=env.task.name, episodes=n_ep, seed=args.seed)
  for name, sl in (("policy", slice(0, n_ep)), ("zero_residual", slice(n_ep, 2 * n_ep))):
    res[name] = dict(survival=float(np.mean(alive[sl])), mean_length=float(np.mean(steps[sl])),
                     mean_return=float(np.mean(ret[sl])),
                     terms={k: float(np.mean(v[sl])) for k, v in terms.items() if k.startswith("reward/")})
    if name == "policy" and args.law is None:  # its own actions (without the law), on the components it acts on
      n_steps = float(np.sum(steps[sl]))
      res[name]["actions"] = {
          f"mean_{what}": dict(zip(menv.COMPONENTS, (np.sum(terms[f"action/{what}"][sl], 0) / n_steps
                                                    * env.action_mask).tolist())) for what in ("abs", "change")}
    label = "law" if args.law is not None and name == "policy" else name
    print(f"{label:14s} survival {res[name]['survival']:.2f}  mean length {res[name]['mean_length']:6.0f}  "
          f"mean return {res[name]['mean_return']:7.2f}")
  diff = np.asarray(ret[:n_ep] - ret[n_ep:])
  tie = np.abs(diff) < 0.01  # the same episode to a hundredth of a reward unit (e.g. a gated-off law)
  m, lo, hi = episode_stats.bootstrap_ci(diff, 2000, np.random.default_rng(args.seed))
  pd = res["paired_return_difference"] = dict(mean=m, ci=[lo, hi], policy_better=int(np.sum((diff > 0) & ~tie)),
                                              policy_worse=int(np.sum((diff < 0) & ~tie)), tied=int(np.sum(tie)))
  print(f"paired return difference (policy - zero): mean {m:.2f} [bootstrap 95 % CI {lo:.2f}, {hi:.2f}], policy "
        f"better in {pd['policy_better']}, worse in {pd['policy_worse']}, tied (< 0.01) in {pd['tied']} of {n_ep} "
        "episodes")
  print("per-term episode sums (policy / zero):")
  for k in res["policy"]["terms"]:
    print(f"  {k:22s} {res['policy']['terms'][k]:8.2f} {res['zero_residual']['terms'][k]:8.2f}")
  if "actions" in res["policy"]:
    acts = res["policy"]["actions"]
    print("the policy's own action per RL step (action units; mean |a|, mean |a - previous a|): " + ", ".join(
        f"{c} {acts['mean_abs'][c]:.4f} / {acts['mean_change'][c]:.4f}" for c in menv.COMPONENTS))
  tools.write_json(args.out, res)
  return res


def main(argv=None):
  run(parse_args(argv))


if __name__ == "__main__":
  sys.exit(main())
