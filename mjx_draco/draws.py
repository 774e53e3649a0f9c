"""The episode draws of the RL env (mjx_draco.env.DracoEnv inherits them from `EpisodeDraws`): the task's draw ranges
as data (`spec`), the floor's pitch (`model`, and the table of initial states on pitched floors), the command and
its change times, the initial-state perturbation, the push schedule, and everything `reset` draws for one episode.

They read the env's attributes that DracoEnv.__init__ sets: cfg, task, law, action_mask, mx, floor_id, idx, ctrl,
pitch_grid, d0_table and worlds.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_draco import rewards, robot, tasks

SLOPE_TABLE_DEG = 20.0  # initial states are tabulated for floor pitches in +-this
SLOPE_TABLE_STEP_DEG = 0.5


class EpisodeDraws:
  """The episode draws of DracoEnv (a mixin: see the module docstring for the attributes it reads)."""

  def spec(self, task: tasks.Task | None = None, reward: tasks.RewardConfig | None = None) -> dict:
    """The task's draw ranges and the reward's weights (`rewards.weights`) as arrays, of this env's task and
    reward or of the given ones. They travel in `info` (not as trace-time constants), so every task of a mode
    compiles to the same XLA program (one compile, then the persistent cache), and envs of different tasks can
    share one batch (`DracoEnv.retask`)."""
    t, f32 = task or self.task, jnp.float32
    gap = t.cmd_change or (jnp.inf, jnp.inf)
    p_right = {"random": 0.5, "right": 1.0, "left": 0.0}[self.cfg.stance]
    return dict(lo=jnp.array([t.vx[0], t.vy[0], t.yaw_rate[0]], f32),
                hi=jnp.array([t.vx[1], t.vy[1], t.yaw_rate[1]], f32),
                levels=jnp.int32(t.cmd_levels), tilt=f32(t.cmd_tilt), onset=jnp.array(t.cmd_onset, f32),
                gap=jnp.array(gap, f32), push=f32(1.0 if t.push else 0.0), push_gap=jnp.array(t.push_gap, f32),
                slope=f32(math.radians(t.slope_deg)), p_right=f32(p_right),
                init=jnp.array([t.init_base_vel, t.init_yaw_rate, t.init_upper_q], f32),
                law=jnp.asarray(self.law), mask=jnp.asarray(self.action_mask), alpha=f32(self.cfg.action_filter),
                rew=rewards.weights(reward or self.rew))

  def model(self, pitch, mx=None):
    """The MJX model (this env's, or `mx`) with the floor pitched by `pitch` (rad) about the world y axis
    (0: flat)."""
    mx = self.mx if mx is None else mx
    if mx.impl == mjx.Impl.WARP:  # flat floors only (DracoEnv refuses a sloped task): the pitch is 0
      return mx
    half = -0.5 * pitch
    q = jnp.stack([jnp.cos(half), 0.0 * half, jnp.sin(half), 0.0 * half])
    return mx.replace(geom_quat=mx.geom_quat.at[self.floor_id].set(q))

  def _initial_states(self):
    """The nominal crouch standing flat on each floor pitch of a 0.5 deg grid (host-side leg IK,
    `robot.qpos_on_plane`, then one batched `mjx.forward`): (pitches (G,), stacked mjx.Data).

    Computed with the model's own solver settings whatever this env changed (e.g. differentiable's
    single Newton iteration): the states are the same kinematics for every env, and the solver
    outputs in them (qacc, constraint forces) are the first step's warm start, recomputed by it."""
    m = robot.load_model()
    if self.mx.impl == mjx.Impl.WARP:  # the flat floor alone, the contact buffer sized for the whole batch
      mx = robot.put_model(m, "warp")
      return jnp.zeros(1, jnp.float32), robot.make_batch(m, mx, robot.nominal_qpos(m)[None], worlds=self.worlds)
    mx = robot.put_model(m)
    deg = np.arange(-SLOPE_TABLE_DEG, SLOPE_TABLE_DEG + 1e-9, SLOPE_TABLE_STEP_DEG)
    pitch = np.radians(deg).astype(np.float32)
    q0 = robot.nominal_qpos(m)
    qs = np.stack([q0 if p == 0.0 else robot.qpos_on_plane(m, q0, (np.tan(p), 0.0)) for p in pitch])
    dx = mjx.make_data(m, impl="jax")
    fwd = jax.jit(jax.vmap(lambda p, q: mjx.forward(self.model(p, mx), dx.replace(qpos=q.astype(dx.qpos.dtype)))))
    return jnp.asarray(pitch), fwd(jnp.asarray(pitch), jnp.asarray(qs))

  def _draw_cmd(self, rng, spec):
    """A command: each component uniform in [lo, hi], or one of `levels` evenly spaced values (levels >= 2);
    with spec["tilt"] = k > 0, the density (or a level's probability) is proportional to exp(k |x|), x in
    [-1, 1] the place in the range. k = 0 draws exactly what it drew before the tilt existed."""
    k_u, k_l = jax.random.split(rng)
    u = jax.random.uniform(k_u, (3,), jnp.float32)
    n = jnp.maximum(spec["levels"], 2)
    level = jax.random.randint(k_l, (3,), 0, n).astype(jnp.float32) / (n - 1).astype(jnp.float32)
    k = spec["tilt"]
    tilted = k > 0.0
    ks = jnp.where(tilted, k, 1.0)
    # uniform: |x| by the inverse CDF of exp(k r) on [0, 1], the sign even
    r = jnp.log1p(u * jnp.expm1(ks)) / ks
    sign = jnp.where(jax.random.bernoulli(jax.random.fold_in(k_u, 1), 0.5, (3,)), 1.0, -1.0)
    u = jnp.where(tilted, 0.5 * (1.0 + sign * r), u)
    # levels: a categorical draw over the first n of MAX_LEVELS slots
    i = jnp.arange(tasks.MAX_LEVELS, dtype=jnp.float32)
    x = 2.0 * i / (n - 1).astype(jnp.float32) - 1.0
    logits = jnp.where(i < n, k * jnp.abs(x), -jnp.inf)
    lev_t = jax.random.categorical(jax.random.fold_in(k_l, 1), logits, shape=(3,)).astype(jnp.float32)
    level = jnp.where(tilted, lev_t / (n - 1).astype(jnp.float32), level)
    frac = jnp.where(spec["levels"] >= 2, level, u)
    return spec["lo"] + frac * (spec["hi"] - spec["lo"])

  def _perturb(self, rng, d, spec):
    """The initial state drawn around the crouch: base xy velocity, base yaw rate and upper-body joint
    angles uniform in +-spec["init"]. Only qpos / qvel change; the first physics step evaluates the rest
    (the first WBC tick, in the initial balance, sees the crouch's kinematics)."""
    k_v, k_w, k_q = jax.random.split(rng, 3)
    lim = spec["init"]
    v = jax.random.uniform(k_v, (2,), jnp.float32, -1.0, 1.0) * lim[0]
    w = jax.random.uniform(k_w, (), jnp.float32, -1.0, 1.0) * lim[1]
    adr = jnp.asarray(self.idx.upper_qadr)
    dq = jax.random.uniform(k_q, (len(self.idx.upper_qadr),), jnp.float32, -1.0, 1.0) * lim[2]
    qvel = d.qvel.at[0:2].add(v.astype(d.qvel.dtype)).at[5].add(w.astype(d.qvel.dtype))
    return d.replace(qpos=d.qpos.at[adr].add(dq.astype(d.qpos.dtype)), qvel=qvel)

  def _draw_gap(self, rng, spec):
    """Time to the next command change (inf without command changes)."""
    u = jax.random.uniform(rng, (), jnp.float32)
    ok = jnp.isfinite(spec["gap"][0])
    g = jnp.where(ok, spec["gap"], 0.0)
    return jnp.where(ok, g[0] + u * (g[1] - g[0]), jnp.inf)

  def _draw_push(self, rng, t_from, spec) -> dict:
    """Next push after t_from: earliest time, swing phase, duration, force (3,), and start time (inf
    until it starts). It starts at the first control step from push_t0 on that is in single support
    with t_step >= push_ph T_s (a random moment of a swing, as in the paper); never without pushes."""
    k1, k2, k3, k4 = jax.random.split(rng, 4)
    t0 = t_from + jax.random.uniform(k1, (), jnp.float32, spec["push_gap"][0], spec["push_gap"][1])
    long = jax.random.bernoulli(k2)
    f = jnp.where(long, tasks.PUSH_LONG[0], tasks.PUSH_SHORT[0])
    dur = jnp.where(long, tasks.PUSH_LONG[1], tasks.PUSH_SHORT[1])
    ang = jax.random.randint(k3, (), 0, 4).astype(jnp.float32) * (0.5 * jnp.pi)  # +x, +y, -x, -y
    ph = jax.random.uniform(k4, (), jnp.float32, 0.0, tasks.PUSH_PHASE_MAX)
    on = spec["push"] > 0
    return dict(push_t0=jnp.where(on, t0, jnp.inf), push_ph=ph, push_dur=jnp.where(on, dur, 0.0),
                push_f=jnp.where(on, f, 0.0) * jnp.stack([jnp.cos(ang), jnp.sin(ang), 0.0]),
                push_go=jnp.float32(jnp.inf))

  def _arm_push(self, d, s, go, info):
    """Start time of the scheduled push once it is due and the swing has reached its phase."""
    due = (d.time >= info["push_t0"] - 1e-6) & s.walking & (s.ds_left == 0) & (
        s.t_step >= info["push_ph"] * self.ctrl.cfg.t_s - 1e-6)
    return jnp.where(jnp.isinf(go) & due, d.time, go)

  def _draw_episode(self, rng, spec):
    """Per-episode draws, the initial MJX data (the crouch on the drawn floor) and a fresh controller
    state (warm starts and counters zero). The pitch is drawn uniformly, then rounded to the table."""
    k_cmd, k_gap, k_push, k_slope, k_st, k_on, k_init = jax.random.split(rng, 7)
    pitch = jax.random.uniform(k_slope, (), jnp.float32, -1.0, 1.0) * spec["slope"]
    i = jnp.argmin(jnp.abs(self.pitch_grid - pitch))
    pitch = self.pitch_grid[i]
    d = robot.data_take(self.d0_table, i)
    stance = jnp.where(jax.random.bernoulli(k_st, spec["p_right"]), 1.0, -1.0)
    s = self.ctrl.init(self.model(pitch), d, stance, jnp.stack([jnp.tan(pitch), 0.0]))
    d = self._perturb(k_init, d, spec)
    push = self._draw_push(k_push, jnp.float32(self.ctrl.cfg.balance_time), spec)
    # Command onset: zero command until t_on, then the first draw (the step's command-change rule).
    t_on = jax.random.uniform(k_on, (), jnp.float32, spec["onset"][0], spec["onset"][1])
    delayed = t_on > 0.0
    cmd = jnp.where(delayed, 0.0, self._draw_cmd(k_cmd, spec))
    cmd_t = jnp.where(delayed, t_on, self._draw_gap(k_gap, spec))
    return dict(ctrl=s, cmd=cmd, cmd_t=cmd_t, pitch=pitch, lx_end=jnp.float32(0.0), a_filt=jnp.zeros(3, jnp.float32),
                **push), d
