"""docs/RESULTS.md's view of an eval.bench.budget JSON (eval.results kind "budget"), complete or cut short.

A call that ran out of time leaves the measurements it finished (the JSON is rewritten after each); every other one
reads "not measured", never a figure made up from the others.
"""

from eval.bench.report import fmt_rate

NOT = "not measured"


def ok(rec) -> bool:
  """A finished measurement: eval.bench.budget writes status "ok" on each (an error text otherwise)."""
  return isinstance(rec, dict) and rec.get("status") == "ok"


def _pops(data: dict) -> list[int]:
  return [int(p) for p in data["meta"]["args"]["pops"]]


def missing(data: dict) -> list[str]:
  """The planned measurements the file lacks, in the order eval.bench.budget makes them."""
  res, out = data.get("results", {}), []
  out += [k for k in ("physics", "env_high") if not ok(res.get(k))]
  out += [f"ppo {p}" for p in _pops(data) if not ok(data.get("ppo", {}).get(str(p)))]
  out += [k for k in ("checkpoint", "ppo_no_probes") if not ok(res.get(k))]
  return out


def headline(data: dict) -> str:
  """The README's one cell: physics, the default env and its share, PPO per population, what is missing."""
  res, ppo = data.get("results", {}), data.get("ppo", {})
  parts = []
  if ok(res.get("physics")):
    parts.append(f"physics {fmt_rate(res['physics']['rl_steps_per_s'])} RL steps/s")
  if ok(res.get("env_high")):
    e = res["env_high"]
    parts.append(f"default env {fmt_rate(e['rl_steps_per_s'])} ({e['of_physics']:.2f} of physics)")
  for p in _pops(data):
    r = ppo.get(str(p))
    if ok(r):
      parts.append(f"PPO {p} × {r['envs']} envs {fmt_rate(r['env_steps_per_s'])} env steps/s, first epoch "
                   f"{r['first_epoch_s']:.0f} s")
  gone = missing(data)
  if gone:
    parts.append(f"{NOT}: {', '.join(gone)}")
  return "; ".join(parts)


def markdown(data: dict) -> str:
  """The section's tables: the stages, PPO per population, checkpoints and probes, the projections."""
  meta, res, ppo, proj = data["meta"], data.get("results", {}), data.get("ppo", {}), data.get("projection", {})
  a = meta["args"]
  physics = {"jax": "MJX's JAX implementation", "warp": "MuJoCo Warp"}[a.get("physics", "jax")]
  lines = [f"{meta['device_kind']}, jax {meta['jax_version']}, {a['envs']} envs per policy, physics: {physics}, "
           f"median of {a['repeats']} timed calls after the first (which compiles).", "",
           "| measured | RL steps/s | share of physics | compilation [s] |", "|---|---:|---:|---:|"]
  for key, label in (("physics", "MJX physics alone"), ("env_high", "the default RL env (high frequency)")):
    r = res.get(key)
    if ok(r):
      share = "1" if key == "physics" else f"{r['of_physics']:.3f}"
      lines.append(f"| {label} | {fmt_rate(r['rl_steps_per_s'])} | {share} | {r['compile_s']:.1f} |")
    else:
      lines.append(f"| {label} | {NOT} | | |")
  lines += ["", "| PPO program (the main command's) | first epoch [s] | median epoch [s] | env steps/s, every policy "
            "| per policy |", "|---|---:|---:|---:|---:|"]
  for p in _pops(data):
    r = ppo.get(str(p))
    label = f"{p} polic{'y' if p == 1 else 'ies'} × {a['envs']} envs"
    if ok(r):
      lines.append(f"| {label} | {r['first_epoch_s']:.1f} | {r['median_s']:.2f} | {fmt_rate(r['env_steps_per_s'])} | "
                   f"{fmt_rate(r['env_steps_per_s_per_policy'])} |")
    else:
      lines.append(f"| {label} | {NOT} | | | |")
  ck, nop = res.get("checkpoint"), res.get("ppo_no_probes")
  lines.append("")
  lines.append(f"Checkpoint of every policy of the largest population: {ck['without_env_s']:.2f} s "
               f"({ck['with_env_s']:.2f} s with the env states)." if ok(ck) else f"Checkpoint time: {NOT}.")
  lines.append(f"Probe envs: {100 * nop['probe_share']:.1f} % of an update." if ok(nop)
               else f"Probe envs' share: {NOT}.")
  lines += ["", f"Projected wall time of P policies × {a['steps'] / 1e6:g} M env steps in one program "
            f"({a['snapshots']} checkpoints):"]
  if proj:
    lines += ["", "| policies | total [s] | env steps/s end to end |", "|---:|---:|---:|"]
    lines += [f"| {p} | {pr['total_s']:.0f} | {fmt_rate(pr['env_steps_per_s'])} |" for p, pr in proj.items()]
  else:
    lines.append(f"{NOT} (it needs every population and the checkpoint time).")
  return "\n".join(lines) + "\n"
