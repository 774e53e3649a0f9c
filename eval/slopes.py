"""Slopes (the paper's Section V): speed tracking and survival against the floor's angle, four ways.

  python -m eval.slopes --policy runs/slope --split report --out out/slopes
  python -m eval.slopes --mpc-only --episodes 1 --angles 0,10 --ways uphill --seconds 3 --out out/slopes_cpu  # CPU

The robot walks forward at --vx (0.2 m/s, docs/BASELINE.md's slope table) on a floor through the origin tilted by
each of --angles [deg], four ways: uphill (rising ahead), downhill, and both lateral tilts (rising to the left, to the
right). Each episode starts from the crouch standing flat on its floor (host-side leg IK, as eval.rollout), the
controller told the plane (k_x, k_y), then the task's perturbed start and onset; every run (the MPC alone and each
policy) runs the same held-out episodes (eval.protocols). The env's own slopes pitch the floor about the world y axis
only; here a subclass (`TiltedEnv`) gives each episode any plane. Per way and angle: survival, the tracking bias and
RMS of the end-of-step forward speed L_y / (m z_H) (eval.compare's), and per way the steepest angle survived (every
gentler angle of the grid keeps survival >= 95 %) and the steepest tracked (also |bias| <= --tol). The paper's
baseline fails at 11.5 deg, where MPC+RL tracks its speed; this MPC alone walks 15-17.5 deg (docs/BASELINE.md).
Writes slopes.json, slopes.md, slopes.png.
"""

import argparse
import sys

import numpy as np

from eval import episode_stats, heldout, protocols

WAYS = {"uphill": 0.0, "downhill": 180.0, "left": 90.0, "right": -90.0}  # the direction the floor rises towards
ANGLES = "0,2.5,5,7.5,10,11.5,12.5,15,17.5,20,22.5,25"
TOL = 0.1  # m/s
PAPER = dict(baseline_fails=11.5, rl_tracks=11.5)


def _err(msg):
  raise SystemExit(f"eval.slopes: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  protocols.add_args(p, episodes=8, seconds=10.0)
  p.add_argument("--vx", type=float, default=0.2, help="forward command [m/s] (default 0.2)")
  p.add_argument("--angles", default=ANGLES, help="slope angles [deg], >= 0 (default %(default)s)")
  p.add_argument("--ways", default=",".join(WAYS), help="which of uphill,downhill,left,right (default all)")
  p.add_argument("--tol", type=float, default=TOL, help=f"|bias| bound of a tracked angle [m/s] (default {TOL})")
  args = protocols.parse(p, argv, _err)
  args.angle_list = sorted(set(protocols.numbers(args.angles, "--angles", _err)))
  if min(args.angle_list) < 0 or max(args.angle_list) > 30:
    _err("--angles must lie in [0, 30] degrees")
  args.way_list = [w for w in args.ways.split(",") if w]
  if not args.way_list or set(args.way_list) - set(WAYS):
    _err(f"--ways takes names from {','.join(WAYS)}, got '{args.ways}'")
  if not args.tol > 0 or not np.isfinite(args.vx):
    _err("--tol must be > 0, --vx a number")
  return args


def steepest(angles, survival, bias=None, tol: float = TOL) -> float | None:
  """The largest angle up to which every angle of the grid keeps survival >= 95 % (with `bias`: and |bias| <= tol;
  a None bias fails); None when the gentlest does not."""
  ok = [s if bias is None else (s if b is not None and abs(b) <= tol else 0.0)
        for s, b in zip(survival, bias if bias is not None else survival)]
  best = episode_stats.frontier(list(angles), ok)["forward"]
  flat = dict(zip(angles, ok)).get(0.0)
  return 0.0 if best is None and flat is not None and flat >= episode_stats.SURVIVAL_OK else best


def tilted(env):
  """`env` as a TiltedEnv: its state's info["pitch"] may hold the floor's quaternion (4,) instead of a pitch."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  class TiltedEnv(env_mod.DracoEnv):
    def model(self, pitch, mx=None):
      if np.ndim(pitch) == 0:
        return super().model(pitch, mx)
      mx = self.mx if mx is None else mx
      return mx.replace(geom_quat=mx.geom_quat.at[self.floor_id].set(pitch))

  return TiltedEnv(env.cfg, env.task, env.rew, env.ctrl.cfg)


def tilt_table(env, tilts):
  """(floor quaternions (T, 4), planes (T, 2), stacked initial mjx.Data) of each (angle, direction) in `tilts`: the
  crouch standing flat on that plane (the model's own solver settings, as the env's table)."""
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  from mujoco import mjx  # pylint: disable=import-outside-toplevel

  from eval import rollout  # pylint: disable=import-outside-toplevel
  from mjx_draco import robot  # pylint: disable=import-outside-toplevel

  m = robot.load_model()
  mx = robot.put_model(m)
  q0 = robot.nominal_qpos(m)
  quats = np.stack([rollout.floor_quat(a, b) for a, b in tilts]).astype(np.float32)
  ks = np.array([rollout.floor_slope(a, b) for a, b in tilts], np.float32)
  qs = np.stack([q0 if a == 0 else robot.qpos_on_plane(m, q0, k) for (a, _), k in zip(tilts, ks)])
  dx = mjx.make_data(m, impl="jax")
  fwd = jax.jit(jax.vmap(lambda q4, q: mjx.forward(env.model(q4, mx), dx.replace(qpos=q.astype(dx.qpos.dtype)))))
  return jnp.asarray(quats), jnp.asarray(ks), fwd(jnp.asarray(quats), jnp.asarray(qs))


def _prepare(env, quats, ks, table):
  import jax  # pylint: disable=import-outside-toplevel

  def prepare(st, key, knob):
    i = knob[0].astype("int32")
    d = jax.tree_util.tree_map(lambda x: x[i], table)
    q4, k = quats[i], ks[i]
    mx = env.model(q4)
    s = env.ctrl.init(mx, d, st.info["ctrl"].stance, k)
    d = env._perturb(key, d, st.info["spec"])
    meas = env.measure(mx, d, s, st.info["cmd"])
    info = dict(st.info, ctrl=s, pitch=q4, a_prev=meas["act"])
    return st.replace(pipeline_state=d, info=info, obs=env.observation(meas))

  return prepare


def run(args) -> dict:
  runs = protocols.Runs(args, "slope", _err)
  env = runs.env = tilted(runs.env)
  n = args.episodes
  tilts = [(a, WAYS[w]) for w in args.way_list for a in args.angle_list]
  quats, ks, table = tilt_table(env, tilts)
  knobs = np.repeat(np.arange(len(tilts), dtype=np.float32)[:, None], n, 0)
  cmds = np.zeros((len(knobs), 3), np.float32)
  cmds[:, 0] = args.vx
  runner = heldout.make_runner(env, env.episode_length, False, runs.act, prepare=_prepare(env, quats, ks, table))
  res = runs.run(runner, protocols.keys_for(args, len(knobs)), cmds, knobs, what="eval.slopes")
  rng = np.random.default_rng(heldout.episode_seed(args))
  out = {}
  for name, (rec, draws) in res.items():
    _, surv, bias = episode_stats.episode_metrics(rec, draws, cmds, 0, float(env.ap.mzh), signed=True)
    rms = episode_stats.tracking_rms(rec, draws, cmds, 0, float(env.ap.mzh))
    ways = {}
    for w in args.way_list:
      rows = []
      for a in args.angle_list:
        c = tilts.index((a, WAYS[w]))
        sl = slice(c * n, (c + 1) * n)
        r = rms[sl][np.isfinite(rms[sl])]
        rows.append(dict(angle=a, survival=float(surv[sl].mean()),
                         bias=protocols.mean_ci(bias[sl], args.bootstrap, rng),
                         rms=float(np.sqrt(np.mean(r ** 2))) if len(r) else None))
      sv, bs = [r["survival"] for r in rows], [r["bias"]["mean"] for r in rows]
      ways[w] = dict(rows=rows, steepest_survived=steepest(args.angle_list, sv),
                     steepest_tracked=steepest(args.angle_list, sv, bs, args.tol))
    out[name] = ways
  seeds = {w: protocols.across_seeds([out[k][w]["steepest_survived"] for k in runs.names]) for w in args.way_list}
  return dict(protocols.meta(args, runs, "slopes"), vx=args.vx, angles=args.angle_list, ways=args.way_list,
              tol=args.tol, paper=PAPER, runs=out, seeds=seeds)


def markdown(res: dict) -> str:
  names = [protocols.ZERO] + res["names"]
  f = lambda x: "–" if x is None else f"{x:+.3f}"  # noqa: E731
  lines = [f"Slopes at {res['vx']:g} m/s forward, {res['episodes']} episodes of {res['seconds']:g} s per way and angle "
           f"({res['mode']} frequency, {res['split']} split, seed {res['seed']}). Cell: survival, bias of the "
           "end-of-step forward speed [m/s].", ""]
  for w in res["ways"]:
    lines += [f"**{w}**", "", "| angle [deg] | " + " | ".join(protocols.label(n) for n in names) + " |",
              "|---" * (1 + len(names)) + "|"]
    for i, a in enumerate(res["angles"]):
      cells = [f"{res['runs'][n][w]['rows'][i]['survival']:.2f}, {f(res['runs'][n][w]['rows'][i]['bias']['mean'])}"
               for n in names]
      lines.append(f"| {a:g} | " + " | ".join(cells) + " |")
    lines += ["", "Steepest survived / tracked (|bias| ≤ " + f"{res['tol']:g}): " + "; ".join(
        f"{protocols.label(n)} {res['runs'][n][w]['steepest_survived']} / {res['runs'][n][w]['steepest_tracked']}"
        for n in names) + ".", ""]
  return "\n".join(lines)


def plot(res: dict, plt):
  """The figure of `res` (protocols.write lays it out and saves it)."""
  ways = res["ways"]
  fig, ax = plt.subplots(2, len(ways), figsize=(4 * len(ways), 7), squeeze=False)
  for j, w in enumerate(ways):
    for k, (name, r) in enumerate(res["runs"].items()):
      rows = r[w]["rows"]
      style = dict(color="k", lw=2) if name == protocols.ZERO else dict(color=f"C{k}")
      ax[0, j].plot(res["angles"], [x["survival"] for x in rows], "o-", ms=3, label=protocols.label(name), **style)
      ax[1, j].plot(res["angles"], [np.nan if x["bias"]["mean"] is None else x["bias"]["mean"] for x in rows], "o-",
                    ms=3, **style)
    ax[0, j].set_title(w)
    ax[0, j].axhline(episode_stats.SURVIVAL_OK, color="grey", ls=":")
    ax[1, j].axhline(0.0, color="grey", ls=":")
    ax[0, j].set_ylabel("survival")
    ax[1, j].set_ylabel("speed bias [m/s]")
    ax[1, j].set_xlabel("slope [deg]")
  ax[0, 0].legend(fontsize=7)
  return fig


def main(argv=None):
  args = parse_args(argv)
  res = run(args)
  protocols.write(args.out, "slopes", res, markdown(res), plot)
  return 0


if __name__ == "__main__":
  sys.exit(main())
