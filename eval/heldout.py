"""eval.compare's episodes: the envs a policy is evaluated in, the held-out seeds, and one jitted function that runs
every policy, the zero residual (the MPC alone) and the scripted law alone on the same episodes, each with its
command held from a drawn onset. The experiments (eval.protocols and the studies on it, eval.steps, eval.terms)
run their episodes through `make_runner` too.
"""

import dataclasses

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp

from mjx_draco import controller, geometry
from mjx_draco import env as env_mod
from mjx_draco import policy as pol

COMPONENT = {"lateral": 1, "turning": 2, "lateral-wide": 1, "turning-fast": 2}  # the commanded component (default vx)
ZERO = "zero_residual"
SPLITS = {"select": 10_000, "report": 20_000}  # held-out episode seeds: choose on one, report on the other
LAW = "law_alone"  # the scripted law a policy was trained on top of (train.ppo --residual-law), without the policy
PHYSICS = ("trained", "model")
SOLVER_KEYS = ("solver_iterations", "solver_ls_iterations", "differentiable")


def error(msg):
  """eval.compare's one-line error (the default `err` of make_envs)."""
  raise SystemExit(f"eval.compare: error: {msg}")


def dynamics(env_config: dict, physics: str = "trained") -> dict:
  """env.make overrides for a policy's exported env config: env.dynamics_overrides, without its MJX solver settings
  for physics 'model' (the model's own solver) and with the WBC's default kernel for its matrix products (the
  differentiable env records 'dot', since the Pallas kernel has no reverse-mode rule: the same product)."""
  over = env_mod.dynamics_overrides(env_config)
  if physics == "model":
    over = {k: v for k, v in over.items() if k not in SOLVER_KEYS}
    c = over.get("ctrl_cfg")
    if c is not None:
      kernel = controller.ControllerConfig().wbc_cfg.matvec
      over["ctrl_cfg"] = dataclasses.replace(c, wbc_cfg=dataclasses.replace(c.wbc_cfg, matvec=kernel))
  return over


def make_envs(p0, task: str, physics: str, episode_length: int, err=error):
  """(env, base_env) to evaluate policy p0 (a pol.Policy) on `task`: the env with the controller (and solver) it was
  trained with, and the MPC-prior env of the zero residual (the same env unless p0 is an RL-only policy)."""
  over = dict(episode_length=episode_length) if episode_length else {}
  over.update(dynamics(p0.env_config, physics))
  try:
    env = env_mod.make(task, mode=p0.mode, **over)
    p0.check_env(env.obs_layout, mode=env.cfg.mode)
  except (ValueError, NotImplementedError) as e:
    err(str(e))
  base_env = env if env.task.prior == "mpc" else env_mod.make("forward" if task == "no-mpc" else task, mode=p0.mode,
                                                               prior="mpc", **over)
  return env, base_env


def episode_seed(args) -> int:
  """The held-out episodes' seed: --seed if given, else the --split's."""
  return args.seed if args.seed is not None else SPLITS[args.split]


def _hold(env, state, cmd, t_on):
  """Zero command until t_on (inf: never), then `cmd` (3,) for the rest of the episode; no command changes."""
  spec = dict(state.info["spec"], lo=cmd, hi=cmd, levels=jnp.int32(0), gap=jnp.full(2, jnp.inf, jnp.float32))
  delayed = t_on > 0.0
  info = dict(state.info, spec=spec, cmd=jnp.where(delayed, 0.0, cmd), cmd_t=jnp.where(delayed, t_on, jnp.inf))
  obs = env.observation(env.measure(env.model(info["pitch"]), state.pipeline_state, info["ctrl"], info["cmd"]))
  return state.replace(info=info, obs=obs)


def held_action(a_new, a_held, stance, stance_prev, on):
  """The action a policy applies when `on`: its new action `a_new` at the first RL step of a footstep (the stance
  differs from the previous RL step's, or there was none: `stance_prev` 0) and `a_held` for the rest of the step, so
  its residual changes once per footstep; `a_new` itself when not `on`."""
  fresh = (stance != stance_prev) | (stance_prev == 0.0)
  return jnp.where(on & ~fresh, a_held, a_new)


def make_runner(env, n_steps, pushes: bool, act=pol.jax_apply, terms: bool = False, prepare=None, after=None,
                hold=None, alpha=None):
  """jitted (stacked policy params (P, ...), keys (B,), cmds (B, 3), which (B,): policy index, -1 for the
  zero residual (the MPC alone) or -2 for the env's scripted law alone) -> per-step records (B, n_steps) and
  per-episode draws. act(params, obs) -> action. With `terms`, the records also hold every reward term
  (`reward/<term>`, zero after a fall) and the action taken (`action`).

  An experiment's own episode (eval.pushes, eval.slopes) comes through two hooks, and the jitted function then takes
  a fifth argument, knobs (B, K) float32, one row per episode: prepare(state, key, knob) -> state, after the reset
  (and --pushes' schedule) and before the command is held (e.g. another floor); after(prev, next, knob) -> (next,
  extra records), after every env step (e.g. the next push of a schedule).

  hold(params of one policy) -> bool scalar, optional: where true, that policy's action is taken at a footstep's first
  RL step and held for the rest of it (`held_action`), a high-frequency policy acting once per footstep.
  alpha(params of one policy) -> scalar in (0, 1], optional: that policy's episodes run with the env's action filter
  at that share (EnvConfig.action_filter, the spec's 'alpha'; 1: unfiltered), as `train.ppo --action-filter` would
  deploy it; the recorded `action` is then the filtered one that acted."""
  lay = env.obs_layout
  i_lx, i_ly = lay.index("L_x"), lay.index("L_y")
  idx = env.idx

  def one(params, key, cmd, which, knob=None):
    k_reset, k_on = jax.random.split(key)
    st = env.reset(k_reset)
    if pushes:
      spec = dict(st.info["spec"], push=jnp.float32(1.0))
      st = st.replace(info=dict(st.info, spec=spec, **env._draw_push(jax.random.fold_in(key, 7),
                                                                     jnp.float32(env.ctrl.cfg.balance_time), spec)))
    if prepare is not None:
      st = prepare(st, jax.random.fold_in(key, 11), knob)
    onset = st.info["spec"]["onset"]
    t_on = jax.random.uniform(k_on, (), jnp.float32, onset[0], onset[1])
    st = _hold(env, st, cmd, t_on)
    st = env.with_law(st, which != -1)  # the zero residual is the MPC alone: a policy's scripted law is off too
    mine = jax.tree_util.tree_map(lambda x: x[jnp.maximum(which, 0)], params)
    if alpha is not None:
      st = st.replace(info=dict(st.info, spec=dict(st.info["spec"], alpha=jnp.float32(alpha(mine)))))

    def body(carry, _):
      st, alive, a_held, stance_prev = carry
      a = jnp.where(which >= 0, act(mine, st.obs), 0.0)
      stance = st.info["ctrl"].stance
      if hold is not None:
        a = held_action(a, a_held, stance, stance_prev, hold(mine))
      nxt = env.step(st, a)
      extra = {}
      if after is not None:
        nxt, extra = after(st, nxt, knob)
      d = nxt.pipeline_state
      alive_new = alive & (nxt.done == 0)
      rec = dict(r=jnp.where(alive, nxt.reward, 0.0), alive=alive_new, switch=nxt.metrics["switch"] > 0,
                 lx=nxt.obs[i_lx], ly=nxt.obs[i_ly], yaw=geometry.heading(d.site_xmat[idx.torso_site].reshape(3, 3)),
                 t=d.time)
      if terms:
        rec.update({k: jnp.where(alive, v, 0.0) for k, v in nxt.metrics.items() if k.startswith("reward/")})
        rec["action"] = a if alpha is None else nxt.info["a_filt"]
      rec.update(extra)
      return (nxt, alive_new, a, stance), rec

    init = (st, jnp.array(True), jnp.zeros(env.action_size, jnp.float32), jnp.float32(0.0))
    _, rec = jax.lax.scan(body, init, None, length=n_steps)
    return rec, dict(stance=st.info["ctrl"].stance, t_on=t_on)

  if prepare is None and after is None:
    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
  return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0)))
