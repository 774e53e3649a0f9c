"""What eval.rollout reports of a batched rollout: the result record (`summarize`, from the raw per-step trace and
per-tick footstep rows of `eval.rollout.build`'s program) and its plot (`plot`), with the heading-frame velocity and
the mean turning rate that eval.baseline and eval.episode_stats measure the same way.

summarize's keys are the result JSON's that eval.rollout's docstring (its --help) lists.
"""

import numpy as np


def heading_velocity(vel, yaw):
  """(..., 2) forward and lateral components of world velocities `vel` (..., >= 2) in the heading frame Rz(yaw)."""
  c, s = np.cos(yaw), np.sin(yaw)
  return np.stack([c * vel[..., 0] + s * vel[..., 1], -s * vel[..., 0] + c * vel[..., 1]], -1)


def mean_rate(t, angle) -> float:
  """Mean rate of an unwrapped angle over the times `t`: its change over the time span."""
  return float((angle[-1] - angle[0]) / max(t[-1] - t[0], 1e-9))


def summarize(out, args, dt_plan: float) -> dict:
  """Host-side metrics from the batched rollout output."""
  rec = {k: np.asarray(v) for k, v in out["rec"].items()}
  steps = np.asarray(out["steps"])  # (N, n_plan, ticks, 7): t, landed, side, x, y, yaw, double support
  n_env, n_plan = rec["alive"].shape
  alive = rec["alive"]
  fell = ~alive[:, -1]
  t = rec["t"][0] + dt_plan
  t_alive = np.where(fell, t[np.argmin(alive, axis=1)], t[-1])
  res = dict(fell=fell.tolist(), time_alive_s=t_alive.round(4).tolist())
  mvx, mvy, mwz, cvx, cvy, cwz, footsteps, ds_ticks = [], [], [], [], [], [], [], []
  for e in range(n_env):
    st = steps[e].reshape(-1, steps.shape[-1])
    lands = st[st[:, 1] > 0.5]
    # Double-support ticks of each step: the run of DS ticks that starts at its touchdown tick.
    ds_e = []
    for i in np.flatnonzero(st[:, 1] > 0.5):
      n = 0
      while i + n < len(st) and st[i + n, 6] > 0.5:
        n += 1
      if i + n < len(st):
        ds_e.append(n)
    ds_ticks.append(ds_e)
    footsteps.append([[round(float(v), 4) for v in (r[0], r[3], r[4], r[5])] + ["right" if r[2] > 0.5 else "left"]
                      for r in lands])
    t_first = lands[0, 0] if len(lands) else t[0]  # no step taken (standing): the whole run
    win = (t >= t_first) & alive[e]
    if win.sum() < 2:
      mvx.append(float("nan")), mvy.append(float("nan")), mwz.append(float("nan"))
      cvx.append(float("nan")), cvy.append(float("nan")), cwz.append(float("nan"))
      continue
    yaw = np.unwrap(rec["rpy"][e, :, 2])
    v_head = heading_velocity(rec["com_vel"][e], yaw)
    mvx.append(float(v_head[win, 0].mean()))
    mvy.append(float(v_head[win, 1].mean()))
    mwz.append(mean_rate(t[win], yaw[win]))
    cmd = rec["cmd"][e][win]
    cvx.append(float(cmd[:, 0].mean())), cvy.append(float(cmd[:, 1].mean())), cwz.append(float(cmd[:, 2].mean()))
  r4 = lambda xs: [round(x, 4) for x in xs]  # noqa: E731
  res.update(mean_vx=r4(mvx), mean_vy=r4(mvy), mean_yaw_rate=r4(mwz), cmd_vx=r4(cvx), cmd_vy=r4(cvy),
             cmd_yaw_rate=r4(cwz), footsteps=footsteps,
             qp_fallbacks=np.asarray(out["qp_fallbacks"]).tolist(),
             mpc_fallbacks=np.asarray(out["mpc_fallbacks"]).tolist(),
             max_abs_tau=np.asarray(out["max_abs_tau"]).round(2).tolist(),
             steps=np.asarray(out["n_steps"]).tolist(), ds_ticks=ds_ticks,
             qp_unconverged=np.asarray(out["qp_kinds"])[:, 0].tolist(),
             qp_torque_limited=np.asarray(out["qp_kinds"])[:, 1].tolist(),
             qp_contact_limited=np.asarray(out["qp_kinds"])[:, 2].tolist())
  k = min(args.trace_envs, n_env)
  res["traces"] = {key: (val[:k] if val.dtype == bool else np.round(val[:k], 5)).tolist()
                   for key, val in rec.items() if key not in ("t", "qpos")}
  res["traces"]["t"] = np.round(t, 5).tolist()
  return res


def plot(res: dict, path: str):
  """Commanded vs measured velocity and footsteps of the traced envs."""
  # matplotlib only for --plot (a slow import, and its backend must be chosen before pyplot is imported)
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  tr = res["traces"]
  t = np.array(tr["t"])
  vel = np.array(tr["com_vel"])
  cmd = np.array(tr["cmd"])
  rpy = np.array(tr["rpy"])
  fig, ax = plt.subplots(2, 2, figsize=(12, 8))
  for e in range(vel.shape[0]):
    yaw = np.unwrap(rpy[e, :, 2])
    vh = heading_velocity(vel[e], yaw)
    ax[0, 0].plot(t, vh[:, 0], lw=0.8, label=f"env {e}")
    ax[0, 1].plot(t, vh[:, 1], lw=0.8)
    ax[1, 0].plot(t, np.gradient(yaw, t), lw=0.8)
  panels = ((ax[0, 0], 0, "forward v [m/s]"), (ax[0, 1], 1, "lateral v [m/s]"), (ax[1, 0], 2, "yaw rate [rad/s]"))
  for a, j, name in panels:
    a.plot(t, cmd[0, :, j], "k--", lw=1.5, label="command")
    a.set_xlabel("t [s]")
    a.set_ylabel(name)
    a.grid(alpha=0.3)
  ax[0, 0].legend(fontsize=7)
  com = np.array(tr["com"])
  for e, steps in enumerate(res["footsteps"][: vel.shape[0]]):
    ax[1, 1].plot(com[e, :, 0], com[e, :, 1], lw=0.8, label=f"CoM env {e}")
    for st in steps:
      left = st[4] == "left"
      ax[1, 1].plot(st[1], st[2], "o" if left else "s", ms=4, color="tab:blue" if left else "tab:red")
  ax[1, 1].set_aspect("equal", adjustable="datalim")
  ax[1, 1].set_title("CoM path; footsteps (o left, s right)")
  ax[1, 1].grid(alpha=0.3)
  fig.suptitle(f"fell: {sum(res['fell'])}/{len(res['fell'])}   mean vx {np.nanmean(res['mean_vx']):.3f} m/s")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)
