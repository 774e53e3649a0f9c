"""What eval.compare writes from an evaluation's results (`eval.compare.evaluate`): compare.json and episodes.npz
(`save`), the markdown tables of compare.md (`markdown`, with the seeds' table `seeds_table`) and compare.png
(`plot`); eval.results, eval.recipes and tools.residual_laws write theirs with the same pieces.
"""

import json
import pathlib

import numpy as np

from eval.episode_stats import SETTLE_S, SURVIVAL_OK
from eval.heldout import LAW, ZERO


def save(out: pathlib.Path, res: dict, stem: str = "compare") -> None:
  """Writes <stem>.json (res without its per-episode arrays) and episodes.npz (each run's per-episode return,
  survival, tracking error and initial stance, command-major as res['rows'], under '<run>/<field>', and the
  episodes' commands under 'command'), which eval.recipes pairs across evaluations."""
  per = res.pop("per_episode")
  flat = {"command": np.asarray(per.pop("command"))}
  flat.update({f"{name}/{k}": np.asarray(v) for name, d in per.items() for k, v in d.items()})
  np.savez(out / "episodes.npz", **flat)
  (out / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")


def fmt_ci(d) -> str:
  """{"mean": m, "ci": [lo, hi]} -> '+1.2 [+0.3, +2.0]' (compare.json's and recipes.json's differences)."""
  return f"{d['mean']:+.1f} [{d['ci'][0]:+.1f}, {d['ci'][1]:+.1f}]"


def fmt_frontier(d) -> str:
  """A survival frontier {"forward": v, "backward": v} -> 'forward 0.9, backward 0.9' ('–' where none survives)."""
  return (f"forward {d['forward'] if d['forward'] is not None else '–'}, backward "
          f"{d['backward'] if d['backward'] is not None else '–'}")


def markdown(res, noun: tuple = ("policy", "policies")) -> str:
  c, names = res["component"], res["names"]
  pooled = len(names) > 1 and noun[0] == "policy"  # seeds of one recipe
  law = LAW in res["overall"]  # the policies' scripted law alone ran too
  cols = ([LAW] if law else []) + names
  f = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731

  def trk(d):  # the tracking error, and its signed mean where the evaluation has it
    b = d.get("tracking_bias")
    return f(d["tracking_error"]) + ("" if b is None else f" ({b:+.3f})")

  ci = fmt_ci
  trained = ", ".join(dict.fromkeys(res.get("trained_tasks", [res["task"]])))
  on = res["task"] if trained == res["task"] else f"{res['task']} (trained on {trained})"
  lines = [f"{len(names)} {noun[len(names) > 1]} ({', '.join(names)}; task {on}, mode "
           f"{res['mode']}) vs the zero residual, {res['episodes_per_command']} distinct held-out episodes of "
           f"{res['episode_length']} steps per command (seed {res['seed']}{', with pushes' if res['pushes'] else ''}). "
           f"Return difference: policy - zero residual, mean [bootstrap 95 % CI]"
           f"{'; seeds pooled (seeds, then episodes resampled)' if pooled else ''}. Tracking error: "
           f"|measured - command| [{res['unit']}] as the command is defined, from {SETTLE_S:.0f} s after the onset, "
           f"in brackets the mean of measured - command (negative: slower than commanded)."
           + (f" The policies act on top of the scripted law {','.join(f'{x:g}' for x in res['residual_law'])} "
              f"(K,B[,A[,V]], train.ppo --residual-law); {LAW} is that law without a policy, and 'vs law' the "
              f"paired difference policy - law." if law else ""),
           "",
           f"| {c} | zero-res. return | zero-res. survival | zero-res. track err | "
           + " | ".join(f"{n} return diff | {n} survival | {n} track err" for n in cols)
           + (" | seeds: return diff" if pooled else "") + (" | seeds: vs law" if law else "") + " |",
           "|---" * (4 + 3 * len(cols) + pooled + law) + "|"]
  for r in res["rows"]:
    z = r[ZERO]
    cells = [f"{r['command']:+.2f}", f"{z['mean_return']:.1f}", f"{z['survival']:.2f}", trk(z)]
    for n in cols:
      a = r[n]
      cells += [ci(a["diff_vs_zero"]), f"{a['survival']:.2f}", trk(a)]
    if pooled:
      cells.append(ci(r["seeds"]["diff_vs_zero"]))
    if law:
      cells.append(ci(r["seeds"]["diff_vs_law"]))
    lines.append("| " + " | ".join(cells) + " |")
  o = res["overall"]
  fr = fmt_frontier
  lines += ["", f"All commands: zero residual mean return {o[ZERO]['mean_return']:.1f}, survival "
            f"{o[ZERO]['survival']:.2f}, survival frontier ({SURVIVAL_OK:.0%}) {fr(o[ZERO]['frontier'])}."]
  for n in cols:
    vs_law = f", vs law {ci(o[n]['diff_vs_law'])}" if "diff_vs_law" in o[n] else ""
    lines.append(f"{n}: mean return {o[n]['mean_return']:.1f}, difference {ci(o[n]['diff_vs_zero'])}{vs_law}, "
                 f"survival {o[n]['survival']:.2f}, frontier {fr(o[n]['frontier'])}.")
  if pooled or law:
    vs_law = f", vs law {ci(o['seeds']['diff_vs_law'])}" if law else ""
    lines.append(f"Seeds pooled: difference {ci(o['seeds']['diff_vs_zero'])}{vs_law}.")
  split = [f"{n} at {r['command']:+.2f}: right stance {r[n]['survival_right_stance']:.2f}, left "
           f"{r[n]['survival_left_stance']:.2f}" for r in res["rows"] for n in [ZERO] + cols
           if "survival_right_stance" in r[n] and "survival_left_stance" in r[n]
           and abs(r[n]["survival_right_stance"] - r[n]["survival_left_stance"]) >= 0.25]
  if split:
    lines += ["", f"Survival that depends on the initial stance (a difference of 0.25 or more): {'; '.join(split)}."]
  if pooled and all("t_ci" in r["seeds"]["diff_vs_zero"] for r in res["rows"]):
    lines += ["", seeds_table(res)]
  return "\n".join(lines) + "\n"


def seeds_table(res) -> str:
  """The seeds of one recipe against the MPC alone, per command: the pooled difference with its bootstrap CI and the
  t interval over the seed means, as a share of the MPC's return, and the worst seed's survival, |tracking bias| and
  tracking RMS (end-of-step speed against the command)."""
  names, u = res["names"], res["unit"]
  f = lambda x: "–" if x is None else f"{x:.3f}"  # noqa: E731

  def worst(r, k, fn):  # over the seeds that have the value (None: none has)
    vals = [r[n][k] for n in names if r[n].get(k) is not None]
    return fn(vals) if vals else None
  lines = [f"{len(names)} seeds against the MPC alone: the pooled difference [bootstrap 95 % CI] and [95 % t interval "
           f"over the {len(names)} seed means], that as a share of the MPC's return, and the worst seed's survival, "
           f"|tracking bias| and tracking RMS [{u}] (the end-of-step speed at each footstep against the command).", "",
           "| command | MPC return | MPC survival | MPC bias, RMS | seeds: difference | t interval | share of MPC "
           "return | survival (worst seed) | bias, abs (worst seed) | RMS (worst seed) |", "|---" * 10 + "|"]
  for r in res["rows"]:
    z, d = r[ZERO], r["seeds"]["diff_vs_zero"]
    b = worst(r, "tracking_bias", lambda v: max(abs(x) for x in v))
    zb = "–" if z.get("tracking_bias") is None else f"{z['tracking_bias']:+.3f}"
    lines.append(f"| {r['command']:+.2f} | {z['mean_return']:.1f} | {z['survival']:.2f} | {zb}, "
                 f"{f(z.get('tracking_rms'))} | {fmt_ci(d)} | [{d['t_ci'][0]:+.1f}, {d['t_ci'][1]:+.1f}] | "
                 f"{100 * d['mean'] / z['mean_return']:+.1f} % | {worst(r, 'survival', min):.2f} | {f(b)} | "
                 f"{f(worst(r, 'tracking_rms', max))} |")
  o = res["overall"]["seeds"]["diff_vs_zero"]
  if "t_ci" in o:
    lines += ["", f"All commands, seeds pooled: {fmt_ci(o)} (episodes resampled within each command), t interval over "
              f"the seed means [{o['t_ci'][0]:+.1f}, {o['t_ci'][1]:+.1f}]."]
  return "\n".join(lines)


def plot(res, path, label: str = "MPC+RL"):
  # matplotlib only here (a slow import, and its backend must be chosen before pyplot is imported)
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = np.array([r["command"] for r in res["rows"]])
  fig, ax = plt.subplots(1, 3, figsize=(15, 4))
  styles = [(ZERO, dict(color="k", lw=2, label="zero residual (MPC)"))]
  if LAW in res["overall"]:
    styles.append((LAW, dict(color="grey", lw=2, label="MPC + scripted law (no policy)")))
  styles += [(n, dict(color=f"C{i}", label=f"{label} {n}")) for i, n in enumerate(res["names"])]
  for k, (name, style) in enumerate(styles):
    ret = np.array([r[name]["mean_return"] for r in res["rows"]])
    lo = np.array([r[name]["return_ci"][0] for r in res["rows"]])
    hi = np.array([r[name]["return_ci"][1] for r in res["rows"]])
    ax[0].plot(x, [r[name]["survival"] for r in res["rows"]], "o-", ms=3, **style)
    ax[1].errorbar(x + 0.006 * k, ret, yerr=[ret - lo, hi - ret], fmt="o-", ms=3, capsize=2, **style)
    ax[2].plot(x, [np.nan if r[name]["tracking_error"] is None else r[name]["tracking_error"] for r in res["rows"]],
               "o-", ms=3, **style)
  ax[0].axhline(SURVIVAL_OK, color="grey", ls=":", lw=1)
  for a, lab in zip(ax, ("survival", "mean episode return (95 % CI)", f"tracking error [{res['unit']}]")):
    a.set_xlabel(f"command {res['component']} [{res['unit']}]")
    a.set_ylabel(lab)
    a.grid(alpha=0.3)
  ax[0].legend(fontsize=8)
  fig.suptitle(f"{res['task']} ({res['mode']}): {res['episodes_per_command']} distinct held-out episodes per command",
               fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=100)
  plt.close(fig)
