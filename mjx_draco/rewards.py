"""The reward of the RL env as a pure function of its weights: `weights` turns a tasks.RewardConfig into a dict of
float32 scalars (data, carried in the env state's info["spec"]["rew"], so that envs of different tasks or reward
settings run in one compiled step), `terms` evaluates every term of docs/REFERENCE.md §6.4 from them, and
`penalized` is what the residual penalties see.
"""

import dataclasses

import jax.numpy as jnp

from mjx_draco import alip, geometry, tasks


def weights(rc: tasks.RewardConfig) -> dict:
  """Every field of `rc` as a float32 scalar."""
  return {f.name: jnp.float32(getattr(rc, f.name)) for f in dataclasses.fields(rc)}


def _ker(w, e, s):
  return w * jnp.exp(-jnp.square(e / s))


def _norm_pow(v, p):
  """||v||^p (p data: 2 is the plain sum of squares), with a gradient at v = 0 for p = 1."""
  sq = jnp.sum(jnp.square(v))
  return jnp.where(p == 2.0, sq, jnp.power(sq + 1e-12, 0.5 * p))


def penalized(w: dict, own, residual):
  """What the residual penalties see (action units): the policy's clipped, masked action `own` plus the share
  w["res_on_law"] of the rest of `residual` (the scripted law's part); the residual itself, bit for bit, at 1."""
  share = w["res_on_law"]
  return jnp.where(share == 1.0, residual, own + share * (residual - own))


def terms(w: dict, ap, dt_plan: float, residual_scale, meas: dict, cmd, sigma_old, yaw_mpc_old, switched, a_prev,
          lx_prev, res, used) -> dict:
  """Every reward term keyed by name (tasks.TERMS; unmasked by termination): r_end's at a switch, r_sw's between
  switches, the residual penalties at every step. `meas` is DracoEnv.measure's, `res` the penalized residual in
  action units, `used` 1 where the residual acted in this step."""
  mzh, main = ap.mzh, alip.lx_main(ap)
  lx_off = alip.lx_offset_from_speed(ap, cmd[1])
  ly_des = alip.ly_from_speed(ap, cmd[0])
  z_c, lx, ly = meas["alpha"][2], meas["alpha"][3], meas["alpha"][4]
  end = dict(
      alive=w["alive"],
      lx=_ker(w["w_lx"], (lx - (lx_off - sigma_old * main)) / mzh, w["s_lx"]),
      ly=_ker(w["w_ly"], (ly - ly_des) / mzh, w["s_ly"]),
      yaw=_ker(w["w_yaw"], geometry.wrap_angle(meas["yaw_world"] - yaw_mpc_old), w["s_yaw"]),
      z_h=-w["w_zh"] * jnp.abs(z_c - ap.z_h),
      roll_pitch=-w["w_rp"] * jnp.sum(jnp.square(meas["torso"][:2])),
      lx_sym=_ker(w["w_lx_sym"], (lx + lx_prev - 2.0 * lx_off) / mzh, w["s_lx_sym"]),
  )
  e_lx = jnp.maximum(0.0, jnp.abs(lx - lx_off) - main) / mzh
  da = jnp.sqrt(jnp.sum(jnp.square(meas["act"] - a_prev)) + 1e-12) / dt_plan
  sw = dict(
      lx_sw=w["w_lx_sw"] * jnp.exp(-e_lx / w["s_lx_sw"]),
      ly_sw=_ker(w["w_ly_sw"], (ly - ly_des) / mzh, w["s_ly_sw"]),
      smooth=_ker(w["w_pi"], da, w["s_pi"]),
  )
  scaled = res * residual_scale
  stp = dict(res_xy=-w["w_res_xy"] * _norm_pow(scaled[:2], w["p_res_xy"]) * used,
             res_yaw=-w["w_res_yaw"] * _norm_pow(scaled[2:], w["p_res_yaw"]) * used)
  sw_on = jnp.where(switched, 0.0, 1.0)
  out = {k: v * (1.0 - sw_on) for k, v in end.items()}
  out.update({k: v * sw_on for k, v in sw.items()})
  out.update(stp)
  return {k: jnp.asarray(out[k], jnp.float32) for k in tasks.TERMS}
