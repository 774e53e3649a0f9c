"""Held-out comparison: a trained residual policy vs the zero residual (the MPC-only controller).

  python -m eval.compare --policy runs/fwd/policy.npz --episodes 64 --out out/compare_fwd

Both run through the same env (the policy's task and mode) from the same held-out seeds, so each
pair of episodes starts from the same stance and sees the same pushes and slopes; the command is
held fixed per episode at each of --commands (default, by task: forward -0.6 ... 0.9 m/s, lateral
+-0.3/0.6 m/s, turning +-0.6/1.27 rad/s; push and slope: forward speeds). Per command it reports the
mean episode reward, the survival rate (no termination within the episode) and the speed-tracking
error: |mean heading-frame speed - command| over the surviving part of the episode after its
first second (the commanded component: vx, vy or the yaw rate). For an RL-only (no-MPC) policy the
baseline is the MPC prior with zero residual. Writes compare.json and compare.md in --out.
"""

import argparse
import json
import pathlib
import sys
import time

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np

from mjx_draco import geometry, robot

DEFAULT_COMMANDS = {
    "forward": [-0.6, -0.3, 0.0, 0.3, 0.6, 0.9],
    "no-mpc": [-0.6, -0.3, 0.0, 0.3, 0.6, 0.9],
    "push": [-0.3, 0.0, 0.3],
    "slope": [-0.3, 0.0, 0.3],
    "lateral": [-0.6, -0.3, 0.3, 0.6],
    "turning": [-1.27, -0.6, 0.6, 1.27],
}
COMPONENT = {"lateral": 1, "turning": 2}  # index of the commanded component (default vx)
SETTLE_S = 1.0


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--policy", required=True, help="policy.npz written by train.ppo")
  p.add_argument("--episodes", type=int, default=32, help="episodes per command (each run with and without policy)")
  p.add_argument("--out", required=True)
  p.add_argument("--commands", default=None, help="comma-separated commanded values of the task's component")
  p.add_argument("--episode-length", type=int, default=0, help="RL steps (0: the env's, 1120 high / 35 low)")
  p.add_argument("--seed", type=int, default=10_000, help="held-out seed (training draws from jax keys of --seed)")
  p.add_argument("--task", default=None, help="must match the policy's task if given")
  args = p.parse_args(argv)
  if args.episodes < 1:
    raise SystemExit("eval.compare: error: --episodes must be >= 1")
  if args.episode_length < 0:
    raise SystemExit("eval.compare: error: --episode-length must be >= 0")
  return args


def _set_command(env, state, cmd):
  """Hold `cmd` (3,) for the whole episode and observe it from the first step."""
  info = dict(state.info, cmd=cmd, cmd_t=jnp.float32(jnp.inf))
  s, d = info["ctrl"], state.pipeline_state
  obs = env.observation(env.measure(env.model(info["pitch"]), d, s, cmd))
  return state.replace(info=info, obs=obs)


def make_runner(env, n_steps):
  """jitted (policy params, keys (B,), cmds (B, 3), use_policy (B,)) -> per-step records (B, n_steps)."""
  from mjx_draco import policy as pol

  idx = env.idx

  def one(params, key, cmd, use):
    st = _set_command(env, env.reset(key), cmd)

    def body(carry, k):
      st, alive = carry
      a = jnp.where(use, pol.jax_apply(params, st.obs), 0.0)
      nxt = env.step(st, a)
      d = nxt.pipeline_state
      yaw = geometry.heading(d.site_xmat[idx.torso_site].reshape(3, 3))
      v = robot.com_vel(env.mx, d)
      vh = jnp.stack([jnp.cos(yaw) * v[0] + jnp.sin(yaw) * v[1], -jnp.sin(yaw) * v[0] + jnp.cos(yaw) * v[1]])
      alive_new = alive & (nxt.done == 0)
      rec = dict(r=jnp.where(alive, nxt.reward, 0.0), alive=alive_new, vh=vh, yaw=yaw, t=d.time)
      return (nxt, alive_new), rec

    (_, alive), rec = jax.lax.scan(body, (st, jnp.array(True)), jnp.arange(n_steps))
    return rec

  return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def summarize(rec, cmds, comp: int, settle: int):
  """Per-episode (reward, survived, tracking error) from the stacked records."""
  r = np.asarray(rec["r"]).sum(1)
  alive = np.asarray(rec["alive"])
  survived = alive[:, -1]
  err = np.full(len(r), np.nan)
  t = np.asarray(rec["t"])
  for e in range(len(r)):
    win = alive[e].copy()
    win[:settle] = False
    if win.sum() < 2:
      continue
    if comp == 2:
      yaw = np.unwrap(np.asarray(rec["yaw"][e])[win])
      tw = t[e][win]
      meas = (yaw[-1] - yaw[0]) / max(tw[-1] - tw[0], 1e-9)
    else:
      meas = float(np.asarray(rec["vh"][e])[win, comp].mean())
    err[e] = abs(meas - float(cmds[e, comp]))
  return r, survived, err


def compare(args):
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  try:
    p = pol.load_policy(args.policy)
  except (FileNotFoundError, ValueError) as e:
    raise SystemExit(f"eval.compare: error: {e}")
  task = p.task
  if args.task is not None and args.task != task:
    raise SystemExit(f"eval.compare: error: task mismatch: the policy was trained on '{task}', --task is '{args.task}'")
  over = dict(episode_length=args.episode_length) if args.episode_length else {}
  over.update(env_mod.dynamics_overrides(p.env_config))  # the controller and solver it was trained with
  env = env_mod.make(task, mode=p.mode, **over)
  try:
    p.check_env(env.obs_layout, task=env.task.name, mode=env.cfg.mode)
  except ValueError as e:
    raise SystemExit(f"eval.compare: error: {e}")
  base_env = env if env.task.prior == "mpc" else env_mod.make("forward" if task == "no-mpc" else task, mode=p.mode,
                                                               prior="mpc", **over)
  comp = COMPONENT.get(task, 0)
  if args.commands:
    try:
      values = [float(v) for v in args.commands.split(",")]
    except ValueError:
      raise SystemExit(f"eval.compare: error: --commands expects comma-separated numbers, got '{args.commands}'")
  else:
    values = DEFAULT_COMMANDS.get(task, [0.0])
  n = args.episodes
  cmds = np.zeros((len(values) * n, 3), np.float32)
  cmds[:, comp] = np.repeat(values, n)
  keys = jax.random.split(jax.random.PRNGKey(args.seed), len(values) * n)  # same keys for both runs
  steps = env.episode_length
  settle = int(round(SETTLE_S / env.dt_plan)) if env.high else 3
  params = p.jax_params()
  t0 = time.time()
  out = {}
  B = len(cmds)
  if base_env is env:  # one batch: the first half with the policy, the second with zero residual
    rec = make_runner(env, steps)(params, jnp.concatenate([keys, keys]), jnp.asarray(np.concatenate([cmds, cmds])),
                                      jnp.arange(2 * B) < B)
    rec = jax.device_get(rec)
    for name, sl in (("policy", slice(0, B)), ("zero_residual", slice(B, 2 * B))):
      out[name] = summarize({k: v[sl] for k, v in rec.items()}, cmds, comp, settle)
  else:
    for name, e, use in (("policy", env, True), ("zero_residual", base_env, False)):
      rec = make_runner(e, steps)(params, keys, jnp.asarray(cmds), jnp.full(B, use))
      out[name] = summarize(jax.device_get(rec), cmds, comp, settle)
  rows = []
  for i, v in enumerate(values):
    sl = slice(i * n, (i + 1) * n)
    row = dict(command=v)
    for name, (r, surv, err) in out.items():
      row[name] = dict(mean_episode_reward=float(r[sl].mean()), std_episode_reward=float(r[sl].std()),
                       survival=float(surv[sl].mean()),
                       tracking_error=float(np.nanmean(err[sl])) if np.isfinite(err[sl]).any() else None)
    rows.append(row)
  unit = {0: "m/s", 1: "m/s", 2: "rad/s"}[comp]
  res = dict(policy=str(args.policy), task=task, mode=p.mode, episodes_per_command=n, episode_length=steps,
             seed=args.seed, component=["vx", "vy", "yaw_rate"][comp], unit=unit, rows=rows,
             wall_s=round(time.time() - t0, 1), trained_env_steps=p.meta.get("extra", {}).get("env_steps"))
  return res


def markdown(res) -> str:
  c = res["component"]
  lines = [f"Policy `{res['policy']}` (task {res['task']}, mode {res['mode']}) vs zero residual, "
           f"{res['episodes_per_command']} held-out episodes of {res['episode_length']} steps per command "
           f"(seed {res['seed']}). Tracking error: |mean {c} - command| [{res['unit']}] after the first {SETTLE_S:.0f} s.",
           "",
           f"| command {c} | policy reward | zero-res. reward | policy survival | zero-res. survival | "
           "policy tracking err | zero-res. tracking err |",
           "|---|---|---|---|---|---|---|"]
  f = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731
  for r in res["rows"]:
    a, b = r["policy"], r["zero_residual"]
    lines.append(f"| {r['command']:+.2f} | {a['mean_episode_reward']:.2f} | {b['mean_episode_reward']:.2f} | "
                 f"{a['survival']:.2f} | {b['survival']:.2f} | {f(a['tracking_error'])} | {f(b['tracking_error'])} |")
  return "\n".join(lines) + "\n"


def main(argv=None):
  args = parse_args(argv)
  res = compare(args)
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  (out / "compare.json").write_text(json.dumps(res, indent=1))
  md = markdown(res)
  (out / "compare.md").write_text(md)
  print(md)
  print(f"wrote {out}/compare.json and {out}/compare.md")
  return 0


if __name__ == "__main__":
  sys.exit(main())
