"""The statistics of eval.compare's held-out episodes (and of the experiments built on its runner): each episode's
return, survival and speed tracking from the per-step records of `eval.heldout.make_runner`, the bootstrap and t
intervals, the survival frontier and one run's summary at one command.

Pure NumPy (SciPy for the t quantile): nothing here runs an env.
"""

import numpy as np

from eval import rollout_summary

SETTLE_S = 1.0  # tracking is measured from this long after the command onset
SURVIVAL_OK = 0.95


def episode_metrics(rec, draws, cmds, comp: int, mzh: float, signed: bool = False):
  """Per episode: return, survived, tracking error (as the command defines it; NaN without enough switches):
  |measured - command|, or with `signed` measured - command (negative: slower than commanded)."""
  r = np.asarray(rec["r"]).sum(1)
  alive = np.asarray(rec["alive"])
  survived = alive[:, -1]
  t = np.asarray(rec["t"])
  t_on = np.asarray(draws["t_on"])
  err = np.full(len(r), np.nan)
  for e in range(len(r)):
    win = alive[e] & (t[e] >= t_on[e] + SETTLE_S)
    if comp == 2:
      if win.sum() < 2:
        continue
      meas = rollout_summary.mean_rate(t[e][win], np.unwrap(np.asarray(rec["yaw"][e])[win]))
    else:
      at = win & np.asarray(rec["switch"][e])
      if comp == 1:  # L_x alternates +-main about the offset: an even number of switches
        lx = np.asarray(rec["lx"][e])[at]
        lx = lx[:len(lx) // 2 * 2]
        if len(lx) < 2:
          continue
        meas = -lx.mean() / mzh
      else:
        ly = np.asarray(rec["ly"][e])[at]
        if len(ly) < 2:
          continue
        meas = ly.mean() / mzh
    err[e] = meas - float(cmds[e, comp])
  return r, survived.astype(bool), (err if signed else np.abs(err))


def tracking_rms(rec, draws, cmds, comp: int, mzh: float):
  """Per episode: the RMS over its footsteps of (end-of-step speed - command), over the switches from SETTLE_S after
  the onset until a fall (forward: L_y / (m z_H) at each switch; lateral: -L_x / (m z_H) averaged over each pair of
  switches, since L_x alternates +-main about the offset). An oscillating gait shows here and not in the bias. NaN
  with fewer than 2 values, and for the turning task (its command is a rate over the episode)."""
  out = np.full(len(cmds), np.nan)
  if comp == 2:
    return out
  alive, t, t_on = np.asarray(rec["alive"]), np.asarray(rec["t"]), np.asarray(draws["t_on"])
  sw, val = np.asarray(rec["switch"]), np.asarray(rec["lx" if comp == 1 else "ly"])
  for e in range(len(out)):
    v = val[e][alive[e] & (t[e] >= t_on[e] + SETTLE_S) & sw[e]] / mzh
    if comp == 1:
      v = -v[:len(v) // 2 * 2].reshape(-1, 2).mean(1)
    if len(v) >= 2:
      out[e] = float(np.sqrt(np.mean((v - float(cmds[e, comp])) ** 2)))
  return out


def seed_t_ci(diffs) -> tuple:
  """(mean, lo, hi): the mean over seeds of per-seed mean differences and its 95 % Student-t interval over the seed
  means (k - 1 degrees of freedom), which, unlike a bootstrap of k seeds, can reach beyond the seeds' range.
  diffs: (seeds, episodes). NaN bounds with one seed."""
  from scipy import stats  # pylint: disable=import-outside-toplevel

  m = np.asarray(diffs, np.float64).mean(1)
  if len(m) < 2:
    return float(m.mean()), float("nan"), float("nan")
  half = stats.t.ppf(0.975, len(m) - 1) * m.std(ddof=1) / np.sqrt(len(m))
  return float(m.mean()), float(m.mean() - half), float(m.mean() + half)


def bootstrap_ci(x, n_boot: int, rng) -> tuple:
  """(mean, lo, hi): the mean of x and its 95 % percentile-bootstrap interval."""
  x = np.asarray(x, np.float64)
  if len(x) == 0:
    return (float("nan"),) * 3
  means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(1)
  return float(x.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def pooled_ci(diffs, n_boot: int, rng, strata: int = 1) -> tuple:
  """(mean, lo, hi) of the mean over seeds of per-seed mean differences, resampling seeds and then episodes
  within each drawn seed; with `strata` > 1 the episodes are that many equal consecutive blocks (the commands,
  command-major) and each is resampled within its block, so every resample keeps the grid's commands.
  diffs: (seeds, episodes)."""
  d = np.asarray(diffs, np.float64)
  k, n = d.shape
  s = rng.integers(0, k, (n_boot, k))
  if strata > 1 and n % strata == 0:
    w = n // strata
    e = (rng.integers(0, w, (n_boot, k, strata, w)) + w * np.arange(strata)[:, None]).reshape(n_boot, k, n)
  else:
    e = rng.integers(0, n, (n_boot, k, n))
  means = d[s[..., None], e].mean((1, 2))
  return float(d.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def frontier(values, survival) -> dict:
  """The largest forward (> 0) and backward (< 0) |command| up to which every grid command, 0 included,
  survives >= SURVIVAL_OK (None: already the smallest one, or 0, does not)."""
  surv = dict(zip(values, survival))
  out = {}
  for name, sign in (("forward", 1), ("backward", -1)):
    best = None
    if surv.get(0.0, 1.0) >= SURVIVAL_OK:
      for v in sorted((v for v in values if sign * v > 0), key=abs):
        if surv[v] < SURVIVAL_OK:
          break
        best = abs(v)
    out[name] = best
  return out


def summary(r, surv, err, stance, n_boot, rng, bias=None, rms=None) -> dict:
  """One run at one command; `bias`: the signed tracking errors (measured - command), whose mean tells a slow
  policy from a fast one (the error alone does not)."""
  m, lo, hi = bootstrap_ci(r, n_boot, rng)
  fin = np.isfinite(err)
  out = dict(mean_return=m, return_ci=[lo, hi], survival=float(surv.mean()),
             tracking_error=float(err[fin].mean()) if fin.any() else None, episodes=int(len(r)))
  if bias is not None:
    out["tracking_bias"] = float(bias[fin].mean()) if fin.any() else None
  if rms is not None:
    ok = np.isfinite(rms)
    out["tracking_rms"] = float(np.sqrt(np.mean(rms[ok] ** 2))) if ok.any() else None
  for name, sign in (("right", 1.0), ("left", -1.0)):
    sel = stance == sign
    if sel.any():
      out[f"survival_{name}_stance"] = float(surv[sel].mean())
  return out
