"""Changing commands (the paper's Fig. 4(b)): the forward command steps through a profile; rise and settle times.

  python -m eval.steps --policy runs/fwd5 --profile 0,0.3,0.6,0.9,0.3,-0.3,-0.9,0 --hold 3 --episodes 4 --out out/steps

Every policy (one file or every seed of a run) and the zero residual (the MPC alone) run the same held-out episodes
(--split's keys: each its own initial stance and perturbed start) in which the command starts at the profile's first
value and moves to the next one every --hold seconds, through the env's own command change (the next observation
shows it, as in training). The measured speed is the end-of-step speed L_y / (m z_H) at each leg switch. After each
step of the command from c0 to c1 at time T, over the switches until the next step:
  * rise: the first switch at which the speed has covered 90 % of c1 - c0, minus T;
  * settle: the first switch from which every later one of the segment is within --band of c1, minus T;
  * overshoot: how far past c1 (in the direction of the step) the speed goes.
A rise or settle that does not happen within the segment, or a fall, counts as not reached (NaN; the table gives the
share reached). Writes steps.json, steps.md and steps.png (the mean speed against time with the command).
"""

import argparse
import json
import pathlib
import sys

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import numpy as np

from eval import compare, heldout
from mjx_draco.config import glue_negative_lists, make_out

BAND = 0.05  # m/s: the tracking tolerance of the forward task's targets


def _err(msg):
  raise SystemExit(f"eval.steps: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--policy", required=True, action="append", help="policy.npz, or a run folder of --seeds")
  p.add_argument("--profile", default="0,0.3,0.6,0.9,0.3,-0.3,-0.9,0",
                 help="the forward commands [m/s] in turn (default %(default)s)")
  p.add_argument("--hold", type=float, default=3.0, help="seconds each command is held (default 3)")
  p.add_argument("--band", type=float, default=BAND, help=f"settling band [m/s] (default {BAND})")
  p.add_argument("--episodes", type=int, default=4, help="distinct episodes (default 4)")
  p.add_argument("--split", choices=tuple(heldout.SPLITS), default="select", help="held-out episodes (default select)")
  p.add_argument("--out", required=True)
  args = p.parse_args(glue_negative_lists(argv))
  try:
    args.values = compare.parse_commands(args.profile)
  except ValueError as e:
    _err(str(e).replace("--commands", "--profile"))
  if len(args.values) < 2:
    _err("--profile needs at least two commands")
  if not args.hold > 0 or not args.band > 0 or args.episodes < 1:
    _err("--hold and --band must be > 0, --episodes >= 1")
  return args


def step_response(t, v, alive, profile, hold: float, band: float = BAND) -> list[dict]:
  """One episode: per step of the command (profile[j-1] -> profile[j] at j * hold), its rise, settle [s] and
  overshoot [m/s] from the switch samples (times t, speeds v, alive at each; NaN: not reached in the segment)."""
  out = []
  for j in range(1, len(profile)):
    c0, c1, t0, t1 = profile[j - 1], profile[j], j * hold, (j + 1) * hold
    seg = (t > t0) & (t <= t1 if j < len(profile) - 1 else np.isfinite(t))
    ok = seg & alive
    ts, vs = t[ok], v[ok]
    fell = bool((seg & ~alive).any())
    step = c1 - c0
    rise = settle = np.nan
    overshoot = np.nan
    if len(ts) and not fell:
      if abs(step) > 1e-9:
        frac = (vs - c0) / step
        hit = np.flatnonzero(frac >= 0.9)
        rise = float(ts[hit[0]] - t0) if len(hit) else np.nan
        overshoot = float(max(0.0, np.max((vs - c1) * np.sign(step))))
      inside = np.abs(vs - c1) <= band
      if inside[-1]:
        first = len(inside) - np.argmin(inside[::-1]) if not inside.all() else 0
        settle = float(ts[first] - t0)
    out.append(dict(c0=c0, c1=c1, rise=rise, settle=settle, overshoot=overshoot, fell=fell))
  return out


def run(args) -> dict:
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

  paths = compare.policy_paths(args.policy)
  pols = compare._load(paths)
  p0 = pols[0]
  if heldout.COMPONENT.get(p0.task, 0) != 0:
    _err(f"eval.steps steps the forward command; {paths[0]} is a policy of task {p0.task}")
  hold, prof = float(args.hold), np.asarray(args.values, np.float32)
  env, _ = heldout.make_envs(p0, p0.task, "trained", 0, _err)
  rl_dt = env.dt_plan if env.high else env.ctrl.cfg.t_s  # an RL step lasts at least t_s at low frequency
  env, base_env = heldout.make_envs(p0, p0.task, "trained", int(np.ceil(len(prof) * hold / rl_dt)) + 1, _err)
  if base_env is not env:
    _err("eval.steps compares residual policies with the MPC alone; an RL-only policy has no zero residual")
  params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[p.jax_params() for p in pols])
  names = compare.policy_names(pols, paths)
  levels, L = jnp.asarray(prof), len(prof)

  def from_start(st, key, knob):  # the profile's first command from t = 0: no onset delay
    return st.replace(info=dict(st.info, spec=dict(st.info["spec"], onset=jnp.zeros(2, jnp.float32))))

  def schedule(prev, nxt, knob):  # the env's own command change brings the next level at its time
    k = jnp.floor(nxt.pipeline_state.time / hold).astype(jnp.int32)  # changes passed
    c = jnp.zeros(3).at[0].set(levels[jnp.minimum(k + 1, L - 1)])
    cmd_t = jnp.where(k + 1 < L, (k + 1).astype(jnp.float32) * hold, jnp.inf)
    return nxt.replace(info=dict(nxt.info, spec=dict(nxt.info["spec"], lo=c, hi=c), cmd_t=cmd_t)), {}

  runner = heldout.make_runner(env, env.episode_length, False, prepare=from_start, after=schedule)
  keys = jax.random.split(jax.random.PRNGKey(heldout.SPLITS[args.split] + 1), args.episodes)
  js = [-1] + list(range(len(names)))
  B = len(js) * args.episodes
  which = np.repeat(np.asarray(js, np.int32), args.episodes)
  cmds = np.zeros((B, 3), np.float32)
  cmds[:, 0] = prof[0]
  rec, _ = jax.device_get(runner(params, jnp.tile(keys, (len(js), 1)), jnp.asarray(cmds), jnp.asarray(which),
                                 jnp.zeros((B, 1), jnp.float32)))
  mzh = float(env.ap.mzh)
  runs = {}
  for q, j in enumerate(js):
    name = heldout.ZERO if j == -1 else names[j]
    eps = []
    for e in range(q * args.episodes, (q + 1) * args.episodes):
      sw = np.asarray(rec["switch"][e])
      t, v, alive = np.asarray(rec["t"][e])[sw], np.asarray(rec["ly"][e])[sw] / mzh, np.asarray(rec["alive"][e])[sw]
      eps.append(dict(steps=step_response(t, v, alive, [float(x) for x in prof], hold, args.band),
                      ret=float(np.asarray(rec["r"][e]).sum()), survived=bool(np.asarray(rec["alive"][e])[-1]),
                      t=t.tolist(), v=v.tolist()))
    runs[name] = eps
  return dict(policies=[str(p) for p in paths], names=names, profile=[float(x) for x in prof], hold=hold,
              band=args.band, split=args.split, episodes=args.episodes, runs=runs, summary=summarize(runs, len(prof)))


def summarize(runs: dict, n_levels: int) -> dict:
  """Per run and command step: the mean rise, settle and overshoot over the episodes that reached them, and the share
  of episodes that did."""
  out = {}
  for name, eps in runs.items():
    rows = []
    for j in range(n_levels - 1):
      s = [e["steps"][j] for e in eps]
      row = dict(c0=s[0]["c0"], c1=s[0]["c1"])
      for k in ("rise", "settle", "overshoot"):
        x = np.array([d[k] for d in s], float)
        row[k] = float(np.nanmean(x)) if np.isfinite(x).any() else None
        row[f"{k}_reached"] = float(np.isfinite(x).mean())
      rows.append(row)
    out[name] = dict(steps=rows, survival=float(np.mean([e["survived"] for e in eps])),
                     mean_return=float(np.mean([e["ret"] for e in eps])))
  return out


def markdown(res: dict) -> str:
  f = lambda x, r: "–" if x is None else f"{x:.2f} ({r:.0%})"  # noqa: E731
  names = [heldout.ZERO] + res["names"]
  lines = [f"Forward command profile {', '.join(f'{v:+.1f}' for v in res['profile'])} m/s, {res['hold']:g} s each, "
           f"{res['episodes']} episodes ({res['split']} split). Rise: 90 % of the step; settle: within "
           f"±{res['band']:g} m/s to the next step; seconds after the step, mean over the episodes that reached it "
           "(in brackets their share).", "",
           "| step | " + " | ".join(f"{n}: rise, settle" for n in names) + " |", "|---" * (1 + len(names)) + "|"]
  for j, row in enumerate(res["summary"][heldout.ZERO]["steps"]):
    cells = [f"{row['c0']:+.1f} → {row['c1']:+.1f}"]
    for n in names:
      r = res["summary"][n]["steps"][j]
      cells.append(f"{f(r['rise'], r['rise_reached'])}, {f(r['settle'], r['settle_reached'])}")
    lines.append("| " + " | ".join(cells) + " |")
  lines += [""] + [f"{n}: survival {res['summary'][n]['survival']:.2f}, mean return "
                   f"{res['summary'][n]['mean_return']:.1f}." for n in names]
  return "\n".join(lines) + "\n"


def plot(res: dict, path: pathlib.Path) -> None:
  import matplotlib  # pylint: disable=import-outside-toplevel

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

  fig, ax = plt.subplots(figsize=(8, 3.5))
  tt = np.arange(len(res["profile"]) + 1) * res["hold"]
  ax.step(tt, res["profile"] + res["profile"][-1:], where="post", color="k", lw=1, label="command")
  for name, eps in res["runs"].items():
    label = "MPC alone" if name == heldout.ZERO else name
    for i, e in enumerate(eps):
      ax.plot(e["t"], e["v"], lw=0.8, alpha=0.6, color=None if i == 0 else ax.lines[-1].get_color(),
              label=label if i == 0 else None)
  ax.set_xlabel("time [s]")
  ax.set_ylabel("end-of-step speed [m/s]")
  ax.legend(fontsize=7, ncol=3)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def main(argv=None):
  args = parse_args(argv)
  out = make_out(args.out, _err)
  res = run(args)
  (out / "steps.json").write_text(json.dumps(res, indent=1) + "\n")
  md = markdown(res)
  (out / "steps.md").write_text(md)
  plot(res, out / "steps.png")
  print(md)
  print(f"wrote {out}/steps.json, steps.md, steps.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
