"""The variant language of eval.bench --variants ("default+seg1+plan0"), and Setup: the model and controller of one.

A variant is `+`-joined tokens, each a ControllerConfig override (later tokens win), in the one override syntax of
train.ppo --ctrl and a run's config (mjx_draco.config.parse: dotted NAME=VALUE); the short tokens name common ones:
  default   no override
  segN      wbc_cfg.rho_segments=N (seg1: one adaptive-rho segment a tick, the opt-in fast setting)
  itN       wbc_cfg.iters=N (ADMM iterations a tick)
  dot       wbc_cfg.matvec=dot: the ADMM loop as matrix-vector products (the default off a GPU)
  pallas    wbc_cfg.matvec=pallas: the ADMM loop as one Pallas kernel (the default on a GPU)
  plan0     plan_midstep=false: the MPC once per control step
  NAME=VALUE  any other ControllerConfig field, e.g. mpc_cfg.u_x_max=0.3 (no '+' or ',' in VALUE)
docs/PERF.md ("Removed variants") lists the tokens of solver paths that lost and were deleted.
"""

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax.numpy as jnp

from mjx_draco import controller, robot

TOKENS = "default, segN, itN, dot, pallas, plan0, NAME=VALUE"


def _override(tok: str) -> str | None:
  """One token -> its dotted NAME=VALUE override ('' for default; None: not a token)."""
  if tok == "default":
    return ""
  if "=" in tok:
    return tok
  if tok in ("pallas", "dot"):
    return f"wbc_cfg.matvec={tok}"
  if tok == "plan0":
    return "plan_midstep=false"
  if tok[:3] == "seg" and tok[3:].isdigit():
    return f"wbc_cfg.rho_segments={int(tok[3:])}"
  if tok[:2] == "it" and tok[2:].isdigit():
    return f"wbc_cfg.iters={int(tok[2:])}"
  return None


def parse_variant(text: str) -> dict:
  """'default+seg1+plan0' -> {'wbc_cfg': {'rho_segments': 1}, 'plan_midstep': False}: nested ControllerConfig
  overrides (a run config's `ctrl` format, controller.parse_overrides). An unknown token or a bad override is a
  SystemExit with a one-line message."""
  items = []
  for tok in (t.strip() for t in text.split("+")):
    item = _override(tok)
    if item is None:
      raise SystemExit(f"--variants: unknown token {tok!r} in {text!r} ({TOKENS})")
    items += [item] if item else []
  try:
    return controller.parse_overrides(items, "--variants")
  except ValueError as e:
    raise SystemExit(f"{e} (in the variant {text!r})") from None


def controller_config(variant: str) -> controller.ControllerConfig:
  """The ControllerConfig of a variant (controller.config_with of its overrides)."""
  return controller.config_with(parse_variant(variant))


class Setup:
  """Model, controller and the single-env initial state of one variant, built once."""

  def __init__(self, cmd, variant: str = "default", mjx_iterations=None, mjx_ls_iterations=None, impl: str = "jax"):
    self.m = robot.set_solver(robot.load_model(), mjx_iterations, mjx_ls_iterations)
    self.idx = robot.make_index(self.m)
    self.mx = robot.put_model(self.m, impl)  # impl: the MJX implementation of the controller stages
    self.variant = variant
    self.ctrl = controller.Controller(self.m, self.idx, controller_config(variant))
    self.q0 = robot.nominal_qpos(self.m)
    self.d0 = robot.make_data(self.m, self.mx, self.q0)
    self.kp, self.kd = (jnp.asarray(g, jnp.float32) for g in robot.pd_gains(self.idx))
    self.q_des = jnp.asarray(self.q0, jnp.float32)
    self.cmd = controller.Command(*(jnp.asarray(v, jnp.float32) for v in cmd))
    self.plan_every = self.ctrl.cfg.plan_every
    self.dt = float(self.m.opt.timestep)

  def make_env(self, mode: str, worlds: int = 0):
    """The forward-task RL env with this setup's controller (WBC variant), MJX solver and implementation (the env
    builds its own model; on MuJoCo Warp with the contact buffer of `worlds` envs stepped together)."""
    from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel  (brax: only the env stages)

    return env_mod.make("forward", mode=mode, ctrl_cfg=self.ctrl.cfg, solver_iterations=int(self.m.opt.iterations),
                        solver_ls_iterations=int(self.m.opt.ls_iterations), physics=str(self.mx.impl.value),
                        warp_worlds=int(worlds))
