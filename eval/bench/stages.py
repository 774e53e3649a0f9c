"""The timed function of each eval.bench stage, and its measurement record (eval.bench.timing does the timing).

Controller stages (physics, physics_split, wbc, full, mpc): one jitted function, vmap over B envs of a lax.scan over
`ticks` control ticks, measured by `measure`. Env stages (env_high, env_low): mjx_draco.env through brax's vmap /
auto-reset wrappers (`measure_env`). ppo: one epoch of train.ppo's trainer (`measure_ppo`).
"""

import dataclasses
import pathlib
import traceback

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from eval.bench import profile, timing
from eval.bench.variants import Setup
from mjx_draco import mpc as mpc_lib
from mjx_draco import robot

STAGES = ("physics", "physics_split", "wbc", "full", "mpc", "env_high", "env_low", "ppo")
ENV_STAGES = ("env_high", "env_low", "ppo")  # mjx_draco.env / train.ppo, measured by measure_env / measure_ppo
FALL_COM_Z = 0.45  # standing: CoM above env.Z_MIN, on the world height (a bare physics step has no stance)


def batched(tree, n: int):
  """Copy a single-env pytree n times along a new leading axis."""
  return jax.tree_util.tree_map(lambda x: jnp.array(jnp.broadcast_to(x, (n,) + jnp.shape(x))), tree)


def initial_carry(su: Setup, stage: str, n: int):
  """Batched state the stage's function consumes and returns."""
  if stage == "mpc":
    cfg = su.ctrl.cfg.mpc_cfg
    inp = mpc_lib.sample_inputs(np.random.default_rng(0), n, cfg)
    inp = {k: jnp.asarray(inp[k], jnp.float32) for k in mpc_lib.INPUT_KEYS}
    return dict(inp=inp, acc=jnp.zeros(n, jnp.float32), n_bad=jnp.zeros(n, jnp.int32))
  jax_impl = su.mx.impl == mjx.Impl.JAX  # MuJoCo Warp's data is batched by make_data under vmap, not by copies
  d = batched(su.d0, n) if jax_impl else robot.make_batch(su.m, su.mx, np.repeat(su.q0[None], n, 0))
  if stage in ("physics", "physics_split"):
    return dict(d=d)
  stance = jnp.where(jnp.arange(n) % 2 == 0, 1.0, -1.0).astype(jnp.float32)  # half right, half left
  s = jax.jit(jax.vmap(lambda st: su.ctrl.init(su.mx, su.d0, st)))(stance)
  return dict(d=d, s=s)


def stage_fn(su: Setup, stage: str, ticks: int):
  """Single-env function carry -> carry running `ticks` ticks of the stage (to be vmapped)."""
  mx, idx, ctrl, cmd = su.mx, su.idx, su.ctrl, su.cmd

  if stage in ("physics", "physics_split"):
    step = mjx.step if stage == "physics" else robot.physics_step

    def one(c):
      def body(d, _):
        tau = robot.joint_pd(idx, d, su.q_des, su.kp, su.kd)
        return step(mx, d.replace(ctrl=tau)), None
      d, _ = jax.lax.scan(body, c["d"], None, length=ticks)
      return dict(d=d)
    return one

  if stage == "wbc":
    def one(c):
      def body(carry, _):
        d, s = carry
        s, tau, _ = ctrl.tick(mx, d, s, cmd)
        d = mjx.step(mx, d.replace(ctrl=tau))
        return (d, s), None
      (d, s), _ = jax.lax.scan(body, (c["d"], c["s"]), None, length=ticks)
      return dict(d=d, s=s)
    return one

  if stage == "full":
    # One control step = plan() when due (once, batched as a select) + plan_every ticks.
    n_steps = ticks // ctrl.cfg.plan_every

    def one(c):
      def body(carry, _):
        d, s = carry
        d, s, _ = ctrl.control_step(mx, d, s, cmd)
        return (d, s), None
      (d, s), _ = jax.lax.scan(body, (c["d"], c["s"]), None, length=n_steps)
      return dict(d=d, s=s)
    return one

  if stage == "mpc":
    def one(c):
      inp = c["inp"]

      def body(carry, i):
        acc, n_bad = carry
        # A different remaining time every tick: the solve cannot be hoisted out of the loop.
        t_r = inp["t_r"] * (1.0 - 0.5 * i / ticks)
        out = ctrl.mpc.solve(inp["x_cm"], t_r, inp["sigma0"], inp["ly_des"], inp["lx_offset"],
                             yaw_rate=inp["yaw_rate"], k_x=inp["k_x"], k_y=inp["k_y"])
        return (acc + out.u_fp.sum() + out.yaw, n_bad + out.fallback.astype(jnp.int32)), None
      (acc, n_bad), _ = jax.lax.scan(body, (c["acc"], c["n_bad"]), jnp.arange(ticks, dtype=jnp.float32))
      return dict(inp=inp, acc=acc, n_bad=n_bad)
    return one

  raise ValueError(f"unknown stage {stage}")


def counters(stage: str, c) -> dict:
  """Host-side sanity counters of a batched carry."""
  out = {}
  if "d" in c:
    d = c["d"]
    com_z = np.asarray(d.subtree_com[:, 1, 2])
    finite = np.isfinite(np.asarray(d.qpos)).all(1) & np.isfinite(np.asarray(d.qvel)).all(1)
    out.update(standing=int(((com_z > FALL_COM_Z) & finite).sum()), finite=int(finite.sum()),
               com_z_mean=float(np.nanmean(np.where(finite, com_z, np.nan))) if finite.any() else float("nan"),
               sim_time_s=float(np.asarray(d.time).mean()))
  if "s" in c:
    s = c["s"]
    out.update(n_fallback=int(np.asarray(s.n_fallback).sum()), n_mpc_bad=int(np.asarray(s.n_mpc_bad).sum()),
               steps_mean=float(np.asarray(s.step_count).mean()))
  if stage == "mpc":
    out.update(n_mpc_bad=int(np.asarray(c["n_bad"]).sum()),
               finite=int(np.isfinite(np.asarray(c["acc"])).sum()))
  return out


def timing_fields(t: timing.Timing) -> dict:
  """The record fields every stage has: compile time and the timed calls."""
  return dict(compile_s=round(t.compile_s, 3), times_s=[round(x, 6) for x in t.times_s], median_s=round(t.median_s, 6))


def measure(su: Setup, stage: str, n: int, ticks: int, repeats: int, warmup: int, donate: bool,
            profile_dir: str | None = None) -> dict:
  """Compile, warm up and time one controller (stage, batch); returns the result record."""
  fn = jax.jit(jax.vmap(stage_fn(su, stage, ticks)), donate_argnums=0 if donate else ())
  t = timing.time_calls(fn, initial_carry(su, stage, n), repeats=repeats, warmup=warmup,
                        before_timed=lambda c: counters(stage, c), progress=True)
  before, after = t.before, counters(stage, t.carry)
  med = t.median_s
  rate = n * ticks / med
  rec = dict(status="ok", batch=n, ticks=ticks, repeats=repeats, warmup=warmup, donated=bool(donate),
             compile_s=round(t.compile_s, 3), warmup_s=round(t.warmup_s, 4), times_s=[round(x, 6) for x in t.times_s],
             median_s=round(med, 6), min_s=round(min(t.times_s), 6), loadavg_1min=timing.loadavg())
  if stage == "mpc":
    rec.update(solves_per_s=rate, rl_steps_per_s=rate,
               mpc_bad_timed=after["n_mpc_bad"] - before["n_mpc_bad"], finite=after["finite"])
  else:
    rec.update(ticks_per_s=rate, rl_steps_per_s=rate / su.plan_every, standing=after["standing"],
               finite=after["finite"], com_z_mean=round(after["com_z_mean"], 4),
               sim_time_s=round(after["sim_time_s"], 4))
    if "n_fallback" in after:
      rec.update(fallback_timed=after["n_fallback"] - before["n_fallback"], fallback_total=after["n_fallback"],
                 steps_mean=round(after["steps_mean"], 2))
    if stage == "full":
      rec["mpc_bad_timed"] = after["n_mpc_bad"] - before["n_mpc_bad"]
  if profile_dir is not None:
    try:
      rec["profile"] = profile.profile_call(t.compiled, t.carry,
                                            pathlib.Path(profile_dir) / f"{stage}_{su.variant}_{n}", med)
    except Exception as e:  # noqa: BLE001  (a profiler problem must not lose the timings)
      rec["profile"] = dict(status="error", message=str(e)[:500], traceback=traceback.format_exc()[-1500:])
  return rec


def _env_counters(states) -> dict:
  d = states.pipeline_state
  finite = np.isfinite(np.asarray(d.qpos)).all(1) & np.isfinite(np.asarray(d.qvel)).all(1)
  return dict(finite=int(finite.sum()), sim_time=float(np.asarray(d.time).sum()),
              done=int(np.asarray(states.done).sum()))


def measure_env(su: Setup, stage: str, n: int, ticks: int, repeats: int, warmup: int) -> dict:
  """RL env steps/s of mjx_draco.env (forward task, zero residual), `ticks` control ticks' worth of RL
  steps per call (high: ticks / plan_every steps; low: at least 2 footsteps). ticks_per_s counts the
  simulated ticks (the low mode's masked control steps after the switch do not advance time)."""
  from brax.envs.wrappers import training as wrappers  # pylint: disable=import-outside-toplevel  (brax: env only)

  mode = "high" if stage == "env_high" else "low"
  env = su.make_env(mode, worlds=n)
  wrapped = wrappers.wrap(env, episode_length=env.episode_length, action_repeat=1)  # vmap + auto-reset
  n_rl = max(1, ticks // su.plan_every) if mode == "high" else max(2, ticks // 160)
  act = jnp.zeros((n, env.action_size), jnp.float32)

  def run(states):
    return jax.lax.scan(lambda st, _: (wrapped.step(st, act), None), states, None, length=n_rl)[0]

  states = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
  # At least one warm-up call: past the initial balance.
  t = timing.time_calls(jax.jit(run), states, repeats=repeats, warmup=max(warmup, 1), before_timed=_env_counters,
                        progress=True)
  after = _env_counters(t.carry)
  sim_ticks = (after["sim_time"] - t.before["sim_time"]) / su.dt / repeats
  return dict(status="ok", batch=n, rl_steps_per_call=n_rl, repeats=repeats, **timing_fields(t),
              rl_steps_per_s=n * n_rl / t.median_s, ticks_per_s=max(sim_ticks, 0.0) / t.median_s,
              finite=after["finite"], done_at_end=after["done"], loadavg_1min=timing.loadavg(), mode=mode)


def time_epochs(trainer, key, ts, env_state, repeats: int) -> timing.Timing:
  """The first epoch of a PPOLearner from (ts, env_state) (compilation and one epoch: Timing.compile_s), then
  `repeats` timed epochs; epoch i's key is `key` folded with i (one key per policy of a population)."""
  fold = jax.random.fold_in if trainer.pop == 1 else jax.vmap(jax.random.fold_in, in_axes=(0, None))

  def epoch(carry):  # (training state, env state, epoch count) -> the same after one epoch
    ts, st, i = carry
    ts, st, _ = trainer.epoch(ts, st, fold(key, i))
    return ts, st, i + 1

  return timing.time_calls(epoch, (ts, env_state, 0), repeats=repeats, warmup=0, progress=True)


def measure_ppo(su: Setup, n: int, repeats: int, devices: int = 1) -> dict:
  """PPO end to end (collection + learning) env steps/s of train.ppo's PPOLearner at n envs (forward, high mode, one
  update of n envs x the default unroll per epoch, the shipped minibatch size), data-parallel over `devices` local
  devices (n / devices envs each). The first epoch is the compile; each timed call is one more epoch."""
  # train.ppo's learner pulls in brax's PPO: imported only for this stage.
  from train import arguments, run_config  # pylint: disable=import-outside-toplevel
  from train import config as tconfig  # pylint: disable=import-outside-toplevel
  from train.trainer import PPOLearner  # pylint: disable=import-outside-toplevel

  unroll = tconfig.ppo_config().unroll_length
  steps = n * unroll * 8 * (repeats + 2)
  bs, nmb = arguments.adapt_batch(n, unroll, n * unroll * 8, devices)
  ppo = dataclasses.replace(tconfig.ppo_config(), num_envs=n, batch_size=bs, num_minibatches=nmb)
  # brax's defaults (the learner's env is su's): no probe envs, envs in phase, a learned std from PPOConfig's 0.1
  run = run_config.RunConfig(timesteps=steps, out="/tmp/mjx_draco_bench_ppo", epoch_updates=1, ckpt_every=1,
                             ppo=ppo, devices=devices, probe_envs=0, stagger=False)
  trainer = PPOLearner(run, env=su.make_env("high", worlds=n))
  key = jax.random.PRNGKey(0)
  t = time_epochs(trainer, key, trainer.replicate(trainer.init_state(key)), trainer.reset_envs(key), repeats)
  rate = trainer.steps_per_update / t.median_s
  rec = dict(status="ok", batch=n, samples_per_update=trainer.steps_per_update, unroll_length=unroll, batch_size=bs,
             num_minibatches=nmb, updates_per_batch=ppo.num_updates_per_batch, **timing_fields(t),
             rl_steps_per_s=rate, ticks_per_s=rate * su.plan_every, finite=n, loadavg_1min=timing.loadavg())
  if devices > 1:  # the one-device record keeps its fields
    rec["devices"] = devices
  return rec
