"""Where a policy's return goes: each reward term and each residual component, the policy against the MPC alone.

  python -m eval.terms --policy policies/forward_hf.npz --commands=-0.3,0,0.3 --episodes 4 --out out/terms

The policy, the policy acting on one residual component alone (the others held at zero), and the zero residual
(the MPC alone) run the same held-out episodes (eval.compare's episodes of --split, one command held per episode);
with --held also the policy whose action is taken at each footstep's first RL step and held through the step (a
high-frequency policy acting once per footstep: what its variation within the step costs or earns), and with
--filter ALPHA the policy deployed with the env's action filter at that share (train.ppo --action-filter: alpha new
+ (1 - alpha) previous, the action within its bound).
Per command it reports every reward term's episode sum for the zero residual and its difference for each variant
(mean over episodes), the return difference, survival, and the residual the policy applies (mean and RMS of each
component, in action units, over the steps before a fall). Writes terms.json and terms.md in --out.
"""

import argparse
import json
import pathlib
import sys

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import numpy as np

from eval import compare, heldout
from mjx_draco import tasks
from mjx_draco.config import glue_negative_lists, make_out

COMPONENTS = ("x", "y", "yaw")


def _err(msg):
  raise SystemExit(f"eval.terms: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--policy", required=True, help="a policy.npz of train.ppo")
  p.add_argument("--commands", default="-0.3,0,0.3", help="comma-separated commands (default %(default)s)")
  p.add_argument("--episodes", type=int, default=4, help="distinct episodes per command (default 4)")
  p.add_argument("--split", choices=tuple(heldout.SPLITS), default="select", help="held-out episodes (default select)")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps (0: the env's)")
  p.add_argument("--held", action="store_true", help="also the policy with its action held through each footstep")
  p.add_argument("--filter", type=float, default=None, metavar="ALPHA",
                 help="also the policy with its actions low-pass filtered, alpha in (0, 1)")
  p.add_argument("--out", required=True)
  args = p.parse_args(glue_negative_lists(argv))
  if args.episodes < 1 or args.episode_length < 0:
    _err("--episodes must be >= 1 and --episode-length >= 0")
  if args.filter is not None and not 0.0 < args.filter < 1.0:
    _err(f"--filter is a share of the new action in (0, 1), got {args.filter:g}")
  try:
    args.values = compare.parse_commands(args.commands)
  except ValueError as e:
    _err(str(e))
  return args


HELD = "held per step"


def variants(components, held: bool = False, alpha: float | None = None) -> dict:
  """name -> (action mask, held through the footstep, filter alpha): the policy as trained, each of its components
  alone, with `held` the policy with its action held from each footstep's first RL step, and with `alpha` the policy
  with its actions low-pass filtered."""
  full = np.array([c in components for c in COMPONENTS], np.float32)
  out = {"policy": (full, False, 1.0)}
  if full.sum() > 1:
    for i, c in enumerate(COMPONENTS):
      if full[i]:
        out[f"{c} only"] = (np.eye(3, dtype=np.float32)[i], False, 1.0)
  if held:
    out[HELD] = (full, True, 1.0)
  if alpha is not None:
    out[f"filtered {alpha:g}"] = (full, False, float(alpha))
  return out


def summarize(rec, cmd_of_episode, values, names) -> dict:
  """rec: per-step records (B, T) of len(names) + 1 runs (the zero residual last), each len(values) x n episodes,
  command-major. -> per command, per run: every term's mean episode sum, return, survival, residual statistics."""
  terms = [t for t in tasks.TERMS if f"reward/{t}" in rec]
  runs = list(names) + [heldout.ZERO]
  B = len(cmd_of_episode)
  per_run = B // len(runs)
  alive = np.asarray(rec["alive"])
  act = np.clip(np.asarray(rec["action"]), -1.0, 1.0)
  out = []
  for c, v in enumerate(values):
    row = dict(command=v, runs={})
    for j, name in enumerate(runs):
      sl = np.arange(j * per_run, (j + 1) * per_run)
      sl = sl[np.isclose(cmd_of_episode[sl], v)]
      live = alive[sl]
      a = act[sl][live] if live.any() else np.zeros((1, 3))
      row["runs"][name] = dict(
          terms={t: float(np.asarray(rec[f"reward/{t}"])[sl].sum(1).mean()) for t in terms},
          ret=float(np.asarray(rec["r"])[sl].sum(1).mean()), survival=float(live[:, -1].mean()),
          residual_mean=[float(x) for x in a.mean(0)], residual_rms=[float(x) for x in np.sqrt((a ** 2).mean(0))])
    z = row["runs"][heldout.ZERO]
    for name in names:
      r = row["runs"][name]
      r["diff"] = {t: r["terms"][t] - z["terms"][t] for t in terms}
      r["diff_return"] = r["ret"] - z["ret"]
    out.append(row)
  return dict(terms=terms, rows=out)


def markdown(res: dict) -> str:
  lines = [f"{res['policy']}: reward terms, each variant minus the MPC alone (episode sums, mean of "
           f"{res['episodes_per_command']} episodes per command, split {res['split']}).", ""]
  names = res["variants"]
  for row in res["rows"]:
    z = row["runs"][heldout.ZERO]
    lines += [f"**command {row['command']:+.2f}** (MPC alone: return {z['ret']:.1f}, survival {z['survival']:.2f})", "",
              "| term | MPC alone | " + " | ".join(f"{n} - MPC" for n in names) + " |",
              "|---|---:|" + "---:|" * len(names)]
    for t in res["terms"]:
      lines.append(f"| {t} | {z['terms'][t]:.2f} | " + " | ".join(f"{row['runs'][n]['diff'][t]:+.2f}" for n in names)
                   + " |")
    lines.append("| **return** | {:.1f} | ".format(z["ret"])
                 + " | ".join(f"**{row['runs'][n]['diff_return']:+.2f}**" for n in names) + " |")
    lines.append("| residual mean (x, y, yaw) | | " + " | ".join(
        ", ".join(f"{x:+.3f}" for x in row["runs"][n]["residual_mean"]) for n in names) + " |")
    lines.append("| residual RMS (x, y, yaw) | | " + " | ".join(
        ", ".join(f"{x:.3f}" for x in row["runs"][n]["residual_rms"]) for n in names) + " |")
    lines.append("")
  return "\n".join(lines)


def run(args) -> dict:
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

  from mjx_draco import policy as pol  # pylint: disable=import-outside-toplevel

  p0 = compare._load([pathlib.Path(args.policy)])[0]
  env, base_env = heldout.make_envs(p0, p0.task, "trained", args.episode_length, _err)
  if base_env is not env:
    _err("eval.terms compares a residual policy with the MPC alone; an RL-only policy has no zero residual")
  comps = env.cfg.action_components
  if args.held and env.cfg.mode != "high":
    _err("--held holds a high-frequency policy's action through the footstep; a low-frequency one acts once anyway")
  var = variants(comps, args.held, args.filter)
  names = list(var)
  net = p0.jax_params()
  params = dict(net=jax.tree_util.tree_map(lambda x: jnp.stack([x] * len(names)), net),
                mask=jnp.asarray(np.stack([var[n][0] for n in names])),
                hold=jnp.asarray([var[n][1] for n in names]),
                alpha=jnp.asarray([var[n][2] for n in names], jnp.float32))
  act = lambda p, obs: pol.jax_apply(p["net"], obs) * p["mask"]  # noqa: E731
  n, values = args.episodes, args.values
  comp = heldout.COMPONENT.get(env.task.name, 0)
  cmds = np.zeros((len(values) * n, 3), np.float32)
  cmds[:, comp] = np.repeat(values, n)
  keys = jax.random.split(jax.random.PRNGKey(heldout.SPLITS[args.split]), len(values) * n)
  runs = len(names) + 1
  which = np.repeat(np.r_[np.arange(len(names)), -1], len(cmds)).astype(np.int32)
  runner = heldout.make_runner(env, env.episode_length, False, act, terms=True,
                               hold=(lambda p: p["hold"]) if args.held else None,
                               alpha=(lambda p: p["alpha"]) if args.filter is not None else None)
  rec, _ = runner(params, jnp.tile(keys, (runs, 1)), jnp.asarray(np.tile(cmds, (runs, 1))), jnp.asarray(which))
  rec = jax.device_get(rec)
  res = summarize(rec, np.tile(cmds[:, comp], runs), values, names)
  return dict(policy=str(args.policy), split=args.split, episodes_per_command=n, variants=names, **res)


def main(argv=None):
  args = parse_args(argv)
  out = make_out(args.out, _err)
  res = run(args)
  (out / "terms.json").write_text(json.dumps(res, indent=1) + "\n")
  md = markdown(res)
  (out / "terms.md").write_text(md)
  print(md)
  print(f"wrote {out}/terms.json, terms.md")
  return 0


if __name__ == "__main__":
  sys.exit(main())
