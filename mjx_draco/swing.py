"""Swing-foot trajectory (world frame, ONE env) with continuous C² replanning; rpc's profile for reproduction.

Time ``t`` is always the time since the step (lift-off) started; ``T_s`` the nominal swing duration.

Horizontal (x, y) and foot yaw (docs/REFERENCE.md §5.2): a quintic in ``u = (t - t_r)/τ`` from the
*commanded* state (p, ṗ, p̈) at the last replan time ``t_r`` to the target at rest, ``τ = T_s - t_r``.
Every replan restarts from the current commanded state, so position, velocity and acceleration are
continuous (C²). Yaw is a third channel of the same quintic; its target is unwrapped to the shortest
path from the current commanded yaw. Replans with ``τ < freeze_frac·T_s`` are ignored (target frozen);
an optional clamp limits the target change per replan; ``τ`` is floored at ``tau_min`` (no NaN as
τ→0). For ``t`` past the end the foot holds the target at zero velocity/acceleration.

Vertical z (not replanned; a function of ``t/T_s`` only): two quintic Hermite pieces joined at the
apex ``s = 1/2``: rise ``z0 → z_apex`` from rest (ż = z̈ = 0 at lift-off), fall ``z_apex → z_f`` ending
with ``ż = v_td`` (small, negative) and ``z̈ = 0``; at the apex ż = 0 and z̈ = ``a_apex`` on both
sides, ``a_apex = -apex_curvature·min(z_apex - z0, z_apex - z_f)/(T_s/2)²``. The profile is C² on
[0, ∞), monotone on each piece (checked for |z0|, |z_f| ≤ 0.1 m, v_td ∈ [-0.5, 0]) and never dips
below the lift-off height. ``z_apex = max(z0, z_f) + apex``. Late touchdown (t > T_s): the foot keeps
descending at ``v_td`` (C² continuation) down to ``z_f - late_depth``, then holds there.

Output clamps (``v_max``, ``a_max``, per component) apply to the returned references only, never to
the internal commanded state used for replanning. rpc clamps at ±15 m/s and ±10 m/s²; the default
``a_max`` here is 50 m/s², because nominal quintic steps already need up to ~15 m/s² (z) and ~40 m/s²
(a 0.5 m stride in x), so ±10 would distort nominal references; it guards only against τ→0 spikes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_draco import alip
from mjx_draco.geometry import wrap_angle

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class SwingConfig:
  """Static swing-trajectory parameters (hashable: safe as a jit static argument)."""

  T_s: float = alip.AlipParams.t_s  # nominal swing duration [s]: the ALIP step time (rpc alip_mpc_walking)
  apex: float = 0.05  # apex height above max(z0, z_f) [m] (rpc swing_height)
  freeze_frac: float = 0.2  # ignore replans when remaining time < freeze_frac * T_s
  v_td: float = -0.2  # touchdown vertical velocity [m/s] (<= 0)
  late_depth: float = 0.02  # a late foot descends at most this far below z_f [m]
  apex_curvature: float = 3.0  # z̈ at apex = -apex_curvature * min rise/fall height / (T_s/2)^2
  max_target_jump: float = math.inf  # max xy target change per replan [m]
  max_yaw_jump: float = math.inf  # max yaw target change per replan [rad]
  v_max: float = 15.0  # output velocity clamp per component [m/s], [rad/s]
  a_max: float = 50.0  # output acceleration clamp per component [m/s^2], [rad/s^2]
  tau_min: float = 1e-3  # floor on the remaining time of a quintic [s]


class SwingState(NamedTuple):
  """Per-env swing state; ``p0/v0/a0/target`` are (x, y, yaw) with yaw unwrapped."""

  T_s: Array  # () swing duration of this step [s]
  t_replan: Array  # () time of the last accepted (re)plan since step start [s]
  t_end: Array  # () end time of the current quintic (= T_s unless floored by tau_min)
  p0: Array  # (3,) commanded (x, y, yaw) at t_replan
  v0: Array  # (3,) commanded rates at t_replan
  a0: Array  # (3,) commanded accelerations at t_replan
  target: Array  # (3,) target (x, y, yaw); yaw on the short path from the commanded yaw
  z0: Array  # () lift-off height [m]
  z_f: Array  # () touchdown height [m]
  z_apex: Array  # () absolute apex height [m]


class SwingRef(NamedTuple):
  """Swing-foot references at one instant (world frame)."""

  pos: Array  # (3,)
  vel: Array  # (3,)
  acc: Array  # (3,)
  yaw: Array  # () wrapped to [-pi, pi)
  yaw_rate: Array  # ()
  yaw_acc: Array  # ()


def quintic(
    p0: Array, v0: Array, a0: Array, p1: Array, v1: Array, a1: Array, tau: Array, u: Array
) -> tuple[Array, Array, Array]:
  """Quintic Hermite with end states (p, v, a) over duration tau at phase u in [0, 1]: (p, ṗ, p̈)."""
  d, V0, A0, V1, A1 = p1 - p0, v0 * tau, a0 * tau**2, v1 * tau, a1 * tau**2
  c3 = 10.0 * d - 6.0 * V0 - 4.0 * V1 - 1.5 * A0 + 0.5 * A1
  c4 = -15.0 * d + 8.0 * V0 + 7.0 * V1 + 1.5 * A0 - A1
  c5 = 6.0 * d - 3.0 * V0 - 3.0 * V1 - 0.5 * A0 + 0.5 * A1
  p = p0 + u * (V0 + u * (0.5 * A0 + u * (c3 + u * (c4 + u * c5))))
  dp = V0 + u * (A0 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
  ddp = A0 + u * (6.0 * c3 + u * (12.0 * c4 + u * 20.0 * c5))
  return p, dp / tau, ddp / tau**2


def _clamp_step(delta: Array, max_norm: float) -> Array:
  """Scale delta so that its Euclidean norm is at most max_norm (gradient-safe at 0)."""
  if math.isinf(max_norm):
    return delta
  n = jnp.sqrt(jnp.maximum(jnp.sum(delta**2), 1e-12))
  return delta * jnp.minimum(1.0, max_norm / n)


def _commanded(state: SwingState, t: Array) -> tuple[Array, Array, Array]:
  """Unclamped commanded (x, y, yaw) state and its derivatives at t (holds at rest past t_end)."""
  tau = state.t_end - state.t_replan
  u = jnp.clip((t - state.t_replan) / tau, 0.0, 1.0)
  zero = jnp.zeros_like(state.v0)
  p, v, a = quintic(state.p0, state.v0, state.a0, state.target, zero, zero, tau, u)
  done = t >= state.t_end
  return jnp.where(done, state.target, p), jnp.where(done, 0.0, v), jnp.where(done, 0.0, a)


def _new_target(current: Array, target_xy: Array, yaw: Array, cfg: SwingConfig) -> Array:
  """Clamped (x, y, yaw) target; yaw unwrapped to the short path from current[2]."""
  dxy = _clamp_step(jnp.asarray(target_xy)[:2] - current[:2], cfg.max_target_jump)
  dyaw = jnp.clip(wrap_angle(yaw - current[2]), -cfg.max_yaw_jump, cfg.max_yaw_jump)
  return jnp.concatenate([current[:2] + dxy, (current[2] + dyaw)[None]])


def start(
    p_liftoff: Array,
    yaw_liftoff: Array,
    target: Array,
    yaw_target: Array,
    cfg: SwingConfig = SwingConfig(),
    T_s: Array | float | None = None,
    z_f: Array | None = None,
) -> SwingState:
  """New swing from the lift-off pose (at rest) to target (3,: x, y, z_f unless z_f is given)."""
  p_liftoff, target = jnp.asarray(p_liftoff), jnp.asarray(target)
  dtype = p_liftoff.dtype if jnp.issubdtype(p_liftoff.dtype, jnp.floating) else jnp.float32
  T_s = jnp.asarray(cfg.T_s if T_s is None else T_s, dtype)
  z_f = jnp.asarray(target[2] if z_f is None else z_f, dtype)
  z0 = p_liftoff[2].astype(dtype)
  p0 = jnp.concatenate([p_liftoff[:2].astype(dtype), jnp.asarray(yaw_liftoff, dtype)[None]])
  cfg_free = dataclasses.replace(cfg, max_target_jump=math.inf, max_yaw_jump=math.inf)
  zero = jnp.zeros((), dtype)
  return SwingState(
      T_s=T_s,
      t_replan=zero,
      t_end=jnp.maximum(T_s, cfg.tau_min),
      p0=p0,
      v0=jnp.zeros_like(p0),
      a0=jnp.zeros_like(p0),
      target=_new_target(p0, target[:2].astype(dtype), jnp.asarray(yaw_target, dtype), cfg_free),
      z0=z0,
      z_f=z_f,
      z_apex=jnp.maximum(z0, z_f) + cfg.apex,
  )


def is_frozen(state: SwingState, t: Array, cfg: SwingConfig = SwingConfig()) -> Array:
  """True when a replan at t would be ignored (remaining time below the freeze window)."""
  return (state.T_s - t) < cfg.freeze_frac * state.T_s


def replan(
    state: SwingState, t: Array, new_target: Array, new_yaw: Array, cfg: SwingConfig = SwingConfig(),
    z_f: Array | None = None,
) -> SwingState:
  """Restart the xy/yaw quintic from the commanded state at t toward new_target (x, y[, z ignored]).

  With `z_f` (the landing height, e.g. the ground under the planned footstep) the touchdown height
  follows the plan too, but only while the foot still rises (t < T_s / 2), so that the falling piece
  never jumps; the apex is set from it only by the plan at lift-off (t <= 0), so that the rising piece
  does not jump either. Replans inside the freeze window change nothing.
  """
  t = jnp.asarray(t, state.T_s.dtype)
  p, v, a = _commanded(state, t)
  zf_new, zapex_new = state.z_f, state.z_apex
  if z_f is not None:
    z_f = jnp.asarray(z_f, state.z_f.dtype)
    rising = t < 0.5 * state.T_s
    zf_new = jnp.where(rising, z_f, state.z_f)
    zapex_new = jnp.where(t <= 0.0, jnp.maximum(state.z0, z_f) + cfg.apex, state.z_apex)
  new = SwingState(
      T_s=state.T_s,
      t_replan=t,
      t_end=t + jnp.maximum(state.T_s - t, cfg.tau_min),
      p0=p,
      v0=v,
      a0=a,
      target=_new_target(state.target, jnp.asarray(new_target, p.dtype), jnp.asarray(new_yaw, p.dtype), cfg),
      z0=state.z0,
      z_f=zf_new,
      z_apex=zapex_new,
  )
  frozen = is_frozen(state, t, cfg)
  return jax.tree_util.tree_map(lambda old, nw: jnp.where(frozen, old, nw), state, new)


def z_profile(state: SwingState, t: Array, cfg: SwingConfig = SwingConfig()) -> tuple[Array, Array, Array]:
  """Vertical (z, ż, z̈) at t: rise/fall quintics joined at the apex, then late descent at v_td."""
  half = 0.5 * state.T_s
  a_apex = -cfg.apex_curvature * jnp.minimum(state.z_apex - state.z0, state.z_apex - state.z_f) / half**2
  zero = jnp.zeros_like(state.z0)
  u_rise = jnp.clip(t / half, 0.0, 1.0)
  u_fall = jnp.clip(t / half - 1.0, 0.0, 1.0)
  rise = quintic(state.z0, zero, zero, state.z_apex, zero, a_apex, half, u_rise)
  fall = quintic(state.z_apex, zero, a_apex, state.z_f, zero + cfg.v_td, zero, half, u_fall)
  floor = state.z_f - cfg.late_depth
  z_late = state.z_f + cfg.v_td * (t - state.T_s)
  late = (jnp.maximum(z_late, floor), jnp.where(z_late > floor, cfg.v_td, 0.0) + zero, zero)
  pick = lambda r, f, l: jnp.where(t < half, r, jnp.where(t <= state.T_s, f, l))  # noqa: E731
  return tuple(pick(r, f, l) for r, f, l in zip(rise, fall, late))


def evaluate(state: SwingState, t: Array, cfg: SwingConfig = SwingConfig()) -> SwingRef:
  """Swing-foot references at t (time since step start), with output velocity/acceleration clamps."""
  t = jnp.asarray(t, state.T_s.dtype)
  q, dq, ddq = _commanded(state, t)
  z, dz, ddz = z_profile(state, t, cfg)
  pos = jnp.concatenate([q[:2], z[None]])
  vel = jnp.clip(jnp.concatenate([dq[:2], dz[None]]), -cfg.v_max, cfg.v_max)
  acc = jnp.clip(jnp.concatenate([ddq[:2], ddz[None]]), -cfg.a_max, cfg.a_max)
  return SwingRef(
      pos=pos,
      vel=vel,
      acc=acc,
      yaw=wrap_angle(q[2]),
      yaw_rate=jnp.clip(dq[2], -cfg.v_max, cfg.v_max),
      yaw_acc=jnp.clip(ddq[2], -cfg.a_max, cfg.a_max),
  )


def rpc_swing(
    p_liftoff: Array,
    target: Array,
    t: Array,
    T_s: Array | float = 0.275,
    apex_z: Array | float = 0.05,
    v_max: float = 15.0,
    a_max: float = 10.0,
) -> tuple[Array, Array, Array]:
  """rpc's AlipSwing2 profile for reproduction: cosine blend in xy, quadratic Lagrange in z; (pos, vel, acc).

  xy uses s = clip(t/T_s, 0, 1) with p_liftoff fixed for the whole step (it jumps when target
  changes); z is the quadratic through (0, z0), (T_s/2, apex_z), (T_s, z_f) with apex_z an absolute
  height, evaluated at the raw t (rpc does not handle late touchdown: it keeps accelerating down).
  Velocities/accelerations are clamped as in rpc's UpdateDesired.
  """
  p_liftoff, target = jnp.asarray(p_liftoff), jnp.asarray(target)
  T_s = jnp.asarray(T_s, p_liftoff.dtype)
  s = jnp.clip(t / T_s, 0.0, 1.0)
  inside = (t >= 0.0) & (t <= T_s)
  d = target[:2] - p_liftoff[:2]
  w = jnp.pi / T_s
  pxy = p_liftoff[:2] + 0.5 * (1.0 - jnp.cos(jnp.pi * s)) * d
  vxy = jnp.where(inside, 0.5 * w * jnp.sin(jnp.pi * s) * d, 0.0)
  axy = jnp.where(inside, 0.5 * w**2 * jnp.cos(jnp.pi * s) * d, 0.0)
  z0, zf, h = p_liftoff[2], target[2], jnp.asarray(apex_z, p_liftoff.dtype)
  c0, c1, c2 = 2.0 / T_s**2, -4.0 / T_s**2, 2.0 / T_s**2  # Lagrange basis scales
  z = z0 * c0 * (t - 0.5 * T_s) * (t - T_s) + h * c1 * t * (t - T_s) + zf * c2 * t * (t - 0.5 * T_s)
  dz = z0 * c0 * (2.0 * t - 1.5 * T_s) + h * c1 * (2.0 * t - T_s) + zf * c2 * (2.0 * t - 0.5 * T_s)
  ddz = 2.0 * (z0 * c0 + h * c1 + zf * c2)
  pos = jnp.concatenate([pxy, z[None]])
  vel = jnp.clip(jnp.concatenate([vxy, dz[None]]), -v_max, v_max)
  acc = jnp.clip(jnp.concatenate([axy, jnp.broadcast_to(ddz, ())[None]]), -a_max, a_max)
  return pos, vel, acc
