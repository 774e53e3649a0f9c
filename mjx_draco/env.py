"""The RL environment: a brax `Env` around the ALIP-MPC + WBC controller of ONE robot.

    env = make("forward", mode="high")           # or mode="low", any task of tasks.TASKS
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros(3))  # residual (dx, dy, dyaw) in [-1, 1]^3

brax's wrappers (`envs.training.wrap`: vmap, episode length, auto-reset) and `ppo.train` use it
unchanged. Modes (docs/REFERENCE.md §6.1):
  * "high": one RL step = one `control_step` (one MPC call + `plan_every` WBC ticks, 8.75 ms);
  * "low": one RL step = one footstep: a fixed-length scan of control steps that stops advancing
    after the leg switch (masked, so it vmaps); the plan (and the residual) happens once per step.
    The first RL step of an episode is the initial double-support balance.

Observation s_k (§6.2): sigma, T_r, alpha = (x_c, y_c, z_c, L_x, L_y, L_z) about the stance sole in
the MPC frame (measured CoM height), psi = (torso roll/pitch/yaw, swing-foot roll/pitch/yaw, torso
angular velocity), beta = (L_x^offset, L_y^des, gamma^des) and the previous total action
(u_x, u_y, yaw) relative to the stance sole in the MPC frame. Euler angles and the angular
velocity are expressed in the MPC frame (yaw relative to psi_MPC, so turning does not wrap them);
roll and pitch are the same as in world axes. The previous action is read from the swing
trajectory's own target, i.e. the footstep the swing really follows (a replan inside the freeze
window of `swing.replan` does not move it). "low" drops T_r and the previous action.

Reward (§6.4): `r_end` terms at a transition that contains a leg switch, `r_sw` terms otherwise,
the residual penalties at every step; all zero on termination. Every term is a named entry,
reported as the metric `reward/<term>`. Termination: CoM height above the stance sole outside
[z_min, z_max], or any non-finite state (the previous finite state is kept so nothing non-finite
leaves the env).

Episodes: the task's command (uniform or one of `cmd_levels` values, zero until a drawn onset), command-change
times, push schedule, slope, initial stance and initial-state perturbation (`Task.init_*`) are
drawn in `reset`. brax's AutoResetWrapper restores a cached first `pipeline_state` (the MJX data)
but not `info`; `step` therefore recognises a restored first state (simulation time 0 after at
least one step) and re-draws the episode and re-initialises the controller (state, warm starts,
fallback counters) itself. The first observation after an auto-reset is the cached one (the old
episode's command in beta); the policy's action in that step falls in the initial balance, where
the controller ignores it.

Physics: MJX's JAX implementation, or MuJoCo Warp (`physics="warp"`, flat floors only): the data of a batch then
shares one contact buffer, so every select, reset and slice of it goes through robot.map_envs.

Slopes: the floor is tilted about the world y axis through the origin per episode (the model's
floor quaternion is replaced inside the single-env step, so the model stays one static-shaped
pytree and every env can have its own slope); the controller is told k_x = tan(pitch). Each episode
starts from the crouch standing flat on its floor: a table of initial MJX states on a 0.5 deg pitch
grid (+-20 deg) is built once, the drawn pitch is rounded to it, and `step` swaps the table's state in
for the one the auto-reset restored. Pushes start at a random phase of a swing.

`differentiable=True` runs MJX's constraint solver with one Newton iteration (a plain call instead
of a `lax.while_loop`, so reverse mode works) and rematerialises each control step
(`jax.checkpoint`) to bound the tape of the unrolled ADMM iterations.

The pure pieces live outside the class: `fallen` and `push_xfrc` here, the episode draws (`EpisodeDraws`, which
DracoEnv inherits) in mjx_draco/draws.py, the action components and the scripted law in mjx_draco/residual.py, the
reward terms' definitions in tasks.py; every name stays importable from this module.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs import base as brax_base

from mjx_draco import alip, config, controller, geometry, rewards, robot, tasks
from mjx_draco.draws import SLOPE_TABLE_DEG, SLOPE_TABLE_STEP_DEG, EpisodeDraws  # noqa: F401  (re-exported)
from mjx_draco.residual import COMPONENTS, component_mask, law_action, law_params, parse_law  # noqa: F401  (as above)

HIGH_OBS = ("sigma", "T_r", "x_c", "y_c", "z_c", "L_x", "L_y", "L_z", "torso_roll", "torso_pitch", "torso_yaw",
            "swing_roll", "swing_pitch", "swing_yaw", "torso_wx", "torso_wy", "torso_wz", "Lx_offset", "Ly_des",
            "gamma_des", "prev_u_x", "prev_u_y", "prev_yaw")
LOW_OBS = tuple(n for n in HIGH_OBS if n not in ("T_r", "prev_u_x", "prev_u_y", "prev_yaw"))
EPISODE_STEPS = {"high": 1120, "low": 35}
_INITIAL_STATES = {}  # "table" (or ("warp", worlds)) -> (pitch grid, stacked initial mjx.Data), once per process
Z_MIN, Z_MAX = 0.45, 1.0  # m: an episode ends when the CoM height above the stance sole leaves [Z_MIN, Z_MAX]
PHYSICS = ("jax", "warp")
WARP_WORLDS = 8192  # EnvConfig.warp_worlds' default: the contact buffer of up to this many envs stepped together


def fallen(com_height, finite, z_min=Z_MIN, z_max=Z_MAX):
  """The termination set, one rule for training (`DracoEnv.terminated`) and evaluation (`eval.rollout`): a
  non-finite state, or the CoM height above the stance sole (`robot.alip_state`'s z_c) outside [z_min, z_max]."""
  return ~finite | (com_height < z_min) | (com_height > z_max)


def push_xfrc(xfrc_applied, torso_body: int, t, start, duration, force):
  """`xfrc_applied` of a push: the force (3,) on the torso while start <= t < start + duration, zero otherwise and
  on every other body. Both ends are 1 us early, so that float32 rounding of a tick's time never drops the tick at
  `start` nor adds the one at `start + duration`."""
  on = (t >= start - 1e-6) & (t < start + duration - 1e-6)
  return jnp.zeros_like(xfrc_applied).at[torso_body, :3].set(jnp.where(on, force, 0.0))


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Env settings (task and reward details live in tasks.Task / tasks.RewardConfig)."""

  task: str = "forward"
  mode: str = "high"
  episode_length: int = 0  # RL steps per episode; 0: 1120 (high) / 35 (low), the authors' caps
  z_min: float = Z_MIN  # terminate when the CoM height above the stance sole leaves [z_min, z_max]
  z_max: float = Z_MAX
  stance: str = "random"  # initial stance: random / right / left
  differentiable: bool = False  # 1 Newton iteration + remat (reverse-mode differentiable)
  lf_max_plan_steps: int = 0  # low mode: control steps per RL step at most; 0: T_s + t_late + DS + 1
  solver_iterations: int = 0  # MJX Newton iterations; 0: the model's (differentiable forces 1)
  solver_ls_iterations: int = 0  # MJX line-search iterations; 0: the model's
  # A scripted forward-footstep law under the policy: (K, B[, A[, V]]), dx = B + A v_cmd + K (v - v_cmd) m with the
  # A term only at v_cmd >= V (tools.residual_laws' law), added to the action; () none. The policy learns on top.
  residual_law: tuple = ()
  # The components of the residual the policy acts on (the others are held at zero, the law's x kept): all three
  # as in the paper, or e.g. ("x",) for the forward task, where a lateral or heading residual has nothing to do.
  action_components: tuple = COMPONENTS
  # High frequency: the policy's action (within its bound) through a first-order low-pass filter before it acts,
  # a <- alpha a + (1 - alpha) a_prev, restarted at zero each episode; 1: no filter (the paper's).
  action_filter: float = 1.0
  # The physics: MJX's JAX implementation ("jax", the reference, and the one gradients need) or MuJoCo Warp through
  # MJX ("warp": warp-lang; flat floors only). Warp's contact buffer is one for the whole batch: warp_worlds is the
  # largest number of envs stepped together (every policy's, probes included); 0: WARP_WORLDS.
  physics: str = "jax"
  warp_worlds: int = 0


def _tree_where(c, a, b):
  return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


class DracoEnv(EpisodeDraws, brax_base.Env):
  """DRACO 3 residual-footstep env (single env; vmap at the edge)."""

  def __init__(self, cfg: EnvConfig, task: tasks.Task, reward: tasks.RewardConfig,
               ctrl_cfg: controller.ControllerConfig = controller.ControllerConfig()):
    if cfg.mode not in tasks.MODES:
      raise ValueError(f"unknown mode '{cfg.mode}'; choose from {', '.join(tasks.MODES)}")
    if cfg.stance not in ("random", "right", "left"):
      raise ValueError(f"stance must be random/right/left, got '{cfg.stance}'")
    if task.prior not in ("mpc", "none"):
      raise ValueError(f"prior must be 'mpc' or 'none', got '{task.prior}'")
    self.cfg, self.task, self.rew = cfg, task, reward
    self.law = law_params(cfg.residual_law)
    self.action_mask = component_mask(cfg.action_components)
    if cfg.solver_iterations < 0 or cfg.solver_ls_iterations < 0:
      raise ValueError("solver_iterations and solver_ls_iterations must be >= 0 (0: the model's)")
    if cfg.physics not in PHYSICS:
      raise ValueError(f"physics must be one of {', '.join(PHYSICS)}, got '{cfg.physics}'")
    if cfg.warp_worlds < 0:
      raise ValueError(f"warp_worlds must be >= 0 (0: {WARP_WORLDS}), got {cfg.warp_worlds}")
    if cfg.physics == "warp":
      if cfg.differentiable:
        raise ValueError("differentiable needs physics 'jax' (MuJoCo Warp's step has no reverse mode here)")
      if task.slope_deg:
        raise ValueError(f"physics 'warp' runs flat floors only (task '{task.name}' tilts it by up to "
                         f"{task.slope_deg:g} deg; Warp does not take the floor's pose as a per-env model field)")
      why = robot.warp_available()
      if why:
        raise ValueError(f"physics 'warp': {why}")
    m = robot.set_solver(robot.load_model(), *solver_settings(dataclasses.asdict(cfg)))
    if cfg.differentiable:
      if ctrl_cfg.wbc_cfg.matvec in ("auto", "pallas"):  # the Pallas kernel has no reverse-mode rule
        ctrl_cfg = dataclasses.replace(ctrl_cfg, wbc_cfg=dataclasses.replace(ctrl_cfg.wbc_cfg, matvec="dot"))
    self.m = m
    self.idx = robot.make_index(m)
    self.mx = robot.put_model(m, cfg.physics)
    self.worlds = cfg.warp_worlds or WARP_WORLDS
    self.ctrl = controller.Controller(m, self.idx, ctrl_cfg)
    self.ap = self.ctrl.ap
    self.dt_plan = ctrl_cfg.plan_every * self.ctrl.dt
    self.floor_id = int(np.flatnonzero([m.geom(i).name == "floor" for i in range(m.ngeom)])[0])
    if abs(task.slope_deg) > SLOPE_TABLE_DEG:
      raise ValueError(f"slope_deg {task.slope_deg} is outside the initial-state table (+-{SLOPE_TABLE_DEG} deg)")
    table = ("warp", self.worlds) if cfg.physics == "warp" else "table"
    if table not in _INITIAL_STATES:  # once per process: 25-30 s to compile on a 2-core CPU, cheap once cached
      _INITIAL_STATES[table] = self._initial_states()
    self.pitch_grid, self.d0_table = _INITIAL_STATES[table]
    self.d0 = robot.data_take(self.d0_table, len(self.pitch_grid) // 2)  # flat floor
    self.high = cfg.mode == "high"
    self.obs_layout = HIGH_OBS if self.high else LOW_OBS
    self.episode_length = cfg.episode_length or EPISODE_STEPS[cfg.mode]
    self.residual_scale = np.asarray(ctrl_cfg.residual_scale, np.float32)
    self._prior_kw = {}
    if task.prior != "mpc":
      self._prior_kw = {"prior": task.prior}
    if cfg.lf_max_plan_steps:
      self.lf_steps = int(cfg.lf_max_plan_steps)
    else:
      c = ctrl_cfg
      self.lf_steps = int(math.ceil((c.t_s + c.t_late + c.ds_ticks * self.ctrl.dt) / self.dt_plan)) + 1
    self.metric_names = tuple(f"reward/{t}" for t in tasks.TERMS) + ("switch", "wbc_fallback", "mpc_fallback")

  # ------------------------------------------------------------------ brax Env API

  @property
  def observation_size(self) -> int:
    return len(self.obs_layout)

  @property
  def action_size(self) -> int:
    return 3

  @property
  def backend(self) -> str:
    return "mjx"

  def config_dict(self, task: tasks.Task | None = None, reward: tasks.RewardConfig | None = None) -> dict:
    """Everything that defines this env (for config.json and policy export); with `task` and `reward`, those of
    an env of this mode that runs another task's spec (`retask`)."""
    task, reward = task or self.task, reward or self.rew
    env = dataclasses.asdict(self.cfg) if task is self.task else dict(dataclasses.asdict(self.cfg), task=task.name)
    return dict(env=env, task=dataclasses.asdict(task), reward=dataclasses.asdict(reward),
                ctrl=dict(controller.config_overrides(self.ctrl.cfg), residual_box=self.ctrl.cfg.residual_box),
                obs_layout=list(self.obs_layout),
                residual_scale=self.residual_scale.tolist(), episode_length=self.episode_length,
                dt=self.dt_plan if self.high else None)

  # ------------------------------------------------------------------ episode draws: EpisodeDraws (draws.py)

  def _command(self, cmd):
    return controller.Command(cmd[0], cmd[1], cmd[2])

  def _xfrc(self, d, go, info):
    return push_xfrc(d.xfrc_applied, self.idx.torso_body, d.time, go, info["push_dur"], info["push_f"])

  # ------------------------------------------------------------------ measurements

  def measure(self, mx, d, s: controller.CtrlState, cmd) -> dict:
    """Everything the observation and the reward read, for ONE env."""
    idx = self.idx
    stance_i = jnp.where(s.stance > 0, 1, 0)  # foot index of the stance foot: 0 left, 1 right
    feet = d.site_xpos[idx.foot_site]
    p_st = feet[stance_i]
    x4, extra = robot.alip_state(mx, d, p_st, s.yaw_mpc)  # measured CoM height in the cross product
    alpha = jnp.stack([x4[0], x4[1], extra[0], x4[2], x4[3], extra[1]])
    Rm = geometry.rot_z(s.yaw_mpc)
    R_t = d.site_xmat[idx.torso_site].reshape(3, 3)
    R_sw = d.site_xmat[idx.foot_site].reshape(2, 3, 3)[1 - stance_i]
    torso = geometry.euler_zyx(Rm.T @ R_t)
    swing_e = geometry.euler_zyx(Rm.T @ R_sw)
    w = Rm.T @ robot.torso_angvel(idx, d)
    tgt = s.sw.target  # (x, y, yaw) the swing follows
    rel = Rm.T @ jnp.stack([tgt[0] - p_st[0], tgt[1] - p_st[1], 0.0])
    act = jnp.stack([rel[0], rel[1], geometry.wrap_angle(tgt[2] - s.yaw0)])
    beta = jnp.stack([alip.lx_offset_from_speed(self.ap, cmd[1]), alip.ly_from_speed(self.ap, cmd[0]),
                      alip.yaw_per_step(self.ap, cmd[2])]).astype(jnp.float32)
    return dict(sigma=s.stance, t_r=self.ctrl.remaining_time(s), alpha=alpha, torso=torso, swing=swing_e, w=w,
                beta=beta, act=act, yaw_world=geometry.heading(R_t))

  def observation(self, meas: dict) -> jnp.ndarray:
    """s_k (23 in high mode, 19 in low mode), in the order of `obs_layout`."""
    head = [meas["sigma"][None]] + ([meas["t_r"][None]] if self.high else [])
    tail = [meas["act"]] if self.high else []
    return jnp.concatenate(head + [meas["alpha"], meas["torso"], meas["swing"], meas["w"], meas["beta"]] + tail)

  def reward_terms(self, meas, cmd, sigma_old, yaw_mpc_old, switched, a_prev, lx_prev, res, used, w=None) -> dict:
    """Every reward term (mjx_draco.rewards.terms) with the weights `w` (default: this env's RewardConfig)."""
    w = rewards.weights(self.rew) if w is None else w
    return rewards.terms(w, self.ap, self.dt_plan, self.residual_scale, meas, cmd, sigma_old, yaw_mpc_old, switched,
                         a_prev, lx_prev, res, used)

  def terminated(self, z_c, finite):
    """Termination set (`fallen`): CoM height above the stance sole outside [z_min, z_max], or non-finite."""
    return fallen(z_c, finite, self.cfg.z_min, self.cfg.z_max)

  # ------------------------------------------------------------------ reset / step

  def law_action(self, obs, law=None):
    """The scripted law's residual at `obs` (action units, (3,)); `law` defaults to the env's own."""
    lay = self.obs_layout
    law = jnp.asarray(self.law) if law is None else law
    return law_action(obs, law, lay.index("L_y"), lay.index("Ly_des"), float(self.ap.mzh),
                      float(self.residual_scale[0]))

  def _own(self, action, mask=None):
    """The policy's part of the residual: its action within the residual's bound (controller.clip_residual,
    [-1, 1]) on the components it acts on (`mask`, default EnvConfig.action_components': zero on the others)."""
    mask = jnp.asarray(self.action_mask) if mask is None else mask
    return controller.clip_residual(action) * mask

  def residual(self, action, obs, law=None, mask=None):
    """The residual the controller gets for a policy's `action` at `obs` (action units, (3,)): the policy's part
    (`_own`: the action within [-1, 1], masked) plus the scripted law's (`law` defaults to the env's own), the sum
    within [-1, 1] again (controller.clip_residual: the bound plan() applies, so plan() leaves it as it is).
    env.step passes the law and the mask of the state's `spec`, so that they are data of the compiled step, not
    constants."""
    return controller.clip_residual(self._own(action, mask) + self.law_action(obs, law))

  @staticmethod
  def filtered(action, prev, alpha):
    """EnvConfig.action_filter on a policy's action: alpha a + (1 - alpha) prev with the action within its bound
    (`prev`: the last filtered one, zero at an episode's start); the bounded action itself at alpha 1."""
    a = controller.clip_residual(action)
    return jnp.where(alpha >= 1.0, a, alpha * a + (1.0 - alpha) * prev)

  def penalized_residual(self, action, residual, mask=None, w=None):
    """What the residual penalties see (action units): the policy's clipped, masked action plus the share
    RewardConfig.res_on_law of the rest of `residual` (env.residual's: the law's part, after the clip);
    rewards.penalized with the weights `w` (default: this env's)."""
    w = rewards.weights(self.rew) if w is None else w
    return rewards.penalized(w, self._own(action, mask), residual)

  def with_law(self, state: brax_base.State, on) -> brax_base.State:
    """`state` with its scripted law (EnvConfig.residual_law, carried in info["spec"]) kept where `on`, else the
    zero law: the zero residual of a policy trained on a law is the MPC alone."""
    spec = dict(state.info["spec"], law=jnp.where(on, state.info["spec"]["law"], 0.0))
    return state.replace(info=dict(state.info, spec=spec))

  def reset(self, rng: jax.Array, spec: dict | None = None) -> brax_base.State:
    """A fresh episode of this env's task (`spec`: of another task's `spec()`, same mode)."""
    zero = jnp.float32(0.0)
    state = brax_base.State(pipeline_state=None, obs=None, reward=zero, done=zero,
                            metrics={n: zero for n in self.metric_names}, info=dict(rng=rng))
    return self.retask(state, self.spec() if spec is None else spec)

  def retask(self, state: brax_base.State, spec: dict) -> brax_base.State:
    """`state` (one env's, wrapped or not) restarted on a fresh episode drawn from `spec` (a `spec()` of any task
    of this mode), which its later episodes keep: envs of several tasks in one batch. Wrapper entries of
    `info` stay; brax's AutoResetWrapper's cached first state and observation become the new episode's."""
    rng, k = jax.random.split(state.info["rng"])
    episode, d = self._draw_episode(k, spec)
    meas = self.measure(self.model(episode["pitch"]), d, episode["ctrl"], episode["cmd"])
    obs = self.observation(meas)
    info = dict(state.info, **episode, spec=spec, rng=rng, k=jnp.int32(0), a_prev=meas["act"])
    if "first_pipeline_state" in info:
      info.update(first_pipeline_state=d, first_obs=obs)
    return state.replace(pipeline_state=d, obs=obs, info=info)

  def _control(self, mx, d, s, cmd, info, go, action, once_per_step):
    go = self._arm_push(d, s, go, info)
    fn = lambda d, s: self.ctrl.control_step(  # noqa: E731
        mx, d, s, self._command(cmd), residual=action, once_per_step=once_per_step,
        xfrc_applied=self._xfrc(d, go, info), **self._prior_kw)
    if self.cfg.differentiable:
      fn = jax.checkpoint(fn)
    d2, s2, ti = fn(d, s)
    return d2, s2, ti.switched.any(), ti.fallback.sum(), go

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    d, info = state.pipeline_state, dict(state.info)
    rng, k_ep, k_cmd, k_gap, k_push = jax.random.split(info["rng"], 5)
    # A first state restored by brax's AutoResetWrapper: new episode draws, fresh controller.
    fresh = (d.time <= 0.0) & (info["k"] > 0)
    spec = info["spec"]
    episode, d_episode = self._draw_episode(k_ep, spec)
    keep = {k: info[k] for k in episode}
    info.update(_tree_where(fresh, episode, keep))
    d = robot.data_where(fresh, d_episode, d)  # the crouch on the new episode's floor
    info["k"] = jnp.where(fresh, 0, info["k"])
    meas0 = self.measure(self.model(info["pitch"]), d, info["ctrl"], info["cmd"])
    info["a_prev"] = jnp.where(fresh, meas0["act"], info["a_prev"])

    s, cmd = info["ctrl"], info["cmd"]
    mx = self.model(info["pitch"])
    action = self.filtered(action, info["a_filt"], spec["alpha"])
    a = self.residual(action, state.obs, spec["law"], spec["mask"])
    n_bad0 = s.n_mpc_bad
    if self.high:
      d2, s2, switched, n_fb, go = self._control(mx, d, s, cmd, info, info["push_go"], a, False)
      # the residual acted: a plan at the control step's start, or the step's first plan inside it
      used = (self.ctrl.should_plan(s) | (~s.planned & s2.planned)).astype(jnp.float32)
      finite = robot.is_finite(d2)
      d2, s2 = robot.data_where(finite, d2, d), _tree_where(finite, s2, s)
    else:
      used = jnp.float32(1.0)

      def body(carry, _):
        d, s, ended, finite, n_fb, go = carry
        d2, s2, sw, fb, go2 = self._control(mx, d, s, cmd, info, go, a, True)
        ok = robot.is_finite(d2)
        adv = ~ended & ok
        boundary = sw | (s2.walking & ~s.walking)
        return (robot.data_where(adv, d2, d), _tree_where(adv, s2, s), ended | boundary | ~ok, finite & (ended | ok),
                n_fb + jnp.where(adv, fb, 0), jnp.where(adv, go2, go)), None

      init = (d, s, jnp.array(False), jnp.array(True), jnp.int32(0), info["push_go"])
      (d2, s2, _, finite, n_fb, go), _ = jax.lax.scan(body, init, None, length=self.lf_steps)
      switched = jnp.array(True)

    meas = self.measure(mx, d2, s2, cmd)
    terms = self.reward_terms(meas, cmd, s.stance, s.yaw_mpc, switched, info["a_prev"], info["lx_end"],
                              self.penalized_residual(action, a, spec["mask"], spec["rew"]), used, spec["rew"])
    obs_ok = jnp.isfinite(self.observation(meas)).all()
    finite = finite & obs_ok & jnp.all(jnp.stack([jnp.isfinite(v) for v in terms.values()]))
    done = self.terminated(meas["alpha"][2], finite)
    terms = {k: jnp.where(done, 0.0, v) for k, v in terms.items()}
    reward = sum(terms.values())

    # Command changes and the push schedule advance after the step (the next observation shows them).
    t = d2.time
    change = t >= info["cmd_t"]
    cmd_new = jnp.where(change, self._draw_cmd(k_cmd, spec), cmd)
    cmd_t = jnp.where(change, info["cmd_t"] + self._draw_gap(k_gap, spec), info["cmd_t"])
    info["push_go"] = go
    push_over = t >= go + info["push_dur"] - 1e-6
    nxt = self._draw_push(k_push, t, spec)
    info.update({k: jnp.where(push_over, nxt[k], info[k]) for k in nxt})
    meas_obs = self.measure(mx, d2, s2, cmd_new)
    obs = jnp.where(finite, self.observation(meas_obs), 0.0)
    info.update(ctrl=s2, cmd=cmd_new, cmd_t=cmd_t, rng=rng, k=info["k"] + 1,
                a_prev=jnp.where(finite, meas["act"], info["a_prev"]),
                lx_end=jnp.where(switched & finite, meas["alpha"][3], info["lx_end"]),
                a_filt=jnp.where(jnp.isfinite(action), action, 0.0))
    metrics = {f"reward/{k}": v for k, v in terms.items()}
    metrics.update(switch=switched.astype(jnp.float32), wbc_fallback=n_fb.astype(jnp.float32),
                   mpc_fallback=(s2.n_mpc_bad - n_bad0).astype(jnp.float32))
    return state.replace(pipeline_state=d2, obs=obs, reward=jnp.asarray(reward, jnp.float32),
                         done=done.astype(jnp.float32), metrics=metrics, info=info)


def solver_settings(env: dict) -> tuple:
  """(Newton, line-search iterations) of an EnvConfig as a dict (None: the model's): `differentiable` forces
  one Newton iteration (a plain call, not a while_loop, so reverse mode works)."""
  it = 1 if env.get("differentiable") else env.get("solver_iterations") or None
  return it, env.get("solver_ls_iterations") or None


def policy_ctrl(env_config: dict) -> dict:
  """The controller overrides an exported env config records (`config_dict()["ctrl"]`). A config without
  `residual_box` comes from a policy trained inside the MPC's own box ("mpc")."""
  ctrl = dict(env_config.get("ctrl", {}))
  ctrl.setdefault("residual_box", "mpc")
  return ctrl


def dynamics_overrides(env_config: dict) -> dict:
  """`make` overrides that rebuild the dynamics a policy was trained with, from its exported env config
  (`DracoEnv.config_dict`): the controller (`ctrl`: the fields that differed from ControllerConfig()'s, applied by
  `controller.config_with`, the one path for controller overrides) and the MJX solver settings. Task and reward
  stay the caller's. A config that lacks an entry gives its default (the footstep box: see `policy_ctrl`); the
  scripted law and the action components come only where they differ from the default."""
  env = env_config.get("env", {})
  out = dict(ctrl_cfg=controller.config_with(policy_ctrl(env_config)))
  for k in ("solver_iterations", "solver_ls_iterations", "differentiable", "residual_law"):
    if env.get(k):
      out[k] = env[k]
  if tuple(env.get("action_components", COMPONENTS)) != COMPONENTS:
    out["action_components"] = tuple(env["action_components"])
  if env.get("action_filter", 1.0) != 1.0:
    out["action_filter"] = float(env["action_filter"])
  return out


def configs(task: str = "forward", mode: str = "high", **overrides) -> tuple:
  """(EnvConfig, tasks.Task, tasks.RewardConfig, controller.ControllerConfig) of `make`'s arguments."""
  t = tasks.get_task(task)
  if mode not in tasks.MODES:
    raise ValueError(f"unknown mode '{mode}'; choose from {', '.join(tasks.MODES)}")
  ctrl_cfg = overrides.pop("ctrl_cfg", controller.ControllerConfig())
  env_f = {f.name for f in dataclasses.fields(EnvConfig)} - {"task", "mode"}
  task_f = {f.name for f in dataclasses.fields(tasks.Task)} - {"name"}
  rew_f = {f.name for f in dataclasses.fields(tasks.RewardConfig)}
  unknown = sorted(set(overrides) - env_f - task_f - rew_f)
  if unknown:
    valid = ", ".join(sorted(env_f | task_f | rew_f))
    raise ValueError(f"unknown env override(s) {', '.join(unknown)}; valid: {valid}")
  # Each name goes to the one config that has it; ranges given as JSON lists become tuples (`cmd_change`'s
  # default is None, so `config.apply` alone would keep a list there).
  over = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
  pick = lambda names: {k: v for k, v in over.items() if k in names}  # noqa: E731
  cfg = config.apply(EnvConfig(task=task, mode=mode), pick(env_f))
  if not 0.0 < cfg.action_filter <= 1.0:
    raise ValueError(f"action_filter is the new action's share in (0, 1] (1: no filter), got {cfg.action_filter:g}")
  if cfg.action_filter != 1.0 and mode != "high":
    raise ValueError("action_filter acts between high-frequency steps; a low-frequency policy acts once per footstep")
  t = tasks.check_task(config.apply(t, pick(task_f)))
  rew = config.apply(tasks.reward_config(t, mode), pick(rew_f))
  return cfg, t, rew, ctrl_cfg


def make(task: str = "forward", mode: str = "high", **overrides) -> DracoEnv:
  """The env for a named task and mode. Overrides may name fields of EnvConfig (e.g. z_min,
  differentiable), of tasks.Task (e.g. vx=(0.3, 0.3), push=False, prior="none"), of
  tasks.RewardConfig (e.g. alive=1.0), or `ctrl_cfg` (a controller.ControllerConfig)."""
  return DracoEnv(*configs(task, mode, **overrides))
