"""The RL env: shapes and finiteness, reward terms vs a NumPy re-computation, termination, re-draw on
brax's auto-reset, zero residual == the MPC-only controller.
(The end-to-end gradient checks are in test_gradients.py, a file of their own so that the two CI
workers can take them and this file at the same time.)"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as wrappers

from mjx_draco import alip, controller, robot, tasks
from mjx_draco import env as env_mod

POS = ("alive", "lx", "ly", "yaw", "lx_sym", "lx_sw", "ly_sw", "smooth")
NEG = ("z_h", "roll_pitch", "res_xy", "res_yaw")


def _rollout(env, n_envs, n_steps, episode_length, seed=0, action_fn=None):
  """brax-wrapped (vmap + episode + auto-reset) rollout; returns the list of states."""
  w = wrappers.wrap(env, episode_length=episode_length, action_repeat=1)
  reset, step = jax.jit(w.reset), jax.jit(w.step)
  st = reset(jax.random.split(jax.random.PRNGKey(seed), n_envs))
  out = [st]
  key = jax.random.PRNGKey(seed + 1)
  for i in range(n_steps):
    key, k = jax.random.split(key)
    a = jax.random.uniform(k, (n_envs, 3), minval=-1.0, maxval=1.0) if action_fn is None else action_fn(i)
    st = step(st, a)
    out.append(st)
  _rollout.step = step  # the compiled step, for tests that continue from these states
  return out


def test_make_errors():
  with pytest.raises(ValueError, match="unknown task"):
    env_mod.make("flying")
  with pytest.raises(ValueError, match="unknown mode"):
    env_mod.make("forward", mode="medium")
  with pytest.raises(ValueError, match="unknown env override"):
    env_mod.make("forward", z_minn=0.3)
  with pytest.raises(ValueError, match="residual_law takes K,B"):
    env_mod.make("forward", residual_law=(0.1,))
  with pytest.raises(ValueError, match="finite K, B, A"):
    env_mod.make("forward", residual_law=(0.0, float("inf")))


def test_scripted_law_against_numpy():
  """The scripted law (train.ppo --residual-law) in action units against the formula written in NumPy, on random
  observations: gated feed-forward, feedback on the speed error, clip at one action unit, zero law exactly 0."""
  rng = np.random.default_rng(3)
  lay = env_mod.HIGH_OBS
  i_ly, i_des, mzh, scale = lay.index("L_y"), lay.index("Ly_des"), 33.0, 0.05
  obs = rng.normal(0.0, 40.0, (200, len(lay))).astype(np.float32)  # speeds of about +-1.2 m/s
  clipped = []
  for law in ((0.03, 0.0, 0.05, 0.45), (0.0, 0.01), (-0.2, 0.02, 0.1)):
    full = env_mod.law_params(law)
    got = np.asarray(jax.vmap(lambda o: env_mod.law_action(o, jnp.asarray(full), i_ly, i_des, mzh, scale))(obs))
    k, b = law[:2]
    a = law[2] if len(law) > 2 else 0.0
    v_cmd, v = obs[:, i_des] / mzh, obs[:, i_ly] / mzh
    gate = v_cmd >= (law[3] if len(law) > 3 else -np.inf)
    want = np.clip((b + np.where(gate, a * v_cmd, 0.0) + k * (v - v_cmd)) / scale, -1.0, 1.0)
    np.testing.assert_allclose(got[:, 0], want, atol=2e-6)
    assert (got[:, 1:] == 0.0).all()
    clipped.append(np.mean(np.abs(got[:, 0]) == 1.0))
  assert 0.0 < max(clipped) < 1.0 and min(clipped) == 0.0  # some laws reach the action bound, not all
  zero = np.asarray(jax.vmap(lambda o: env_mod.law_action(o, jnp.asarray(env_mod.law_params(())), i_ly, i_des, mzh,
                                                           scale))(obs))
  assert (zero == 0.0).all()


def test_residual_penalties_see_the_law_as_configured():
  """--reward res_on_law: with 1 (the default) the residual penalties see the residual the controller gets, the law's
  part included; with 0 only the policy's correction, so a zero action on top of the law costs nothing."""
  law, comps = (0.0, 0.0, 0.05, 0.45), ("x",)
  full, own = (env_mod.make("forward", residual_law=law, action_components=comps, res_on_law=r) for r in (1.0, 0.0))
  lay = full.obs_layout
  obs = np.zeros(len(lay), np.float32)
  obs[lay.index("Ly_des")] = obs[lay.index("L_y")] = 0.9 * full.ap.mzh  # +0.9 m/s: the law gives 0.045 m = 0.9
  for action, law_part in (([0.0, 0.7, -0.4], 0.9), ([0.3, 0.0, 0.0], 0.7)):  # the second clipped at 1.0
    res = full.residual(jnp.asarray(action), jnp.asarray(obs))
    np.testing.assert_allclose(np.asarray(res), [min(action[0] + 0.9, 1.0), 0.0, 0.0], atol=1e-6)
    assert np.array_equal(np.asarray(full.penalized_residual(jnp.asarray(action), res)), np.asarray(res))
    got = np.asarray(own.penalized_residual(jnp.asarray(action), res))
    np.testing.assert_allclose(got, [action[0], 0.0, 0.0], atol=1e-6)  # y and yaw are masked off, the law is not seen
    assert abs(float(res[0]) - got[0] - law_part) < 1e-6


@pytest.fixture(scope="module")
def reward_env():
  """A forward env whose every reward term counts (the symmetric-L_x term on, a first-power xy penalty)."""
  return env_mod.make("forward", w_lx_sym=0.7, p_res_xy=1.0, w_res_xy=2.0, p_res_yaw=1.5)


def test_reward_terms_vs_numpy(reward_env):
  """Every reward term of random measurements (switch or not, the residual used or not) against docs/REFERENCE.md
  §6.4 written in NumPy here: the end-of-step kernels only at a switch, the intra-step ones only without, the
  residual penalties always (times `used`)."""
  env = reward_env
  rc, ap = env.rew, env.ap
  mzh, main, n = ap.mzh, alip.lx_main(ap), 256
  rng = np.random.default_rng(8)
  cmd = rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32)
  ly_des, lx_off = mzh * cmd[:, 0], -mzh * cmd[:, 1]
  sigma = rng.choice([-1.0, 1.0], n).astype(np.float32)
  lx = lx_off - sigma * main + mzh * rng.normal(0, 1.5 * rc.s_lx, n)
  lx_prev = 2 * lx_off - lx + mzh * rng.normal(0, 2 * rc.s_lx_sym, n)
  ly = ly_des + mzh * rng.normal(0, 1.5 * rc.s_ly_sw, n)
  z_c = ap.z_h + rng.normal(0, 0.05, n)
  alpha = np.stack([rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), z_c, lx, ly, rng.normal(0, 1, n)], -1)
  yaw_old = rng.uniform(-3, 3, n)
  yaw_world = yaw_old + rng.normal(0, 1.5 * rc.s_yaw, n) + 2 * np.pi * rng.integers(-1, 2, n)  # wrapped
  torso = rng.normal(0, 0.1, (n, 3))
  act = rng.normal(0, 0.05, (n, 3))
  a_prev = act + rng.normal(0, 1.5 * rc.s_pi * env.dt_plan / np.sqrt(3), (n, 3))
  res = rng.uniform(-1, 1, (n, 3))
  used = rng.choice([0.0, 1.0], n)
  switched = rng.random(n) < 0.5
  f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
  meas = dict(alpha=f32(alpha), yaw_world=f32(yaw_world), torso=f32(torso), act=f32(act))
  got = jax.jit(jax.vmap(env.reward_terms))(meas, f32(cmd), f32(sigma), f32(yaw_old), jnp.asarray(switched),
                                            f32(a_prev), f32(lx_prev), f32(res), f32(used))
  got = {k: np.asarray(v, np.float64) for k, v in got.items()}
  assert set(got) == set(tasks.TERMS)
  ker = lambda w, e, s: w * np.exp(-(e / s) ** 2)  # noqa: E731
  dyaw = (yaw_world - yaw_old + np.pi) % (2 * np.pi) - np.pi
  end = dict(alive=np.full(n, rc.alive), lx=ker(rc.w_lx, (lx - (lx_off - sigma * main)) / mzh, rc.s_lx),
             ly=ker(rc.w_ly, (ly - ly_des) / mzh, rc.s_ly), yaw=ker(rc.w_yaw, dyaw, rc.s_yaw),
             z_h=-rc.w_zh * np.abs(z_c - ap.z_h), roll_pitch=-rc.w_rp * (torso[:, 0] ** 2 + torso[:, 1] ** 2),
             lx_sym=ker(rc.w_lx_sym, (lx + lx_prev - 2 * lx_off) / mzh, rc.s_lx_sym))
  e_lx = np.maximum(0.0, np.abs(lx - lx_off) - main) / mzh
  sw = dict(lx_sw=rc.w_lx_sw * np.exp(-e_lx / rc.s_lx_sw), ly_sw=ker(rc.w_ly_sw, (ly - ly_des) / mzh, rc.s_ly_sw),
            smooth=ker(rc.w_pi, np.linalg.norm(act - a_prev, axis=1) / env.dt_plan, rc.s_pi))
  scale = env.residual_scale
  step = dict(res_xy=-rc.w_res_xy * np.linalg.norm(res[:, :2] * scale[:2], axis=1) ** rc.p_res_xy * used,
              res_yaw=-rc.w_res_yaw * np.abs(res[:, 2] * scale[2]) ** rc.p_res_yaw * used)
  want = {**{k: np.where(switched, v, 0.0) for k, v in end.items()}, **{k: np.where(switched, 0.0, v)
                                                                         for k, v in sw.items()}, **step}
  for k in tasks.TERMS:
    np.testing.assert_allclose(got[k], want[k], rtol=2e-3, atol=1e-6 * max(1e-3, np.abs(want[k]).max()), err_msg=k)
    live = want[k][want[k] != 0.0]
    assert live.size > 20 and (k == "alive" or live.std() > 0.05 * np.abs(live).max()), k  # the check has teeth
  assert e_lx.min() == 0.0 and (e_lx > 0).mean() > 0.2


def test_observation_is_the_layout(reward_env):
  """The observation puts each measurement where obs_layout names it (high mode; low mode drops T_r and the
  previous action)."""
  vals = {k: jnp.asarray(v, jnp.float32) for k, v in dict(
      sigma=-1.0, t_r=0.125, alpha=[1, 2, 3, 4, 5, 6], torso=[7, 8, 9], swing=[10, 11, 12], w=[13, 14, 15],
      beta=[16, 17, 18], act=[19, 20, 21]).items()}
  names = {"sigma": -1.0, "T_r": 0.125, "Lx_offset": 16, "Ly_des": 17, "gamma_des": 18, "prev_u_x": 19,
           "prev_u_y": 20, "prev_yaw": 21}
  names.update(zip(["x_c", "y_c", "z_c", "L_x", "L_y", "L_z"], range(1, 7)))
  names.update(zip(["torso_roll", "torso_pitch", "torso_yaw", "swing_roll", "swing_pitch", "swing_yaw", "torso_wx",
                    "torso_wy", "torso_wz"], range(7, 16)))
  obs = np.asarray(reward_env.observation(vals))
  assert [obs[i] for i in range(len(obs))] == [names[k] for k in env_mod.HIGH_OBS]
  low = env_mod.DracoEnv.observation(type("Low", (), dict(high=False))(), vals)
  assert np.asarray(low).tolist() == [names[k] for k in env_mod.LOW_OBS]


@pytest.mark.slow
@pytest.mark.parametrize("mode", tasks.MODES)
def test_reset_every_task(mode):
  for name, task in tasks.TASKS.items():
    if task.prior != "mpc" and "prior" not in controller.Controller.control_step.__code__.co_varnames:
      with pytest.raises(NotImplementedError):
        env_mod.make(name, mode=mode)
      continue
    env = env_mod.make(name, mode=mode, cmd_onset=(0.0, 0.0))  # the command from the first step
    st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 16))
    assert st.obs.shape == (16, env.observation_size) == (16, 23 if mode == "high" else 19)
    assert len(env.obs_layout) == env.observation_size
    assert np.isfinite(np.asarray(st.obs)).all()
    cmd = np.asarray(st.info["cmd"])
    for j, rng in enumerate((task.vx, task.vy, task.yaw_rate)):
      assert (cmd[:, j] >= rng[0] - 1e-6).all() and (cmd[:, j] <= rng[1] + 1e-6).all()
      if rng[1] > rng[0]:
        assert cmd[:, j].std() > 0.1 * (rng[1] - rng[0]) / 4  # drawn, not constant
    pitch = np.asarray(st.info["pitch"])
    assert (np.abs(pitch) <= math.radians(task.slope_deg) + 1e-6).all()
    assert (pitch.std() > 0) == (task.slope_deg > 0)
    assert np.isfinite(np.asarray(st.info["push_t0"])).all() == task.push
    assert set(st.metrics) == set(env.metric_names)
    # beta in the observation is the drawn command
    lay = env.obs_layout
    ap = alip.AlipParams()
    np.testing.assert_allclose(np.asarray(st.obs)[:, lay.index("Ly_des")], ap.mzh * cmd[:, 0], rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_command_levels_onset_and_initial_perturbation():
  """The forward task's draws: one of 11 speeds (the authors' L_y^des set, 5 kg m^2/s apart), zero until
  the onset; every episode starts from its own perturbed state, within the task's bounds."""
  task = tasks.TASKS["forward"]
  assert task.cmd_levels == 11 and task.vx == (-0.925, 0.925) and task.cmd_change is None
  env = env_mod.make("forward")
  keys = jax.random.split(jax.random.PRNGKey(5), 64)
  st = jax.vmap(env.reset)(keys)
  t_on = np.asarray(st.info["cmd_t"])
  assert ((t_on > 0.0) & (t_on <= 1.0)).all() and t_on.std() > 0.2
  assert (np.asarray(st.info["cmd"]) == 0.0).all()
  cmd = np.asarray(jax.vmap(env._draw_cmd, in_axes=(0, None))(keys, env.spec()))[:, 0]
  ly = cmd * env.ap.mzh  # kg m^2 / s
  np.testing.assert_allclose(ly, np.round(ly / 5.0) * 5.0, atol=0.02)  # 0.925 m/s = 24.99 kg m^2/s
  assert len(np.unique(np.round(ly))) >= 9 and abs(ly).max() == pytest.approx(25.0, abs=0.05)
  d, d0 = st.pipeline_state, env.d0
  dv = np.asarray(d.qvel)[:, :2] - np.asarray(d0.qvel)[:2]
  assert (np.abs(dv) <= 0.1 + 1e-6).all() and dv.std() > 0.03
  assert (np.abs(np.asarray(d.qvel)[:, 5]) <= 0.1 + 1e-6).all()
  adr = env.idx.upper_qadr
  dq = np.asarray(d.qpos)[:, adr] - np.asarray(d0.qpos)[adr]
  assert (np.abs(dq) <= 0.1 + 1e-6).all() and dq.std() > 0.03
  legs = np.setdiff1d(np.arange(7, env.m.nq), adr)
  np.testing.assert_array_equal(np.asarray(d.qpos)[:, legs],
                                np.broadcast_to(np.asarray(d0.qpos)[legs], (64, len(legs))))
  calm = env_mod.make("forward", **tasks.NO_PERTURB)
  st0 = jax.vmap(calm.reset)(keys)
  np.testing.assert_array_equal(np.asarray(st0.pipeline_state.qvel), np.zeros((64, env.m.nv)))


def test_tilted_command_draws_follow_their_density():
  """--cmd-tilt k: a level's probability (the forward task's 11) and a uniform draw's density grow as exp(k |x|),
  checked against scipy (a chi-square test of the level counts, a KS test of |x| against the density integrated by
  quad) and symmetric in sign; k = 0 draws what the untilted draw drew, key for key."""
  from scipy import integrate, stats

  draw = jax.jit(jax.vmap(lambda key, spec: env_mod.DracoEnv._draw_cmd(None, key, spec), in_axes=(0, None)))
  keys = jax.random.split(jax.random.PRNGKey(11), 20000)
  f32 = jnp.float32

  def spec(levels, tilt):
    return dict(lo=jnp.array([-0.925, -0.5, -1.0], f32), hi=jnp.array([0.925, 0.5, 1.0], f32),
                levels=jnp.int32(levels), tilt=f32(tilt))

  k = 2.0
  x = np.asarray(draw(keys, spec(11, k)))[:, 0] / 0.925
  idx = np.round((x + 1.0) * 5.0).astype(int)
  np.testing.assert_allclose(x, idx / 5.0 - 1.0, atol=1e-5)  # on the levels
  counts = np.bincount(idx, minlength=11)
  p = np.exp(k * np.abs(np.linspace(-1.0, 1.0, 11)))
  p /= p.sum()
  assert counts[10] / len(x) == pytest.approx(0.186, abs=0.01)  # +0.925 m/s: about twice the even 1/11
  assert stats.chisquare(counts, p * len(x)).pvalue > 1e-3
  assert stats.chisquare(counts, np.full(11, len(x) / 11)).pvalue < 1e-20  # and not the even draw

  u = np.asarray(draw(keys, spec(0, k)))
  r = np.abs(u[:, 1]) / 0.5
  z = integrate.quad(lambda t: math.exp(k * t), 0.0, 1.0)[0]
  cdf = np.vectorize(lambda v: integrate.quad(lambda t: math.exp(k * t), 0.0, min(max(v, 0.0), 1.0))[0] / z)
  assert stats.kstest(r, cdf).pvalue > 1e-3
  assert stats.kstest(r, "uniform").pvalue < 1e-20
  assert abs((u[:, 2] > 0).mean() - 0.5) < 0.02 and (abs(u).max(axis=0) <= np.array([0.925, 0.5, 1.0]) + 1e-6).all()

  for levels in (0, 11):  # k = 0 is the untilted draw: uniform, or a level picked evenly
    even = np.asarray(draw(keys[:2000], spec(levels, 0.0)))

    def untilted(key, levels=levels):
      k_u, k_l = jax.random.split(key)
      return jax.random.randint(k_l, (3,), 0, 11) / 10.0 if levels else jax.random.uniform(k_u, (3,), jnp.float32)

    frac = np.asarray(jax.vmap(untilted)(keys[:2000]))
    np.testing.assert_allclose(even, np.array([-0.925, -0.5, -1.0]) + frac * np.array([1.85, 1.0, 2.0]), atol=1e-6)


def test_push_draws():
  """The push task's schedule [A 6.5]: the next push 1-3 s after the last, short (350 N, 17.5 ms) or long (35 N,
  1 s), along +-x or +-y, at a swing phase uniform in [0, 0.9) T_s; none without pushes."""
  env = env_mod.make("push")
  keys = jax.random.split(jax.random.PRNGKey(6), 512)
  draw = jax.jit(jax.vmap(env._draw_push, in_axes=(0, None, None)))
  p = {k: np.asarray(v) for k, v in draw(keys, jnp.float32(2.0), env.spec()).items()}
  gap = p["push_t0"] - 2.0
  assert gap.min() >= 1.0 - 1e-6 and gap.max() <= 3.0 + 1e-6 and gap.std() > 0.4
  assert p["push_ph"].min() >= 0.0 and 0.85 < p["push_ph"].max() <= 0.9
  f = np.linalg.norm(p["push_f"], axis=1)
  long = np.isclose(f, 35.0)
  assert (long | np.isclose(f, 350.0)).all() and 0.4 < long.mean() < 0.6
  np.testing.assert_allclose(p["push_dur"], np.where(long, 1.0, 0.0175), rtol=1e-6)
  axis = np.round(np.arctan2(p["push_f"][:, 1], p["push_f"][:, 0]) / (np.pi / 2)) % 4
  assert np.isclose(p["push_f"][:, 2], 0.0).all() and sorted(np.unique(axis)) == [0, 1, 2, 3]
  assert np.isinf(p["push_go"]).all()
  calm = {k: np.asarray(v) for k, v in draw(keys, jnp.float32(2.0), dict(env.spec(), push=jnp.float32(0.0))).items()}
  assert np.isinf(calm["push_t0"]).all() and (calm["push_f"] == 0).all()


def test_terminated_set():
  env = env_mod.make("forward")
  t = lambda z, f=True: bool(env.terminated(jnp.float32(z), jnp.array(f)))  # noqa: E731
  assert not t(0.69) and t(0.40) and t(1.05) and t(0.69, False)


def test_termination_bounds_are_inclusive(reward_env):
  """The CoM height may reach z_min and z_max exactly; a hair beyond either ends the episode, and so does a
  non-finite state at any height; the env's own bounds come from its config."""
  f32 = np.float32
  fallen = lambda z, fin=True, lo=0.45, hi=1.0: bool(env_mod.fallen(jnp.float32(z), jnp.array(fin), lo, hi))  # noqa
  assert not fallen(0.45) and not fallen(1.0) and not fallen(0.7)
  assert fallen(np.nextafter(f32(0.45), f32(0))) and fallen(np.nextafter(f32(1.0), f32(2))) and fallen(0.7, False)
  assert fallen(0.49, lo=0.5) and not fallen(0.49) and fallen(0.95, hi=0.9)
  t = lambda z, fin=True: bool(reward_env.terminated(jnp.float32(z), jnp.array(fin)))  # noqa: E731
  assert (env_mod.Z_MIN, env_mod.Z_MAX) == (0.45, 1.0)
  assert not t(0.45) and not t(1.0) and t(0.449) and t(1.001) and t(0.7, False)


def test_push_force_covers_exactly_its_ticks():
  """push_xfrc on float32 tick times (accumulated as MJX does): the force acts on the torso (3 force components,
  no torque) from the tick at `start` through the last one before `start + duration`: exactly duration / dt ticks,
  none dropped or added by rounding; every other body and the torque stay zero."""
  dt = 0.00175
  times = np.cumsum(np.full(400, dt, np.float32), dtype=np.float32)  # tick k at (k + 1) dt, rounded as it sums
  force = np.array([35.0, -20.0, 5.0], np.float32)
  xfrc = jnp.ones((6, 6))  # the previous value is not kept
  for k0, n in ((57, 40), (120, 11), (300, 1)):
    start, dur = (k0 + 1) * dt, n * dt
    on = np.array([np.asarray(env_mod.push_xfrc(xfrc, 2, jnp.float32(t), start, dur, jnp.asarray(force)))
                   for t in times[k0 - 3:k0 + n + 3]])
    active = np.abs(on).sum(axis=(1, 2)) > 0
    np.testing.assert_array_equal(active, [3 <= i < 3 + n for i in range(n + 6)])
    np.testing.assert_array_equal(on[active][:, 2, :3], np.broadcast_to(force, (n, 3)))
    assert (on[active][:, 2, 3:] == 0).all() and (np.delete(on, 2, axis=1) == 0).all()


def test_residual_clips_masks_and_adds_the_law(reward_env):
  """The residual the controller gets: the action clipped to [-1, 1] on the masked components, the law's part added,
  clipped again."""
  env = reward_env
  obs = jnp.zeros(env.observation_size)
  acts = np.array([[2.0, -3.0, 0.5], [-1.5, 0.99, -0.2], [0.3, 1.0, -1.0]], np.float32)
  got = np.array([np.asarray(env.residual(jnp.asarray(a), obs)) for a in acts])
  np.testing.assert_array_equal(got, np.clip(acts, -1.0, 1.0))
  mask = jnp.asarray([1.0, 0.0, 1.0])
  law = jnp.asarray(env_mod.law_params((0.0, 0.02)))  # dx = +2 cm = 0.4 action units
  got = np.array([np.asarray(env.residual(jnp.asarray(a), obs, law, mask)) for a in acts])
  want = np.clip(np.clip(acts, -1.0, 1.0) * [1.0, 0.0, 1.0] + [0.4, 0.0, 0.0], -1.0, 1.0)
  np.testing.assert_allclose(got, want, atol=1e-6)


def test_an_action_past_the_bound_steps_where_the_bound_does(reward_env):
  """The residual's one bound (controller.clip_residual, +-1 action unit): an action far outside it puts the footstep
  exactly where the action at the bound does, through env.residual and the controller's plan (the path of env.step),
  without and with a scripted law; the bound moves the MPC footstep by the residual scale (5 cm, 5 cm, 0.05 rad)."""
  env = reward_env
  ctrl, mx, d = env.ctrl, env.mx, env.d0
  s = ctrl.init(mx, d, stance0=1.0)._replace(walking=jnp.array(True), t_step=jnp.float32(0.1))
  cmd = jnp.array([0.3, 0.0, 0.0], jnp.float32)
  obs = env.observation(env.measure(mx, d, s, cmd))

  @jax.jit
  def plan(action, law):
    return ctrl.plan(mx, d, s, controller.Command(cmd[0], cmd[1], cmd[2]),
                     env.residual(action, obs, law, jnp.ones(3, jnp.float32)))

  zero_law = jnp.asarray(env_mod.law_params(()))
  law = jnp.asarray(env_mod.law_params((0.0, 0.02)))  # dx = +2 cm = +0.4 action units
  base = plan(jnp.zeros(3), zero_law)
  for lw, shift in ((zero_law, 0.0), (law, 0.4)):
    for bound in ([1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [1.0, -1.0, 1.0]):
      at = plan(jnp.asarray(bound), lw)
      far = plan(40.0 * jnp.asarray(bound), lw)
      for field in ("target", "target_yaw", "action"):
        np.testing.assert_array_equal(np.asarray(getattr(far, field)), np.asarray(getattr(at, field)), err_msg=field)
      # the footstep moved by the residual scale times the bounded residual (the law's part added before the bound)
      res = np.clip(np.array(bound) + [shift, 0.0, 0.0], -1.0, 1.0)
      np.testing.assert_allclose(np.asarray(at.action - base.action), 0.05 * res, atol=2e-6)


_HF = {}  # the compiled wrapped step and the last batch state of hf_walk
HF_EPISODE = 60  # the HF tests share one compiled program: 2 envs, this episode length, brax's wrappers


@pytest.fixture(scope="module")
def hf_walk():
  """Forward at 0.3 m/s, right stance, zero residual (env 0 of a brax-wrapped batch of 2), and the plain
  controller's rollout from the same start."""
  env = env_mod.make("forward", vx=(0.3, 0.3), cmd_change=None, stance="right", **tasks.NO_PERTURB)
  n = 52
  batch = _rollout(env, 2, n, HF_EPISODE, action_fn=lambda i: jnp.zeros((2, 3)))
  _HF.update(step=_rollout.step, last=batch[-1])
  states = [jax.tree_util.tree_map(lambda x: x[0], st) for st in batch]
  m, mx, ctrl = env.m, env.mx, env.ctrl
  cmd = controller.Command(jnp.float32(0.3), jnp.float32(0.0), jnp.float32(0.0))

  # The plain controller, batched like the env (2 envs, the floor quaternion and a zero torso force as
  # per-env inputs), so that float rounding is the same and "exactly" can mean bit for bit.
  def run(d, s):
    mx_e = mx.replace(geom_quat=mx.geom_quat.at[env.floor_id].set(jnp.array([1.0, 0.0, 0.0, 0.0])))

    def body(c, _):
      d, s = c
      d, s, _ = ctrl.control_step(mx_e, d, s, cmd, xfrc_applied=jnp.zeros_like(d.xfrc_applied))
      return (d, s), (d.qpos, s.stance)
    return jax.lax.scan(body, (d, s), None, length=n)

  d0 = env.d0  # the env's flat-floor initial state (its table entry at pitch 0)
  np.testing.assert_allclose(np.asarray(d0.qpos), robot.nominal_qpos(m), atol=1e-6)
  s0 = ctrl.init(mx, d0, stance0=1.0)
  two = lambda x: jnp.stack([x, x])  # noqa: E731
  _, (qpos, stance) = jax.jit(jax.vmap(run))(jax.tree_util.tree_map(two, d0), jax.tree_util.tree_map(two, s0))
  return env, states, np.asarray(qpos[0]), np.asarray(stance[0])


@pytest.mark.slow
def test_zero_residual_is_the_mpc_controller(hf_walk):
  env, states, qpos, stance = hf_walk
  q_env = np.stack([np.asarray(s.pipeline_state.qpos) for s in states[1:]])
  st_env = np.array([float(s.info["ctrl"].stance) for s in states[1:]])
  assert (st_env == stance).all()
  assert int(states[-1].info["ctrl"].step_count) >= 1  # it walked (a switch happened)
  np.testing.assert_array_equal(q_env, qpos)


@pytest.mark.slow
def test_turning_previous_action_yaw_is_relative_to_the_step_start():
  """Turning at 1 rad/s with zero residual: the footstep the swing follows is turned by the MPC's per-step yaw
  gamma = yaw_rate T_s, so the observed previous-action yaw, measured from the step's start heading yaw0,
  reads gamma (from the MPC frame, already turned by gamma, it would read about 0)."""
  env = env_mod.make("forward", vx=(0.0, 0.0), yaw_rate=(1.0, 1.0), cmd_change=None, stance="right",
                     **tasks.NO_PERTURB)  # forward's reward constants: the HF tests' compiled program
  states = _rollout(env, 2, 40, HF_EPISODE, action_fn=lambda i: jnp.zeros((2, 3)))
  i_yaw = env.obs_layout.index("prev_yaw")
  gamma = 1.0 * env.ctrl.cfg.t_s
  planned = [s for s in states[20:] if bool(np.asarray(s.info["ctrl"].planned)[0])]
  assert len(planned) >= 5
  for s in planned:
    np.testing.assert_allclose(float(np.asarray(s.obs)[0, i_yaw]), gamma, atol=0.02)


def test_action_components_errors():
  for bad in ((), ("x", "x"), ("x", "z")):
    with pytest.raises(ValueError, match="action components must be distinct names from x,y,yaw"):
      env_mod.make("forward", action_components=bad)


@pytest.mark.slow
def test_action_components_keep_only_the_named_residual():
  """With action_components ("x",) (train.ppo --components x) the lateral and heading outputs of a policy change
  nothing: 40 HF steps at +0.6 m/s on the gated law with random y / yaw actions walk bit for bit as with those
  set to zero, while the env acting on all three (the default) walks elsewhere under the same actions. The
  exported config rebuilds the mask. The mask travels in the state's spec: the HF tests' compiled program."""
  kw = dict(vx=(0.6, 0.6), cmd_change=None, stance="right", residual_law=(0.0, 0.0, 0.05, 0.45), **tasks.NO_PERTURB)
  env_x = env_mod.make("forward", action_components=("x",), **kw)
  env_all = env_mod.make("forward", **kw)
  yaw = jax.random.uniform(jax.random.PRNGKey(2), (40, 2, 2), minval=-1.0, maxval=1.0)
  noisy = lambda i: jnp.concatenate([jnp.full((2, 1), 0.4), yaw[i]], axis=1)  # noqa: E731
  clean = lambda i: jnp.concatenate([jnp.full((2, 1), 0.4), jnp.zeros((2, 2))], axis=1)  # noqa: E731
  q = {name: np.stack([np.asarray(s.pipeline_state.qpos) for s in _rollout(e, 2, 40, HF_EPISODE, action_fn=fn)])
       for name, e, fn in (("x noisy", env_x, noisy), ("x clean", env_x, clean), ("all noisy", env_all, noisy))}
  np.testing.assert_array_equal(q["x noisy"], q["x clean"])
  assert np.abs(q["all noisy"] - q["x clean"]).max() > 1e-3  # the y / yaw actions do move the default env
  again = env_mod.make("forward", **env_mod.dynamics_overrides(env_x.config_dict()))
  assert again.cfg.action_components == ("x",)
  np.testing.assert_array_equal(again.action_mask, [1.0, 0.0, 0.0])


@pytest.mark.slow
def test_hf_rewards_vs_numpy(hf_walk):
  env, states, _, _ = hf_walk
  lay = env.obs_layout
  ap, rc = env.ap, env.rew
  mzh, main = ap.mzh, alip.lx_main(ap)
  n_switch = 0
  for prev, st in zip(states[:-1], states[1:]):
    mt = {k[len("reward/"):]: float(v) for k, v in st.metrics.items() if k.startswith("reward/")}
    for k in POS:
      assert mt[k] >= 0.0, k
    for k in NEG:
      assert mt[k] <= 0.0, k
    assert abs(float(st.reward) - sum(mt.values())) < 1e-5
    assert float(st.done) == 0.0
    o = np.asarray(st.obs)
    z_c, lx, ly = o[lay.index("z_c")], o[lay.index("L_x")], o[lay.index("L_y")]
    ly_des, lx_off = o[lay.index("Ly_des")], o[lay.index("Lx_offset")]
    if float(st.metrics["switch"]):
      n_switch += 1
      sigma_old = float(prev.info["ctrl"].stance)
      np.testing.assert_allclose(mt["alive"], rc.alive, rtol=1e-6)
      np.testing.assert_allclose(mt["ly"], rc.w_ly * np.exp(-((ly - ly_des) / mzh / rc.s_ly) ** 2), rtol=1e-4,
                                 atol=1e-6)
      np.testing.assert_allclose(mt["lx"], rc.w_lx * np.exp(-((lx - (lx_off - sigma_old * main)) / mzh / rc.s_lx) ** 2),
                                 rtol=1e-4, atol=1e-6)
      np.testing.assert_allclose(mt["z_h"], -rc.w_zh * abs(z_c - ap.z_h), rtol=1e-4, atol=1e-6)
      rp = o[[lay.index("torso_roll"), lay.index("torso_pitch")]]
      np.testing.assert_allclose(mt["roll_pitch"], -rc.w_rp * np.sum(rp ** 2), rtol=1e-3, atol=1e-8)
      assert mt["lx_sw"] == mt["ly_sw"] == mt["smooth"] == 0.0
    else:
      assert mt["alive"] == mt["ly"] == mt["z_h"] == 0.0
      e = max(0.0, abs(lx - lx_off) - main) / mzh
      np.testing.assert_allclose(mt["lx_sw"], rc.w_lx_sw * np.exp(-e / rc.s_lx_sw), rtol=1e-3, atol=1e-7)
      np.testing.assert_allclose(mt["ly_sw"], rc.w_ly_sw * np.exp(-((ly - ly_des) / mzh / rc.s_ly_sw) ** 2),
                                 rtol=1e-4, atol=1e-8)
      da = (o[-3:] - np.asarray(prev.obs)[-3:]) / env.dt_plan
      np.testing.assert_allclose(mt["smooth"], rc.w_pi * np.exp(-np.sum(da ** 2) / rc.s_pi ** 2), rtol=2e-3,
                                 atol=1e-6)
    assert mt["res_xy"] == 0.0 and mt["res_yaw"] == 0.0  # zero residual
  assert n_switch >= 1


@pytest.mark.slow
def test_prev_action_is_the_swing_target(hf_walk):
  """The previous-action entries equal the target the swing follows, also in the freeze window."""
  env, states, _, _ = hf_walk
  for st in states[1:]:
    s, d = st.info["ctrl"], st.pipeline_state
    ist = 1 if float(s.stance) > 0 else 0
    p_st = np.asarray(d.site_xpos[env.idx.foot_site][ist])
    tgt = np.asarray(s.sw.target)
    c, sn = np.cos(float(s.yaw_mpc)), np.sin(float(s.yaw_mpc))
    dx, dy = tgt[0] - p_st[0], tgt[1] - p_st[1]
    want = [c * dx + sn * dy, -sn * dx + c * dy, (tgt[2] - float(s.yaw0) + np.pi) % (2 * np.pi) - np.pi]
    np.testing.assert_allclose(np.asarray(st.obs)[-3:], want, atol=1e-5)


@pytest.mark.slow
def test_action_filter_moves_the_footstep_by_its_share(hf_walk):
  """EnvConfig.action_filter (the state's spec 'alpha', data of the one compiled step): from one state in single
  support, the footstep target moves by alpha times what the unfiltered action moves it; the filter's memory
  (info 'a_filt', the last filtered action) enters with 1 - alpha; alpha 1 ignores it."""
  step = _HF["step"]
  a = jnp.tile(jnp.array([[0.6, -0.4, 0.0]], jnp.float32), (2, 1))

  def target(st, action, alpha, prev):
    spec = dict(st.info["spec"], alpha=jnp.full(2, alpha, jnp.float32))
    nxt = step(st.replace(info=dict(st.info, spec=spec, a_filt=jnp.asarray(prev, jnp.float32))), action)
    return np.asarray(nxt.info["ctrl"].target)[0, :2], np.asarray(nxt.info["a_filt"])[0]

  for one in reversed(hf_walk[1][1:]):  # the latest state where the action moves the footstep
    st = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), one)
    t0, _ = target(st, jnp.zeros((2, 3)), 1.0, jnp.zeros((2, 3)))
    t1, f1 = target(st, a, 1.0, 5.0 * a)  # alpha 1: the memory is ignored
    if np.abs(t1 - t0).max() > 1e-3:
      break
  assert np.abs(t1 - t0).max() > 1e-3
  np.testing.assert_allclose(f1, np.asarray(a[0]), atol=0)
  th, fh = target(st, a, 0.5, jnp.zeros((2, 3)))
  np.testing.assert_allclose(th - t0, 0.5 * (t1 - t0), atol=2e-6)
  np.testing.assert_allclose(fh, 0.5 * np.asarray(a[0]), atol=1e-7)
  tm, _ = target(st, a, 0.5, a)  # the memory at the same action: the filter passes it unchanged
  np.testing.assert_allclose(tm, t1, atol=2e-6)


@pytest.mark.slow
def test_measurements_are_in_the_mpc_frame(hf_walk):
  """Turning the MPC frame by delta turns every horizontal vector of the measurements (CoM, angular momentum,
  torso angular velocity, the previous footstep) by -delta and shifts the torso and swing-foot yaw by -delta;
  heights, roll, pitch and the step's own yaw stay. (The HF walk runs at yaw_mpc ~ 0, where world axes and
  the MPC frame coincide.)"""
  env, states, _, _ = hf_walk
  st = states[-1]
  d, s, cmd = st.pipeline_state, st.info["ctrl"], st.info["cmd"]
  mx = env.model(st.info["pitch"])
  delta = 0.7
  m0 = {k: np.asarray(v, np.float64) for k, v in env.measure(mx, d, s, cmd).items()}
  m1 = {k: np.asarray(v, np.float64) for k, v in env.measure(mx, d, s._replace(yaw_mpc=s.yaw_mpc + delta), cmd).items()}
  c, sn = math.cos(delta), math.sin(delta)
  turn = lambda v: np.array([c * v[0] + sn * v[1], -sn * v[0] + c * v[1]])  # noqa: E731  (Rz(delta)^T, xy)
  assert np.abs(m0["w"][:2]).max() > 1e-3 and np.abs(m0["alpha"][[0, 1, 3, 4]]).min() > 1e-4  # not trivially 0
  np.testing.assert_allclose(m1["w"][:2], turn(m0["w"]), atol=1e-5)
  np.testing.assert_allclose(m1["w"][2], m0["w"][2], atol=1e-6)
  for i, j in ((0, 1), (3, 4)):  # (x_c, y_c) and (L_x, L_y)
    np.testing.assert_allclose(m1["alpha"][[i, j]], turn(m0["alpha"][[i, j]]), atol=1e-4)
  np.testing.assert_allclose(m1["alpha"][[2, 5]], m0["alpha"][[2, 5]], atol=1e-4)  # z_c, L_z
  np.testing.assert_allclose(m1["act"][:2], turn(m0["act"]), atol=1e-5)
  np.testing.assert_allclose(m1["act"][2], m0["act"][2], atol=1e-6)
  for k in ("torso", "swing"):
    np.testing.assert_allclose(m1[k][:2], m0[k][:2], atol=1e-5)
    np.testing.assert_allclose(m1[k][2], m0[k][2] - delta, atol=1e-5)


@pytest.mark.slow
def test_nonfinite_state_terminates(hf_walk):
  """A non-finite state ends the episode with reward 0 and finite outputs (then brax auto-resets it)."""
  st = _HF["last"]
  d = st.pipeline_state
  bad = st.replace(pipeline_state=d.replace(qvel=d.qvel.at[0, 0].set(jnp.nan)))
  out = _HF["step"](bad, jnp.zeros((2, 3)))
  assert np.asarray(out.done).tolist() == [1.0, 0.0] and float(out.reward[0]) == 0.0
  assert np.isfinite(np.asarray(out.obs)).all() and robot.is_finite(jax.tree_util.tree_map(lambda x: x[0],
                                                                                           out.pipeline_state))
  assert all(float(v[0]) == 0.0 for k, v in out.metrics.items() if k.startswith("reward/"))
  assert float(out.reward[1]) != 0.0


def _check_obs_shows_the_command(env, states, min_changes: int):
  """beta in every observation is the command in the same state's info, the step a command changes included
  (Ly_des = m z_H v_x, Lx_offset = -m z_H v_y, gamma_des = yaw rate T_s); `min_changes` live changes seen. A
  state that ended its episode is left out: brax's auto-reset gives it the cached first observation."""
  lay, ap = env.obs_layout, env.ap
  cols = [lay.index("Lx_offset"), lay.index("Ly_des"), lay.index("gamma_des")]
  changes = 0
  for prev, cur in zip(states[:-1], states[1:]):
    live = np.asarray(cur.done) == 0
    cmd, before = np.asarray(cur.info["cmd"]), np.asarray(prev.info["cmd"])
    want = np.stack([-ap.mzh * cmd[:, 1], ap.mzh * cmd[:, 0], ap.t_s * cmd[:, 2]], -1)
    np.testing.assert_allclose(np.asarray(cur.obs)[:, cols][live], want[live], rtol=1e-5, atol=1e-5)
    changes += int((live & (np.asarray(prev.done) == 0) & (np.abs(cmd - before).max(-1) > 1e-3)).sum())
  assert changes >= min_changes, changes


def _check_batch(env, states):
  for st in states:
    assert st.obs.shape[-1] == env.observation_size
    assert np.isfinite(np.asarray(st.obs)).all() and np.isfinite(np.asarray(st.reward)).all()
    for k, v in st.metrics.items():
      assert np.isfinite(np.asarray(v)).all(), k
    assert robot.is_finite(jax.tree_util.tree_map(lambda x: x[0], st.pipeline_state))


@pytest.mark.slow
def test_hf_push_slope_commands_and_redraw():
  """Pushes, a random slope and command changes together; brax's auto-reset re-draws the episode."""
  env = env_mod.make("push", slope_deg=11.5, cmd_change=(0.1, 0.2), push_gap=(0.0, 0.1), stance="random",
                     **tasks.NO_PERTURB)  # the start exactly the table's crouch (its feet are checked below)
  ep = HF_EPISODE
  states = _rollout(env, 2, ep + 4, ep)
  _check_batch(env, states)
  _check_obs_shows_the_command(env, states, min_changes=4)  # a change every 0.1-0.2 s: about 3 per env and episode
  # each push starts inside a swing, at its drawn phase, and the torso then carries the drawn force
  torso, t_s = env.idx.torso_body, env.ctrl.cfg.t_s
  starts = 0
  for prev, cur in zip(states[:-1], states[1:]):
    go0, go1 = np.asarray(prev.info["push_go"]), np.asarray(cur.info["push_go"])
    for i in np.flatnonzero(np.isinf(go0) & np.isfinite(go1)):
      starts += 1
      c = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], prev.info["ctrl"])
      assert c.walking and int(c.ds_left) == 0, "a push started outside single support"
      assert float(c.t_step) >= float(prev.info["push_ph"][i]) * t_s - 1e-5
      assert go1[i] >= float(prev.info["push_t0"][i]) - 1e-6
      f = np.asarray(cur.pipeline_state.xfrc_applied)[i, torso, :3]
      np.testing.assert_allclose(f, np.asarray(prev.info["push_f"])[i], atol=1e-6)
      assert np.linalg.norm(f) in (pytest.approx(35.0), pytest.approx(350.0))
  assert starts >= 1
  first, later = states[1], states[-1]
  # within the first episode the command changed (changes every 0.1-0.2 s)
  assert not np.allclose(np.asarray(states[1].info["cmd"]), np.asarray(states[ep].info["cmd"]))
  # the auto-reset restored the cached first data; the env re-drew slope and command and restarted the controller
  assert float(later.pipeline_state.time[0]) < 0.1
  assert not np.allclose(np.asarray(first.info["pitch"]), np.asarray(later.info["pitch"]))
  assert (np.asarray(later.info["ctrl"].step_count) == 0).all()
  # both episodes start from the crouch standing flat on their own floor (not the first episode's)
  for st in (states[0], later):
    pitch = np.asarray(st.info["pitch"], np.float64)
    sites = np.asarray(st.pipeline_state.site_xpos)[:, env.idx.foot_site]  # (B, 2, 3)
    R = np.asarray(st.pipeline_state.site_xmat)[:, env.idx.foot_site].reshape(-1, 2, 3, 3)
    n = np.stack([-np.sin(pitch), 0.0 * pitch, np.cos(pitch)], -1)  # floor normal
    tilt = np.degrees(np.arccos(np.clip(np.einsum("bsi,bi->bs", R[..., 2], n), -1.0, 1.0)))
    assert tilt.max() < 0.2, tilt
    gap = (sites[..., 2] - np.tan(pitch)[:, None] * sites[..., 0]) * np.cos(pitch)[:, None]
    assert np.abs(gap).max() < 2e-3, gap
  assert (np.asarray(later.info["k"]) <= 4).all()


@pytest.mark.slow
def test_lf_steps_are_footsteps():
  env = env_mod.make("slope", mode="low", push=True, push_gap=(0.0, 0.2), cmd_change=(0.1, 0.2), cmd_onset=(0.0, 0.0))
  states = _rollout(env, 2, 6, 4)
  _check_batch(env, states)
  _check_obs_shows_the_command(env, states, min_changes=3)  # a new command after every footstep
  assert env.observation_size == 19
  st = states[3]  # after the balance step, every LF step is one footstep
  assert (np.asarray(st.metrics["switch"]) == 1.0).all()
  counts = [np.asarray(s.info["ctrl"].step_count) for s in states[1:5]]
  assert (counts[0] == 0).all() and (np.diff(np.stack(counts), axis=0) == 1).all()
  for s in states[1:]:
    for k in POS:
      assert (np.asarray(s.metrics[f"reward/{k}"]) >= 0).all()
    for k in NEG:
      assert (np.asarray(s.metrics[f"reward/{k}"]) <= 0).all()
  # the steps after the balance step are footsteps of about T_s
  t = np.array([np.asarray(s.pipeline_state.time) for s in states[1:4]])  # states[4] is the auto-reset one
  dt = np.diff(t, axis=0)
  assert ((dt > 0.5 * env.ctrl.cfg.t_s) & (dt < env.ctrl.cfg.t_s + 0.1)).all(), t
  # L_x at each switch is kept for the next step's symmetric-L_x term r = w Ker((L_x + L_x,prev - 2 off) / (m z_H))
  lay, rc, mzh = env.obs_layout, env.rew, env.ap.mzh
  i_lx, i_off = lay.index("L_x"), lay.index("Lx_offset")
  checked = 0
  for prev, cur in zip(states[:-1], states[1:]):
    live = (np.asarray(prev.done) == 0) & (np.asarray(cur.done) == 0)
    lx, lx_end = np.asarray(cur.obs)[:, i_lx], np.asarray(cur.info["lx_end"])
    np.testing.assert_allclose(lx_end[live], lx[live], rtol=1e-6, atol=1e-6)
    off = np.asarray(prev.obs)[:, i_off]  # the command of this step is the one the previous observation shows
    want = rc.w_lx_sym * np.exp(-((lx + np.asarray(prev.info["lx_end"]) - 2.0 * off) / mzh / rc.s_lx_sym) ** 2)
    np.testing.assert_allclose(np.asarray(cur.metrics["reward/lx_sym"])[live], want[live], rtol=1e-3, atol=1e-6)
    checked += int(live.sum())
  assert checked >= 6


def test_reward_weights_travel_as_data(reward_env):
  """The reward's weights are data of the compiled terms: a forward env's reward_terms given the turning task's
  weights (rewards.weights(HF_TURNING), what info["spec"]["rew"] carries) equals the turning env's own, and differs
  from its own forward weights where the two configs differ (alive, yaw, L_x, smoothness)."""
  from mjx_draco import rewards

  turn = env_mod.make("turning", w_lx_sym=0.7, p_res_xy=1.0, w_res_xy=2.0, p_res_yaw=1.5)
  assert turn.rew != reward_env.rew
  rng = np.random.default_rng(2)
  n, ap = 64, reward_env.ap
  f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
  alpha = np.stack([rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), ap.z_h + rng.normal(0, 0.05, n),
                    rng.normal(0, 2.0, n), rng.normal(0, 2.0, n), rng.normal(0, 1, n)], -1)
  meas = dict(alpha=f32(alpha), yaw_world=f32(rng.normal(0, 0.1, n)), torso=f32(rng.normal(0, 0.1, (n, 3))),
              act=f32(rng.normal(0, 0.05, (n, 3))))
  args = (meas, f32(rng.uniform(-0.5, 0.5, (n, 3))), f32(rng.choice([-1.0, 1.0], n)), f32(rng.normal(0, 0.1, n)),
          jnp.asarray(rng.random(n) < 0.5), f32(rng.normal(0, 0.05, (n, 3))), f32(rng.normal(0, 2.0, n)),
          f32(rng.uniform(-1, 1, (n, 3))), f32(np.ones(n)))
  terms = jax.jit(jax.vmap(reward_env.reward_terms, in_axes=(0,) * 9 + (None,)))
  as_data = terms(*args, rewards.weights(turn.rew))
  own = jax.jit(jax.vmap(turn.reward_terms))(*args)
  fwd = terms(*args, rewards.weights(reward_env.rew))
  for k in tasks.TERMS:
    np.testing.assert_allclose(np.asarray(as_data[k]), np.asarray(own[k]), rtol=1e-6, atol=1e-7, err_msg=k)
  differ = [k for k in tasks.TERMS if not np.allclose(np.asarray(as_data[k]), np.asarray(fwd[k]))]
  assert set(differ) == {"alive", "yaw", "lx", "smooth"}


def test_retask_draws_the_other_tasks_episode():
  """DracoEnv.retask(state, spec): a forward env's state restarted on the lateral task's spec is, leaf for leaf,
  the lateral env's own reset from the same key; wrapper entries of `info` stay."""
  fwd, lat = env_mod.make("forward"), env_mod.make("lateral", cmd_onset=(0.0, 0.0))
  keys = jax.random.split(jax.random.PRNGKey(4), 8)
  st = jax.vmap(fwd.reset)(keys)
  st = st.replace(info=dict(st.info, steps=jnp.arange(8)))  # as brax's EpisodeWrapper keeps it
  re = jax.jit(jax.vmap(fwd.retask, in_axes=(0, None)))(st, lat.spec())
  want = jax.vmap(lat.reset)(st.info["rng"])
  np.testing.assert_array_equal(np.asarray(re.info["steps"]), np.arange(8))
  for name, a, b in (("obs", re.obs, want.obs), ("qpos", re.pipeline_state.qpos, want.pipeline_state.qpos),
                     ("qvel", re.pipeline_state.qvel, want.pipeline_state.qvel)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
  for k in want.info:
    for a, b in zip(jax.tree_util.tree_leaves(re.info[k]), jax.tree_util.tree_leaves(want.info[k])):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=k)
  cmd = np.asarray(re.info["cmd"])
  assert (cmd[:, 0] == 0).all() and (np.abs(cmd[:, 1]) <= 0.83 + 1e-6).all() and cmd[:, 1].std() > 0.1


def test_tasks_and_rewards_lower_to_one_program():
  """Task draws and reward weights are data of the step, not constants: the forward env and the fast turning task
  with other reward weights (the turning ones, and train.ppo --reward's) lower to the same XLA program, so one
  compilation (and the persistent cache) serves both."""
  def text(env):
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return jax.jit(env.step).lower(st, jax.ShapeDtypeStruct((3,), jnp.float32)).as_text()

  base = text(env_mod.make("forward"))
  assert len(base) > 10**6 and "while" in base  # the whole step (MPC, WBC, MJX's solver loop), not a stub
  assert text(env_mod.make("turning-fast", w_res_xy=10.0, s_pi=0.1)) == base
