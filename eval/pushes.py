"""Pushes on the torso (the paper's Fig. 5): the force that topples the robot, per push type and direction.

  python -m eval.pushes --policy runs/push --split report --out out/pushes
  python -m eval.pushes --mpc-only --episodes 1 --types short --directions 0,90 --levels 3 --out out/pushes_cpu

While walking forward at --vx (0.37 m/s, the paper's), the torso is pushed horizontally in each of --directions
(degrees from the heading at the time the push is scheduled: 0 from behind, 90 towards the left), for each push type
(short 17.5 ms, medium 0.1 s, long 1 s). A push starts at a random phase of a swing (the env's rule) once its time has
come: the first at --first s, each later one --gap s after the previous one ended. The forces of a type are a grid of
--levels values F0, F0 + dF, ... (--grid TYPE=F0:dF; the paper's short 350 N and long 35 N lie inside the defaults).
Two protocols, every run (the MPC alone and each policy) on the same held-out episodes:
  (a) incremental: one episode pushes again and again, each push one grid level stronger, until a fall or the grid's
      end; the topple force is the force of the last push that started before the fall (an episode that outlasts
      the grid is censored: its topple force is above the last level, counted as that level, so a mean is a lower
      bound; the table gives the share censored). An episode that falls before its first push has none;
  (b) fresh start: one push per episode at each level; the force survived is the largest level up to which every
      level keeps survival >= 95 %.
Writes pushes.json, pushes.md and pushes.png (polar plots: per type, (a) and (b) against direction, per run).
"""

import argparse
import sys

import numpy as np

from eval import episode_stats, heldout, protocols

TYPES = {"short": 0.0175, "medium": 0.1, "long": 1.0}  # s
GRID = {"short": (150.0, 100.0), "medium": (25.0, 25.0), "long": (10.0, 5.0)}  # N: first level, step
RECOVER = 3.0  # s after a fresh-start push ends until the episode does


def _err(msg):
  raise SystemExit(f"eval.pushes: error: {msg}")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  protocols.add_args(p, episodes=4, seconds=None)
  p.add_argument("--vx", type=float, default=0.37, help="forward command [m/s] (default 0.37)")
  p.add_argument("--types", default=",".join(TYPES), help="push types (default %(default)s)")
  p.add_argument("--directions", default="0,45,90,135,180,225,270,315", help="push directions [deg]")
  p.add_argument("--levels", type=int, default=12, help="force levels per type (default 12)")
  p.add_argument("--grid", action="append", default=[], metavar="TYPE=F0:DF",
                 help="a type's first force and step [N] (defaults: " +
                      ", ".join(f"{k}={a:g}:{b:g}" for k, (a, b) in GRID.items()) + ")")
  p.add_argument("--first", type=float, default=3.0, help="time of the first push [s] (default 3)")
  p.add_argument("--gap", type=float, default=2.0, help="incremental: s from a push's end to the next (default 2)")
  p.add_argument("--protocols", default="incremental,fresh", help="which of incremental,fresh (default both)")
  args = protocols.parse(p, argv, _err, ("--directions",))
  args.seconds = None
  args.types = [t for t in args.types.split(",") if t]
  if not args.types or set(args.types) - set(TYPES):
    _err(f"--types takes names from {','.join(TYPES)}, got '{','.join(args.types)}'")
  args.dirs = protocols.numbers(args.directions, "--directions", _err)
  args.protocols = [x for x in args.protocols.split(",") if x]
  if not args.protocols or set(args.protocols) - {"incremental", "fresh"}:
    _err("--protocols takes incremental and/or fresh")
  if args.levels < 1 or not args.first > 0 or not args.gap > 0 or not np.isfinite(args.vx):
    _err("--levels must be >= 1, --first and --gap > 0, --vx a number")
  args.grid_of = dict(GRID)
  for item in args.grid:
    name, _, rest = item.partition("=")
    if name not in TYPES:
      _err(f"--grid {item}: the type must be one of {','.join(TYPES)}")
    if rest.count(":") != 1:
      _err(f"--grid expects TYPE=F0:DF, got '{item}'")
    f0, df = protocols.numbers(rest.replace(":", ","), "--grid", _err, positive=True)
    args.grid_of[name] = (f0, df)
  return args


def forces(f0: float, df: float, levels: int) -> np.ndarray:
  return f0 + df * np.arange(levels)


def topple_force(started, alive, levels) -> tuple:
  """One incremental episode: (topple force, censored). started: per step the number of pushes started so far;
  alive: per step; levels: the force of push 1, 2, ... The topple force is the force of the last push started at
  the first step that is not alive; an episode alive to the end is censored at the last force pushed (None if it
  was never pushed); one that falls before any push has none (NaN, not censored)."""
  started, alive = np.asarray(started), np.asarray(alive, bool)
  if alive.all():
    k = int(started[-1])
    return (float(levels[k - 1]) if k else None), True
  k = int(started[np.argmin(alive)])
  return (float(levels[k - 1]) if k else float("nan")), False


def survived_force(levels, survival) -> float | None:
  """Fresh start: the largest force up to which every level of the grid keeps survival >= 95 % (None: not the
  first)."""
  return episode_stats.frontier(list(levels), list(survival))["forward"]


def _hooks(env):
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

  from mjx_draco import geometry, tasks  # pylint: disable=import-outside-toplevel

  torso = env.idx.torso_site

  def schedule(k, t0, st, key, knob):  # knob: f0, df, duration, direction [rad], gap, pushes, first
    h = geometry.heading(st.pipeline_state.site_xmat[torso].reshape(3, 3)) + knob[3]
    f = knob[0] + knob[1] * k.astype(jnp.float32)
    ph = jax.random.uniform(jax.random.fold_in(key, k), (), jnp.float32, 0.0, tasks.PUSH_PHASE_MAX)
    return dict(push_t0=jnp.float32(t0), push_ph=ph, push_dur=knob[2], push_go=jnp.float32(jnp.inf),
                push_f=f * jnp.stack([jnp.cos(h), jnp.sin(h), 0.0]))

  def prepare(st, key, knob):
    spec = dict(st.info["spec"], push=jnp.float32(0.0))  # the env draws no push of its own
    info = dict(st.info, spec=spec, push_key=key, n_push=jnp.int32(0))
    info.update(schedule(jnp.int32(0), knob[6], st, key, knob))
    return st.replace(info=info)

  def after(prev, nxt, knob):
    ended = jnp.isfinite(prev.info["push_t0"]) & jnp.isinf(nxt.info["push_t0"])  # the env cleared it: over
    n = prev.info["n_push"] + ended.astype(jnp.int32)
    more = ended & (n < knob[5].astype(jnp.int32))
    new = schedule(n, nxt.pipeline_state.time + knob[4], nxt, prev.info["push_key"], knob)
    info = dict(nxt.info, n_push=n, **{k: jnp.where(more, v, nxt.info[k]) for k, v in new.items()})
    started = n + jnp.isfinite(info["push_go"]).astype(jnp.int32)
    return nxt.replace(info=info), dict(pushes=started)

  return prepare, after


def _cases(args, protocol: str):
  """(knobs (C, 7), case labels) of one protocol, `episodes` consecutive rows per case."""
  rows, labels = [], []
  for t in args.types:
    f0, df = args.grid_of[t]
    for d in args.dirs:
      if protocol == "incremental":
        rows.append([f0, df, TYPES[t], np.radians(d), args.gap, args.levels, args.first])
        labels.append((t, d, None))
      else:
        for f in forces(f0, df, args.levels):
          rows.append([f, 0.0, TYPES[t], np.radians(d), args.gap, 1, args.first])
          labels.append((t, d, float(f)))
  return np.repeat(np.asarray(rows, np.float32), args.episodes, 0), labels


def _seconds(args, protocol: str) -> float:
  dur = max(TYPES[t] for t in args.types)
  if protocol == "fresh":
    return args.first + 0.5 + dur + RECOVER
  return args.first + args.levels * (dur + args.gap + 0.5)


def run_protocol(args, protocol: str) -> tuple:
  args.seconds = _seconds(args, protocol)
  runs = protocols.Runs(args, "push", _err)
  knobs, labels = _cases(args, protocol)
  cmds = np.zeros((len(knobs), 3), np.float32)
  cmds[:, 0] = args.vx
  prepare, after = _hooks(runs.env)
  runner = heldout.make_runner(runs.env, runs.env.episode_length, False, runs.act, prepare=prepare, after=after)
  res = runs.run(runner, protocols.keys_for(args, len(knobs)), cmds, knobs, what=f"eval.pushes {protocol}")
  return runs, labels, res


def summarize(args, protocol: str, labels, res, rng) -> dict:
  n, out = args.episodes, {}
  for name, (rec, _) in res.items():
    cells = {}
    if protocol == "incremental":
      for c, (t, d, _) in enumerate(labels):
        lv = forces(*args.grid_of[t], args.levels)
        got = [topple_force(rec["pushes"][e], rec["alive"][e], lv) for e in range(c * n, (c + 1) * n)]
        f = np.array([np.nan if g[0] is None else g[0] for g in got])
        cells.setdefault(t, {})[f"{d:g}"] = dict(topple=protocols.mean_ci(f, args.bootstrap, rng),
                                                 censored=float(np.mean([g[1] for g in got])),
                                                 unpushed_falls=int(np.sum([np.isnan(g[0]) for g in got
                                                                            if g[0] is not None])))
    else:
      surv = {}
      for c, (t, d, f) in enumerate(labels):
        surv.setdefault((t, d), []).append((f, float(np.asarray(rec["alive"][c * n:(c + 1) * n, -1]).mean())))
      for (t, d), fs in surv.items():
        lv, s = zip(*fs)
        cells.setdefault(t, {})[f"{d:g}"] = dict(survived=survived_force(lv, s), survival=list(s), forces=list(lv))
    out[name] = cells
  return out


def run(args) -> dict:
  rng = np.random.default_rng(heldout.episode_seed(args))
  out, runs = {}, None
  for protocol in args.protocols:
    runs, labels, res = run_protocol(args, protocol)
    out[protocol] = dict(seconds=args.seconds, runs=summarize(args, protocol, labels, res, rng))
  res = dict(protocols.meta(args, runs, "pushes"), vx=args.vx, types={t: TYPES[t] for t in args.types},
             directions=args.dirs, grid={t: list(forces(*args.grid_of[t], args.levels)) for t in args.types},
             first=args.first, gap=args.gap, results=out)
  return dict(res, ratios=ratios(res))


def ratios(res: dict) -> dict:
  """Per protocol, policy, type and direction: its force over the MPC alone's (None where either is missing, or
  where the MPC alone outlasts the whole grid, every episode censored or every level survived: its force is then
  only a lower bound, and the grid does not resolve that direction)."""
  out = {}
  for protocol, r in res["results"].items():
    key = "topple" if protocol == "incremental" else "survived"
    val = lambda c: c[key]["mean"] if protocol == "incremental" else c[key]  # noqa: E731
    z = r["runs"][protocols.ZERO]

    def beyond(t, d):
      if protocol == "incremental":
        return z[t][d].get("censored", 0.0) >= 1.0
      top = res.get("grid", {}).get(t)
      return bool(top) and z[t][d][key] is not None and z[t][d][key] >= top[-1]
    out[protocol] = {n: {t: {d: (None if val(c) is None or not val(z[t][d]) or beyond(t, d) else val(c) / val(z[t][d]))
                             for d, c in cells.items()} for t, cells in r["runs"][n].items()}
                     for n in res["names"]}
  return out


def markdown(res: dict) -> str:
  names = [protocols.ZERO] + res["names"]
  lines = [f"Pushes while walking at {res['vx']:g} m/s ({res['mode']} frequency, {res['episodes']} episodes per case, "
           f"{res['split']} split, seed {res['seed']}); directions in degrees from the heading (0: from behind, 90: "
           "towards the left); forces in N."]
  for protocol, r in res["results"].items():
    what = ("incremental: the topple force, mean [95 % CI] (share censored)" if protocol == "incremental"
            else "fresh start: the largest force survived (every smaller level ≥ 95 %)")
    lines += ["", f"**{what}**", "", "| type | direction | " + " | ".join(protocols.label(n) for n in names) + " |",
              "|---" * (2 + len(names)) + "|"]
    for t in res["types"]:
      for d in (f"{x:g}" for x in res["directions"]):
        cells = []
        for n in names:
          c = r["runs"][n][t][d]
          cells.append(f"{protocols.fmt(c['topple'], 0)} ({c['censored']:.0%})" if protocol == "incremental"
                       else ("–" if c["survived"] is None else f"{c['survived']:g}"))
        lines.append(f"| {t} | {d} | " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def plot(res: dict, plt):
  """The figure of `res` (protocols.write lays it out and saves it)."""
  prots, types = list(res["results"]), list(res["types"])
  fig = plt.figure(figsize=(4 * len(types), 4 * len(prots)))
  th = np.radians(res["directions"] + res["directions"][:1])
  for i, protocol in enumerate(prots):
    for j, t in enumerate(types):
      ax = fig.add_subplot(len(prots), len(types), i * len(types) + j + 1, projection="polar")
      for k, (name, cells) in enumerate(res["results"][protocol]["runs"].items()):
        c = [cells[t][f"{d:g}"] for d in res["directions"]]
        v = [(x["topple"]["mean"] if protocol == "incremental" else x["survived"]) for x in c]
        v = np.array([np.nan if x is None else x for x in v + v[:1]])
        ax.plot(th, v, "o-", ms=3, color="k" if name == protocols.ZERO else f"C{k}", label=protocols.label(name))
      ax.set_title(f"{t} ({res['types'][t]:g} s), {protocol} [N]", fontsize=9)
  fig.axes[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.3, -0.25))
  return fig


def main(argv=None):
  args = parse_args(argv)
  res = run(args)
  protocols.write(args.out, "pushes", res, markdown(res), plot)
  return 0


if __name__ == "__main__":
  sys.exit(main())
