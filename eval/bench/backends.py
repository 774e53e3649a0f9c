"""MJX physics backends for this robot: MJX's JAX implementation (impl="jax", the default everywhere) and MuJoCo Warp
through MJX (impl="warp": `pip install warp-lang`, MJX carries its own copy of mujoco_warp), the same model and tick,
each against C MuJoCo, and each one's speed at --envs.

  python -m eval.bench.backends --out out/backends.json                      # GPU: jax and warp, 4096 envs
  python -m eval.bench.backends --envs 8 --repeats 1 --check-ticks 60        # CPU: the same, tiny (slow compile)

The law is eval.bench's physics stage: the joint PD that holds the nominal crouch (robot.pd_gains), one torque per
tick. Faithfulness (`check`): --check-envs initial states (the nominal crouch with its joints and base height
perturbed, so the feet land, the contacts make and break and the knee's joint equality is pulled apart and
restored) run --check-ticks ticks through C MuJoCo (float64) and through MJX; recorded against C MuJoCo's
trajectory from the same states:
  qpos error         base position [m] and actuated joint angles [rad], max over envs, at a few ticks and overall,
                     and the median over envs of each env's largest (a chaotic fall in one env weighs less);
  equality residual  the joint equalities' violation q1 - poly(q2) [rad] along each trajectory (the knee's
                     rolling-contact coupling), max over envs and ticks, and over the second half of the ticks
                     (settled: the initial violation pulled out), C MuJoCo's own beside each;
  contacts           C MuJoCo's collision run on each backend's states: the contact count's agreement with C's
                     trajectory (share of ticks and envs equal) and the deepest penetration [m], C's own beside it.
Speed (`speed`): eval.bench's stages (eval.bench.stages.measure, median of --repeats calls of --ticks ticks at
--envs) on each implementation: physics (the joint PD and mjx.step) and full (the controller, MPC + WBC, with
mjx.step, stepping in place: what the RL env adds to the physics), ticks/s and RL steps/s (5 ticks a step); with
--stages also env_high (the RL env itself, mjx_draco.env with physics=IMPL, through brax's vmap and auto-reset
wrappers) and ppo (one update of train.ppo's learner on that env).
The JSON: meta (card, date, versions), per impl: check, speed, status ("ok", "unavailable: why", "error").
"""

import argparse
import datetime
import json
import pathlib
import sys
import traceback

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from eval.bench import backends_report, stages
from eval.bench.variants import Setup, parse_variant
from mjx_draco import robot

IMPLS = ("jax", "warp")
REPORT_TICKS = (10, 50, 100, 200, 400)
PLAN_EVERY = 5  # control ticks per RL step (ControllerConfig.plan_every)
SPEED_STAGES = ("physics", "full", "env_high", "ppo")


def _err(msg):
  raise SystemExit(f"eval.bench.backends: error: {msg}")


def available(impl: str) -> str:
  """'' where the backend can run here, else why not (one line)."""
  if impl == "jax":
    return ""
  why = robot.warp_available()
  return f"unavailable: {why}" if why else ""


class Robot:
  """The model, its PD law (numpy and jax) and the perturbed initial states, built once."""

  def __init__(self, seed: int = 0):
    self.m = robot.load_model()
    self.idx = robot.make_index(self.m)
    self.q0 = robot.nominal_qpos(self.m)
    self.kp, self.kd = (np.asarray(g, np.float64) for g in robot.pd_gains(self.idx))
    self.rng = np.random.default_rng(seed)

  @property
  def eqs(self) -> list:
    """The joint equalities: (joint 1, joint 2, the polynomial's 5 coefficients) each."""
    m = self.m
    return [(int(m.eq_obj1id[i]), int(m.eq_obj2id[i]), np.array(m.eq_data[i, :5]))
            for i in range(m.neq) if m.eq_type[i] == mujoco.mjtEq.mjEQ_JOINT]

  def tau_np(self, qpos, qvel):
    i = self.idx
    tau = self.kp * (self.q0[i.act_qadr] - qpos[i.act_qadr]) - self.kd * qvel[i.act_dof]
    return np.clip(tau, i.ctrl_lo, i.ctrl_hi)

  def states(self, k: int):
    """k perturbed (qpos, qvel): joints +-0.05 rad (the knee's coupled pair independently, so the equality starts
    violated), the base lifted 0 to 3 cm, small velocities."""
    m = self.m
    qpos = np.repeat(self.q0[None], k, 0)
    qvel = np.zeros((k, m.nv))
    qpos[:, 7:] += self.rng.uniform(-0.05, 0.05, (k, m.nq - 7))
    qpos[:, 2] += self.rng.uniform(0.0, 0.03, k)
    qvel[:, 6:] = self.rng.uniform(-0.2, 0.2, (k, m.nv - 6))
    return qpos, qvel

  def eq_residual(self, qpos):
    """The joint equalities' violation [rad] (..., n_eq): MuJoCo's y - y0 - poly(x - x0), joint 1 y, joint 2 x, their
    references (qpos0)."""
    m, out = self.m, []
    for j1, j2, c in self.eqs:
      a1, a2 = m.jnt_qposadr[j1], m.jnt_qposadr[j2]
      x = qpos[..., a2] - m.qpos0[a2]
      out.append(qpos[..., a1] - m.qpos0[a1] - (c[0] + c[1] * x + c[2] * x ** 2 + c[3] * x ** 3 + c[4] * x ** 4))
    return np.stack(out, -1) if out else np.zeros(qpos.shape[:-1] + (0,))


def c_rollout(r: Robot, qpos, qvel, ticks: int) -> np.ndarray:
  """C MuJoCo (float64) from each state: qpos after every tick (k, ticks, nq)."""
  m, d = r.m, mujoco.MjData(r.m)
  out = np.zeros((len(qpos), ticks, m.nq))
  for e in range(len(qpos)):
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = qpos[e], qvel[e]
    for t in range(ticks):
      d.ctrl[:] = r.tau_np(d.qpos, d.qvel)
      mujoco.mj_step(m, d)
      out[e, t] = d.qpos
  return out


def _batch(r: Robot, impl: str, qpos, qvel):
  """The MJX model and the batched data of these states (robot.make_batch)."""
  mx = robot.put_model(r.m, impl)
  return mx, robot.make_batch(r.m, mx, qpos, qvel)


def _law(r: Robot):
  """The physics stage's law in JAX (robot.joint_pd towards the crouch), what tau_np computes in NumPy."""
  kp, kd, q_des = (jnp.asarray(x, jnp.float32) for x in (r.kp, r.kd, r.q0))
  return lambda d: robot.joint_pd(r.idx, d, q_des, kp, kd)


def mjx_rollout(r: Robot, impl: str, qpos, qvel, ticks: int) -> np.ndarray:
  """MJX (impl) from each state, vmapped: qpos after every tick (k, ticks, nq). One jitted tick per host call: on
  a GPU, MuJoCo Warp's qpos stacked as a lax.scan output came back as zeros at 32 envs (the carry was right)."""
  mx, d = _batch(r, impl, qpos, qvel)
  law = _law(r)
  tick = jax.jit(jax.vmap(lambda d: mjx.step(mx, d.replace(ctrl=law(d)))))
  out = []
  for _ in range(ticks):
    d = tick(d)
    out.append(np.asarray(d.qpos, np.float64))
  return np.stack(out, 1)


def contacts(r: Robot, qpos: np.ndarray):
  """C MuJoCo's collision on states (..., nq): (contact count, deepest penetration [m], >= 0) per state."""
  m, d = r.m, mujoco.MjData(r.m)
  flat = qpos.reshape(-1, m.nq)
  n, depth = np.zeros(len(flat), int), np.zeros(len(flat))
  for j, q in enumerate(flat):
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)
    n[j] = d.ncon
    depth[j] = max([0.0] + [-d.contact[c].dist for c in range(d.ncon)])
  return n.reshape(qpos.shape[:-1]), depth.reshape(qpos.shape[:-1])


def _eq_max(r: Robot, qpos) -> float:
  return float(np.abs(r.eq_residual(qpos)).max(initial=0.0))


def compare(r: Robot, ref: np.ndarray, got: np.ndarray, ref_contacts=None) -> dict:
  """Errors of a trajectory `got` against C MuJoCo's `ref` (k, ticks, nq) from the same states (the module's
  docstring: qpos error, equality residual, contacts)."""
  i = r.idx
  base_e = np.abs(got[..., :3] - ref[..., :3]).max(-1)  # (envs, ticks)
  joints_e = np.abs(got[..., i.act_qadr] - ref[..., i.act_qadr]).max(-1)
  base, joints = base_e.max(0), joints_e.max(0)  # per tick, max over envs
  at = {str(t): dict(base_m=float(base[t - 1]), joints_rad=float(joints[t - 1]))
        for t in REPORT_TICKS if t <= ref.shape[1]}
  n_ref, depth_ref = ref_contacts if ref_contacts is not None else contacts(r, ref)
  n_got, depth_got = contacts(r, got)
  return dict(
      qpos=dict(at=at, base_max_m=float(base.max()), joints_max_rad=float(joints.max()),
                base_median_m=float(np.median(base_e.max(1))), joints_median_rad=float(np.median(joints_e.max(1)))),
      equality=dict(max_rad=_eq_max(r, got), c_max_rad=_eq_max(r, ref),
                    settled_max_rad=_eq_max(r, got[:, ref.shape[1] // 2:]),
                    c_settled_max_rad=_eq_max(r, ref[:, ref.shape[1] // 2:])),
      contacts=dict(count_agree=float(np.mean(n_got == n_ref)), mean_count=float(n_got.mean()),
                    c_mean_count=float(n_ref.mean()), depth_max_m=float(depth_got.max()),
                    c_depth_max_m=float(depth_ref.max())),
      finite=bool(np.isfinite(got).all()))


def speed(su: Setup, stage: str, n: int, ticks: int, repeats: int) -> dict:
  """eval.bench's `stage` (physics: the joint PD and mjx.step; full: the controller, MPC + WBC, and mjx.step,
  stepping in place; env_high: the RL env through brax's wrappers, zero residual; ppo: one PPO update of train.ppo's
  learner) on the setup's implementation at n envs: its record (ticks/s, RL steps/s, standing, ...)."""
  if stage == "env_high":
    return stages.measure_env(su, stage, n, ticks, repeats, 1)
  if stage == "ppo":
    return stages.measure_ppo(su, n, repeats)
  return stages.measure(su, stage, n, ticks, repeats, 1, jax.default_backend() != "cpu")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--impls", default=",".join(IMPLS), help="comma-separated MJX implementations (default jax,warp)")
  p.add_argument("--envs", type=int, default=None, help="envs of the speed measurement (default 4096; 8 on a CPU)")
  p.add_argument("--ticks", type=int, default=50, help="ticks per timed call (default 50)")
  p.add_argument("--repeats", type=int, default=5, help="timed calls (default 5)")
  p.add_argument("--check-envs", type=int, default=8, help="perturbed initial states of the check (default 8)")
  p.add_argument("--check-ticks", type=int, default=400, help="ticks of the check (default 400: 0.7 s)")
  p.add_argument("--stages", default="physics,full",
                 help="eval.bench stages to time on each implementation (physics, full, env_high, ppo; default "
                      "physics,full)")
  p.add_argument("--variant", default="default",
                 help="the controller of the full, env_high and ppo stages, in eval.bench's variant language (e.g. "
                      "default+delayed_sensing=true; default: default)")
  p.add_argument("--no-speed", action="store_true", help="only the check against C MuJoCo")
  p.add_argument("--out", default=None, help="JSON file to write")
  args = p.parse_args(argv)
  args.impl_list = [s.strip() for s in args.impls.split(",") if s.strip()]
  args.stage_list = [s.strip() for s in args.stages.split(",") if s.strip()]
  if not args.stage_list or any(s not in SPEED_STAGES for s in args.stage_list):
    _err(f"--stages: choose from {', '.join(SPEED_STAGES)}, got {args.stages!r}")
  if args.ticks % PLAN_EVERY:
    _err(f"--ticks must be a multiple of {PLAN_EVERY} (the full stage's control step), got {args.ticks}")
  bad = [s for s in args.impl_list if s not in IMPLS]
  if bad or not args.impl_list:
    _err(f"--impls: unknown {bad} (choose from {', '.join(IMPLS)})")
  for name in ("ticks", "repeats", "check_envs", "check_ticks"):
    if getattr(args, name) < 1:
      _err(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
  parse_variant(args.variant)  # a bad token: one line, before any work
  if args.envs is not None and args.envs < 1:
    _err(f"--envs must be >= 1, got {args.envs}")
  if args.out:
    from mjx_draco.config import make_out  # pylint: disable=import-outside-toplevel

    make_out(pathlib.Path(args.out).parent, _err)
  return args


def main(argv=None) -> int:
  args = parse_args(argv)
  n = args.envs if args.envs is not None else (8 if jax.default_backend() == "cpu" else 4096)
  dev = jax.devices()[0]
  now = datetime.datetime.now(datetime.timezone.utc)
  res = dict(meta=dict(device_kind=dev.device_kind, backend=jax.default_backend(), jax_version=jax.__version__,
                       mujoco_version=mujoco.__version__, date=now.strftime("%Y-%m-%d"),
                       time_utc=now.strftime("%Y-%m-%dT%H:%M:%SZ"), args={k: v for k, v in vars(args).items()
                                                                         if not k.endswith("_list")}), impls={})
  r = Robot()
  qpos, qvel = r.states(args.check_envs)
  print(f"backends on {dev.device_kind} ({jax.default_backend()}): C MuJoCo reference, {args.check_envs} states x "
        f"{args.check_ticks} ticks", flush=True)
  ref = c_rollout(r, qpos, qvel, args.check_ticks)
  ref_contacts = contacts(r, ref)

  def write():
    if args.out:
      pathlib.Path(args.out).write_text(json.dumps(res, indent=1) + "\n")

  for impl in args.impl_list:
    why = available(impl)
    if why:
      res["impls"][impl] = dict(status=why)
      print(f"  {impl}: {why}", flush=True)
      write()
      continue
    rec = res["impls"][impl] = dict(status="ok")
    try:
      print(f"  {impl}: check ...", end="", flush=True)
      rec["check"] = compare(r, ref, mjx_rollout(r, impl, qpos, qvel, args.check_ticks), ref_contacts)
      c = rec["check"]
      print(f" base {c['qpos']['base_max_m']:.2e} m, joints {c['qpos']['joints_max_rad']:.2e} rad, equality "
            f"{c['equality']['max_rad']:.2e} (C {c['equality']['c_max_rad']:.2e}) rad, contacts agree "
            f"{c['contacts']['count_agree']:.2f}", flush=True)
      write()
      su = None if args.no_speed else Setup((0.0, 0.0, 0.0), args.variant, impl=impl)  # stepping in place, built once
      for stage in [] if args.no_speed else args.stage_list:
        print(f"  {impl}: {stage} at {n} envs ...", end="", flush=True)
        rec.setdefault("speed", {})[stage] = s = speed(su, stage, n, args.ticks, args.repeats)
        print(f" {s['rl_steps_per_s'] / 1e3:.1f} k RL steps/s, {backends_report.alive(s)} of {n}", flush=True)
        write()
    except Exception as e:  # noqa: BLE001  (one backend failing must not lose the other's record)
      rec.update(status="error", message=str(e)[:500], traceback=traceback.format_exc()[-2000:])
      print(f" error: {str(e)[:200]}", flush=True)
    write()
  if args.out:
    print(f"wrote {args.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
