"""docs/RESULTS.md's view of an eval.bench.backends JSON (eval.results kind "backends"): per MJX implementation, its
errors against C MuJoCo from the same states and its speed; an implementation that did not run reads its status."""

from eval.bench.report import fmt_rate


def _ok(rec) -> bool:
  return isinstance(rec, dict) and rec.get("status") == "ok"


def alive(s: dict) -> str:
  """A stage's sanity count: envs standing (controller stages) or with a finite state (the RL env, PPO)."""
  return f"{s['standing']} standing" if "standing" in s else f"{s['finite']} finite"


def headline(data: dict) -> str:
  """The README's one cell: per implementation the trajectory error against C MuJoCo, the contact agreement and the
  speed, or why it did not run."""
  parts = []
  for impl, rec in data["impls"].items():
    if not _ok(rec):
      parts.append(f"{impl}: {rec.get('status', 'not measured')}")
      continue
    c, sp = rec.get("check"), rec.get("speed") or {}
    items = [f"base within {c['qpos']['base_max_m'] * 1e3:.2g} mm of C MuJoCo, contacts agree "
             f"{c['contacts']['count_agree']:.2f}"] if c else ["not checked"]
    items += [f"{stage} {fmt_rate(s['rl_steps_per_s'])} RL steps/s at {s['batch']} envs" for stage, s in sp.items()]
    text = f"{impl}: " + ", ".join(items + ([] if sp else ["speed not measured"]))
    parts.append(text)
  return "; ".join(parts)


def markdown(data: dict) -> str:
  meta = data["meta"]
  a = meta["args"]
  impls = list(data["impls"])
  lines = [f"{meta['device_kind']} ({meta['backend']}), jax {meta['jax_version']}, MuJoCo {meta['mujoco_version']}. "
           f"Check: {a['check_envs']} perturbed initial states x {a['check_ticks']} ticks of the joint PD against C "
           f"MuJoCo (float64) from the same states; errors are maxima over the envs. Speed: median of "
           f"{a['repeats']} calls of {a['ticks']} ticks.", "",
           "| | " + " | ".join(impls) + " | C MuJoCo |", "|---" * (len(impls) + 2) + "|"]

  checked = [data["impls"][i]["check"] for i in impls if _ok(data["impls"][i]) and data["impls"][i].get("check")]

  def cell(rec, fn):
    if not _ok(rec):
      return rec.get("status", "not measured")
    return fn(rec) if rec.get("check") else "not measured"

  def row(label, fn, c_fn=None):
    cells = [cell(data["impls"][impl], fn) for impl in impls]
    lines.append(f"| {label} | " + " | ".join(cells) + f" | {c_fn(checked[0]) if c_fn and checked else ''} |")

  for t in sorted({int(t) for c in checked for t in c["qpos"]["at"]}):
    row(f"base position error at tick {t} [mm]",
        lambda r, t=t: f"{r['check']['qpos']['at'][str(t)]['base_m'] * 1e3:.3g}")
  row("base position error, max [mm]", lambda r: f"{r['check']['qpos']['base_max_m'] * 1e3:.3g}")
  row("base position error, median over envs of their max [mm]",
      lambda r: f"{r['check']['qpos']['base_median_m'] * 1e3:.3g}")
  row("joint angle error, max [rad]", lambda r: f"{r['check']['qpos']['joints_max_rad']:.2g}")
  row("joint angle error, median over envs of their max [rad]",
      lambda r: f"{r['check']['qpos']['joints_median_rad']:.2g}")
  row("knee equality violation, settled max [rad]", lambda r: f"{r['check']['equality']['settled_max_rad']:.2g}",
      lambda c: f"{c['equality']['c_settled_max_rad']:.2g}")
  row("contact count equal to C's (share of states)", lambda r: f"{r['check']['contacts']['count_agree']:.3f}")
  row("contacts per state, mean", lambda r: f"{r['check']['contacts']['mean_count']:.2f}",
      lambda c: f"{c['contacts']['c_mean_count']:.2f}")
  row("deepest penetration [mm]", lambda r: f"{r['check']['contacts']['depth_max_m'] * 1e3:.3g}",
      lambda c: f"{c['contacts']['c_depth_max_m'] * 1e3:.3g}")
  for stage in dict.fromkeys(st for i in impls if _ok(data["impls"][i]) for st in data["impls"][i].get("speed", {})):
    recs = [(data["impls"][impl].get("speed") or {}).get(stage) if _ok(data["impls"][impl]) else None
            for impl in impls]
    rates = [f"{fmt_rate(s['rl_steps_per_s'])} ({s['batch']} envs, {alive(s)})" if s else "not measured" for s in recs]
    comp = [f"{s['compile_s']:.1f}" if s and s.get("compile_s") is not None else "not measured" for s in recs]
    lines.append(f"| `{stage}` stage, RL steps/s | " + " | ".join(rates) + " | |")
    lines.append(f"| `{stage}` stage, compilation [s] | " + " | ".join(comp) + " | |")
  return "\n".join(lines) + "\n"
