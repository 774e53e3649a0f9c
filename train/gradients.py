"""APG gradient health: train.apg --grad-stats (the plain APG gradient of a window at the initial policy, per
horizon and batch of envs) and a run's gradients.png (actor gradient norm, non-finite share, critic loss)."""

import json
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from train import shac
from train.run_folder import save_fig


def grad_summary(g: np.ndarray, batch_size: int) -> dict:
  """Statistics of the gradients g (B, P) of B disjoint batches of batch_size envs each: their norms, the norm of
  their mean (the gradient of all B x batch_size envs), their variance (trace of the covariance), and what that
  variance implies for one env (x batch_size) and for a batch of all envs (/ B)."""
  finite = np.isfinite(g).all(axis=1)
  out = dict(batches=int(g.shape[0]), batch_size=int(batch_size), params=int(g.shape[1]),
             nonfinite_share=float(1.0 - finite.mean()))
  gf = g[finite].astype(np.float64)
  if len(gf) == 0:
    return out
  norms = np.linalg.norm(gf, axis=1)
  mean = gf.mean(axis=0)
  var = float(np.mean(np.sum(np.square(gf - mean), axis=1))) * len(gf) / max(len(gf) - 1, 1)
  out.update(norm_mean=float(norms.mean()), norm_std=float(norms.std()), norm_max=float(norms.max()),
             zero_share=float(np.mean(norms == 0.0)), mean_grad_norm=float(np.linalg.norm(mean)), trace_var=var,
             per_env_trace_var=var * batch_size, rel_var=var / max(float(np.sum(np.square(mean))), 1e-30),
             full_batch_rel_var=var / len(gf) / max(float(np.sum(np.square(mean))), 1e-30))
  return out


def grad_stats(trainer, ts, key, horizons, n_batches: int, out: pathlib.Path) -> list:
  """Gradient health at the policy of `ts` for each horizon: the envs are reset and walked out of the initial
  balance with the zero residual (to spread phases of a footstep); then one program, the window of the largest
  horizon with the horizon as a traced input (`SHACLearner.batch_grads`), is traced and compiled (times printed)
  and run once per horizon, giving the gradient of each of n_batches disjoint batches of envs in that one run
  (summarised by `grad_summary`; the program's time and memory are those of the largest horizon). Writes
  grad_stats.json (merged with the other horizons of an earlier call on the same device, env and batch count)
  and grad_stats.png to `out`; returns the rows."""
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  env, n = trainer.env, trainer.n_envs
  if trainer.n_probe or not 1 <= n_batches <= n:
    raise ValueError(f"grad_stats needs no probe envs and 1 <= batches <= envs ({n}), got {n_batches}")
  group = jnp.asarray(np.arange(n) * n_batches // n, jnp.int32)  # n_batches contiguous batches, sizes differ by <= 1
  k_env, k_warm = jax.random.split(key)
  lo = int(np.ceil(env.ctrl.cfg.balance_time / env.dt_plan)) + 2
  hi = lo + int(np.ceil(env.ctrl.cfg.t_s / env.dt_plan))
  t0 = time.time()
  env_state = jax.block_until_ready(trainer.warm_up(trainer.reset_envs(k_env), k_warm, lo, hi))
  print(f"grad-stats: {n} envs walked {lo}-{hi} steps with the zero residual in {time.time() - t0:.1f} s "
        f"(compile included) on {jax.devices()[0].device_kind}", flush=True)
  h_max = max(horizons)
  fn = jax.jit(lambda ts, st, until: trainer.batch_grads(ts, st, group, n_batches, h_max, until))
  t0 = time.time()
  lowered = fn.lower(ts, env_state, jnp.int32(h_max))
  t_trace = time.time() - t0
  t0 = time.time()
  compiled = lowered.compile()
  t_compile = time.time() - t0
  mem = shac.program_memory(compiled, n)
  print(f"window of {h_max} steps, the horizon traced: trace {t_trace:.1f} s, compile {t_compile:.1f} s"
        + (f", {mem['per_env_mib']:.2f} MiB/env (temp {mem['temp_mib']:.0f} MiB)" if mem else ""), flush=True)
  rows = []
  for h in horizons:
    t0 = time.time()
    loss, g = jax.block_until_ready(compiled(ts, env_state, jnp.int32(h)))
    t_run = time.time() - t0
    row = dict(horizon=h, program_horizon=h_max, trace_s=t_trace, compile_s=t_compile, run_s=t_run,
               return_mean=float(-np.mean(np.asarray(loss)) * h), **mem, **grad_summary(np.asarray(g), n // n_batches))
    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
      row["device_peak_mib"] = stats["peak_bytes_in_use"] / 2**20  # of the process so far
    rows.append(row)
    print(f"H={h}: {t_run:.2f} s (window of {h_max}); batch |g| {row.get('norm_mean', np.nan):.3g} +- "
          f"{row.get('norm_std', np.nan):.3g} ({n_batches} batches of {n // n_batches}), |mean g| "
          f"{row.get('mean_grad_norm', np.nan):.3g}, Var/|g|^2 per env "
          f"{row.get('rel_var', np.nan) * (n // n_batches):.3g}, non-finite {row['nonfinite_share']:.3f}", flush=True)
  device = jax.devices()[0].device_kind
  path = out / "grad_stats.json"
  if path.exists():  # horizons measured before (same device, envs, batches) stay: several calls fill one table
    old = json.loads(path.read_text())
    if (old.get("device"), old.get("envs"), old.get("batches")) == (device, n, n_batches):
      rows = sorted([r for r in old["rows"] if r["horizon"] not in horizons] + rows, key=lambda r: r["horizon"])
  doc = dict(device=device, envs=n, batches=n_batches, warm_up=[lo, hi], rows=rows,
             written=time.strftime("%Y-%m-%d %H:%M:%S"),
             loss="per env: -(1/H) sum_t gamma^t r_t over the window, no critic (plain APG); gradient w.r.t. the "
                  "actor params of its mean over a batch of envs; every horizon of one call runs one program, "
                  "the window of the largest (program_horizon) with the horizon traced")
  tmp = out / "grad_stats.json.tmp"
  tmp.write_text(json.dumps(doc, indent=1))
  os.replace(tmp, path)
  plot_grad_stats(rows, out / "grad_stats.png")
  return rows


def plot_grad_stats(rows: list, path: pathlib.Path):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  rows = [r for r in rows if "norm_mean" in r]
  if not rows:
    return
  h = [r["horizon"] for r in rows]
  fig, ax = plt.subplots(1, 2, figsize=(11, 4))
  ax[0].errorbar(h, [r["norm_mean"] for r in rows], [r["norm_std"] for r in rows], fmt="o-", capsize=3,
                 label=f"batch gradient norm ({rows[0]['batches']} batches of {rows[0]['batch_size']} envs)")
  ax[0].plot(h, [r["mean_grad_norm"] for r in rows], "^-", label="norm of the mean gradient (all envs)")
  ax[1].plot(h, [r["rel_var"] * r["batch_size"] for r in rows], "o-", label="trace Var[g] / |E g|^2, one env")
  ax[1].plot(h, [r["full_batch_rel_var"] for r in rows], "s-", label="the same for the mean over all envs")
  ax[1].plot(h, [max(r["nonfinite_share"], 1e-4) for r in rows], "x-", label="share of non-finite (floor 1e-4)")
  for a in ax:
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("horizon (high-frequency steps)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=8)
  n = rows[0]["batches"] * rows[0]["batch_size"]
  ax[0].set_title(f"APG gradient at the initial policy, {n} envs", fontsize=9)
  save_fig(fig, plt, path)


def plot_gradients(history: list, path: pathlib.Path):
  """Actor gradient norm (before clipping), share of non-finite gradients and critic loss per epoch."""
  if not history:
    return
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = [r["env_steps"] for r in history]
  fig, ax = plt.subplots(1, 3, figsize=(14, 3.6))
  for a, (k, label) in zip(ax, (("grad/norm", "actor gradient norm (mean; before clipping)"),
                                ("grad/nonfinite_share", "share of non-finite gradients (skipped)"),
                                ("loss/critic", "critic loss (TD-lambda, last pass)"))):
    a.plot(x, [r.get(k, np.nan) for r in history], "o-", ms=2)
    if k == "grad/norm":
      a.plot(x, [r.get("grad/norm_max", np.nan) for r in history], ".", ms=3, label="max")
      a.legend(fontsize=8)
    a.set_title(label, fontsize=9)
    a.set_xlabel("env steps")
    a.grid(alpha=0.3)
    if k != "grad/nonfinite_share" and any(r.get(k, 0) > 0 for r in history):
      a.set_yscale("log")
  save_fig(fig, plt, path)
