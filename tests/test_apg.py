"""train.apg (SHAC through the differentiable env): TD-lambda targets against a reference, the training loop on a
toy env (learns, skips non-finite gradients, exports, resumes), and on DRACO: a tiny run that trains, exports,
reloads and resumes, and the actor gradient of a short window against central finite differences. The DRACO
tests share one Trainer, so the reverse-mode window is traced and compiled once for the file."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import apg, gradients, run_folder, shac


def test_td_lambda_matches_reference():
  rng = np.random.default_rng(0)
  h, n, gamma, lam = 6, 3, 0.9, 0.8
  r, v = rng.normal(size=(h, n)), rng.normal(size=(h, n))
  done = np.zeros((h, n))
  done[2, 0] = done[4, 1] = 1.0
  v[2, 0] = 0.0  # a termination: no bootstrap
  got = np.asarray(shac.td_lambda(jnp.asarray(r), jnp.asarray(done), jnp.asarray(v), gamma, lam))
  for i in range(n):  # lambda-return: (1 - lam) sum_k lam^(k-1) G^(k) + lam^(K-1) G^(K) up to the piece's end
    for t in range(h):
      end = next(s for s in range(t, h) if done[s, i] or s == h - 1)
      nstep = [sum(gamma**j * r[t + j, i] for j in range(k)) + gamma**k * v[t + k - 1, i]
               for k in range(1, end - t + 2)]
      ref = (1 - lam) * sum(lam**(k - 1) * g for k, g in enumerate(nstep[:-1], 1)) + lam**(len(nstep) - 1) * nstep[-1]
      np.testing.assert_allclose(got[t, i], ref, rtol=1e-5, atol=1e-6)


def _toy_env(nan_after: float = np.inf, nan_from_step: int = 0):
  """A point in R^3 moved by 0.1 x action towards (0.5, 0.5, 0.5), rewarded by minus its squared distance; the
  observation is the point (padded to 23). With nan_after finite, 0 x sqrt(min(x0 - nan_after, 0)) puts a NaN in
  the gradient (0 x inf), not in the reward, while x0 > nan_after; with nan_from_step k > 0, 0 x sqrt(0 x x0)
  does so in every step after the k-th of an episode."""
  from brax.envs import base

  class Reach(base.Env):
    observation_size, action_size, backend, episode_length = 23, 3, "none", 40
    metric_names = ("reward/reach",)
    obs_layout = tuple(f"o{i}" for i in range(23))
    dt_plan = 0.1
    ctrl = __import__("types").SimpleNamespace(cfg=__import__("types").SimpleNamespace(balance_time=0.2, t_s=0.3))

    class cfg:  # noqa: N801
      differentiable, mode = True, "high"

    class task:  # noqa: N801
      name = "forward"

    def reset(self, rng):
      x = jax.random.uniform(rng, (3,), jnp.float32, -1.0, 1.0)
      z = jnp.float32(0.0)
      return base.State(pipeline_state=(x, jnp.int32(0)), obs=self._obs(x), reward=z, done=z,
                        metrics={"reward/reach": z}, info={})

    def _obs(self, x):
      return jnp.concatenate([x, jnp.zeros(20, jnp.float32)])

    def step(self, state, action):
      x, t = state.pipeline_state
      x, t = x + 0.1 * jnp.clip(action, -1.0, 1.0), t + 1
      r = -jnp.sum(jnp.square(x - 0.5))
      if np.isfinite(nan_after):
        r = r + 0.0 * jnp.sqrt(jnp.minimum(x[0] - nan_after, 0.0))
      if nan_from_step:
        r = r + 0.0 * jnp.sqrt(jnp.where(t > nan_from_step, 0.0 * x[0], 1.0))
      return state.replace(pipeline_state=(x, t), obs=self._obs(x), reward=r, metrics={"reward/reach": r})

    def config_dict(self):
      return dict(env=dict(task="forward", mode="high"), obs_layout=list(self.obs_layout), residual_scale=[1.0] * 3)

  return Reach()


def _toy_run(tmp_path, *extra):
  argv = ["--envs", "8", "--horizon", "4", "--timesteps", "640", "--epoch-updates", "5", "--critic-iterations", "4",
          "--learning-rate", "3e-3", "--probe-envs", "2", "--no-stagger", "--out", str(tmp_path / "run"), *extra]
  return apg.resolve(apg.parse_args(argv))


def test_training_loop_on_a_toy_env(tmp_path):
  """The loop learns the toy task, logs gradient health, exports a policy NumPy runs like JAX, and resumes."""
  from mjx_draco import policy as pol

  env = _toy_env()
  run = _toy_run(tmp_path)
  trainer, ts, hist = apg.train(run, progress=False, env=env)
  assert len(hist) == 4 and run_folder.env_steps(ts) == 640
  first, last = hist[0], hist[-1]
  assert last["train/reward_per_step"] > first["train/reward_per_step"] + 0.1  # it reaches for the target
  assert last["probe/gain_per_step"] > 0.1  # the policy beats the zero action on the same episodes
  assert all(np.isfinite(r["grad/norm"]) and r["grad/nonfinite_share"] == 0.0 for r in hist)
  assert all(np.isfinite(r["loss/critic"]) for r in hist) and last["loss/critic"] < first["loss/critic_first"]
  out = tmp_path / "run"
  for name in ("policy.npz", "config.json", "learning_curve.png", "gradients.png", "metrics.jsonl", "tb"):
    assert (out / name).exists(), name
  p = pol.load_policy(out / "policy.npz")
  obs = np.random.default_rng(1).normal(size=(5, 23)).astype(np.float32)
  np.testing.assert_allclose(p(obs), np.asarray(trainer.act(ts.normalizer, ts.policy, jnp.asarray(obs))), atol=1e-5)
  assert p.meta["extra"]["algo"] == "apg"
  # resume: the full state continues (Adam, normaliser, envs, key)
  run2 = apg.resolve(apg.parse_args(["--resume", "--out", str(out), "--timesteps", "800"]))
  _, ts2, hist2 = apg.train(run2, progress=False, env=env)
  assert run_folder.env_steps(ts2) == 800 and len(hist2) == 5 and int(ts2.updates) == 25
  rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
  assert [r["epoch"] for r in rows] == [1, 2, 3, 4, 5]


def test_seeds_share_one_compiled_window_and_resume(tmp_path):
  """--seeds: the seeds vmapped in one program, each trained as its own run would be (the same policy as a --seed
  run of that seed), through one compiled window; the folder resumes every seed; seeds at different env steps
  (one resumed alone) are refused in one line."""
  from mjx_draco import policy as pol

  env = _toy_env()
  run = _toy_run(tmp_path, "--seeds", "3,1", "--timesteps", "320")
  trainer, states, hists = apg.train_seeds(run, progress=False, env=env)
  assert trainer.grad_traces == 1 and trainer.population == 2 and [len(h) for h in hists] == [2, 2]
  out = tmp_path / "run"
  assert (out / "learning_curves.png").exists() and (out / "config.json").exists()
  a, b = (pol.load_policy(out / f"seed{k}" / "policy.npz") for k in (3, 1))
  solo = apg.resolve(apg.parse_args(["--envs", "8", "--horizon", "4", "--timesteps", "320", "--epoch-updates", "5",
                                     "--critic-iterations", "4", "--learning-rate", "3e-3", "--probe-envs", "2",
                                     "--no-stagger", "--seed", "1", "--out", str(tmp_path / "solo")]))
  apg.train(solo, progress=False, env=env)
  c = pol.load_policy(tmp_path / "solo" / "policy.npz")
  obs = np.random.default_rng(2).normal(size=(6, 23)).astype(np.float32)
  np.testing.assert_allclose(b(obs), c(obs), atol=1e-6)  # seed 1 of the pair is the seed-1 run
  assert np.abs(a(obs) - b(obs)).max() > 1e-3  # and the seeds differ
  again = apg.resolve(apg.parse_args(["--resume", "--out", str(out), "--timesteps", "480"]))
  _, states2, hists2 = apg.train_seeds(again, progress=False, env=env)
  assert [run_folder.env_steps(t) for t in states2] == [480, 480] and [len(h) for h in hists2] == [3, 3]
  apg.train(apg.resolve(apg.parse_args(["--resume", "--out", str(out / "seed3"), "--timesteps", "640"])),
            progress=False, env=env)
  with pytest.raises(SystemExit, match=r"different env steps \(640, 480\)"):
    apg.train_seeds(apg.resolve(apg.parse_args(["--resume", "--out", str(out), "--timesteps", "800"])),
                    progress=False, env=env)
  with pytest.raises(SystemExit, match="drop --seeds"):
    apg.resolve(apg.parse_args(["--resume", "--out", str(out), "--seeds", "1,2"]))
  with pytest.raises(SystemExit, match="already holds a run"):
    _toy_run(tmp_path, "--seeds", "1,4")
  with pytest.raises(SystemExit, match="distinct integers"):
    _toy_run(tmp_path / "x", "--seeds", "1,1")


def test_a_signal_stops_the_seeds_after_the_epoch_checkpointed(tmp_path, capsys):
  """SIGTERM (what `timeout` sends) while --seeds trains: every seed stops after the epoch in flight, all at the
  same epoch, checkpointed, and the folder resumes to the target; with --no-ckpt-envs the checkpoints hold no
  env states and the resume says it starts new episodes."""
  import os
  import signal

  from train import shac

  env = _toy_env()
  run = _toy_run(tmp_path, "--seeds", "0,1", "--timesteps", "640", "--no-ckpt-envs")
  calls = []
  update = shac.SHACLearner.update

  def spy(self, *a):
    calls.append(1)
    if len(calls) == 7:  # in the second epoch (5 updates an epoch)
      os.kill(os.getpid(), signal.SIGTERM)
    return update(self, *a)

  shac.SHACLearner.update = spy
  try:
    _, states, hists = apg.train_seeds(run, progress=False, env=env)
  finally:
    shac.SHACLearner.update = update
  assert [run_folder.env_steps(t) for t in states] == [320, 320] and [len(h) for h in hists] == [2, 2]
  assert "stopped by signal SIGTERM at 320 env steps" in capsys.readouterr().out
  again = apg.resolve(apg.parse_args(["--resume", "--out", str(tmp_path / "run")]))
  _, states2, hists2 = apg.train_seeds(again, progress=False, env=env)
  assert [run_folder.env_steps(t) for t in states2] == [640, 640] and [len(h) for h in hists2] == [4, 4]
  assert capsys.readouterr().out.count(run_folder.NEW_EPISODES) == 2  # one line per seed


def test_nonfinite_gradients_are_skipped_and_counted(tmp_path):
  env = _toy_env(nan_after=-2.0)  # x0 > -2 always: every window's gradient is NaN, its rewards are finite
  run = _toy_run(tmp_path, "--timesteps", "320")
  _, ts, hist = apg.train(run, progress=False, env=env)
  assert all(r["grad/nonfinite_share"] == 1.0 for r in hist) and int(ts.skipped) == int(ts.updates) == 10
  init = shac.SHACLearner(run, env).init_state(jax.random.split(jax.random.PRNGKey(run.seed))[0])
  for a, b in zip(jax.tree_util.tree_leaves(ts.policy), jax.tree_util.tree_leaves(init.policy)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the actor never moved
  assert np.isfinite(hist[-1]["loss/critic"])  # the critic still learns from the finite rewards


def _alone(fn, *args):
  """One policy's call of a SHACLearner function of the population (its inputs and outputs with the policy axis)."""
  return run_folder.member(fn(*run_folder.stack([args])), 0)


def test_actor_gradient_is_clipped_to_the_clip_norm(tmp_path):
  """SHAC's actor step: a gradient of norm 10 x --grad-clip reaches Adam at exactly the clip norm (Adam's first
  moment after one step is (1 - beta1) g), one of 0.2 x the clip unchanged, a non-finite one not at all (the
  actor and its Adam state stay, the update is counted as skipped); grad/norm logs the norm before the clip."""
  run = _toy_run(tmp_path, "--grad-clip", "0.5")
  trainer = shac.SHACLearner(run, _toy_env())
  ts = trainer.init_state(jax.random.PRNGKey(0))
  n, p = trainer.n_envs, trainer.n_probe
  h, n_all = trainer.horizon, n + 2 * p  # a window's data: rewards 0.5 (training envs), 1 and 2 (the probes)
  z = jnp.zeros((h, n_all))
  reward = jnp.broadcast_to(jnp.asarray(np.repeat([0.5, 1.0, 2.0], [n, p, p]), jnp.float32), (h, n_all))
  done = z.at[1, n - 1].set(1.0).at[2, n].set(1.0)  # an episode ends in the last training env, one in a probe
  obs = jnp.broadcast_to(jnp.asarray(np.repeat([1.0, 5.0], [n, 2 * p]), jnp.float32)[None, :, None], (h, n_all, 23))
  tr = dict(obs=obs, reward=reward, done=done, v_next=z,
            episodes={k: done * 3.0 for k in trainer.metric_keys})
  loss = jnp.float32(1.0)
  leaves, tree = jax.tree_util.tree_flatten(ts.policy)
  keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
  g = jax.tree_util.tree_unflatten(tree, [jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])
  norm = float(jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree_util.tree_leaves(g))))
  b1 = run.apg.betas[0]
  for factor in (10.0, 0.2):
    g_f = jax.tree_util.tree_map(lambda x: x * (factor * 0.5 / norm), g)
    ts2, stats = _alone(trainer.learn, ts, loss, g_f, tr, jax.random.PRNGKey(3))
    mu = ts2.actor_opt[0].mu
    got = float(jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree_util.tree_leaves(mu)))) / (1.0 - b1)
    assert got == pytest.approx(min(factor, 1.0) * 0.5, rel=1e-5), factor
    assert float(stats["grad/norm"]) == pytest.approx(factor * 0.5, rel=1e-5) and int(ts2.skipped) == 0
    assert float(stats["reward_per_step"]) == 0.5 and float(stats["probe/zero_reward_per_step"]) == 1.0
    assert float(stats["probe/policy_reward_per_step"]) == 2.0 and float(stats["episodes"]) == 1.0
    assert float(stats["sum_reward"]) == 3.0 and int(ts2.updates) == 1 and run_folder.env_steps(ts2) == n * h
    assert float(stats["loss/critic"]) < 0.9 * float(stats["loss/critic_first"])  # the last sweep's: it learned
    seen = ts2.normalizer  # the training envs' observations only (all 1; the probes' are 5)
    np.testing.assert_allclose(np.asarray(seen.mean), 1.0, rtol=1e-6)
    assert int(seen.count) == n * h
    alpha = run.apg.target_alpha
    for t2, t1, v2 in zip(*(jax.tree_util.tree_leaves(x) for x in (ts2.target_value, ts.target_value, ts2.value))):
      np.testing.assert_allclose(np.asarray(t2), alpha * np.asarray(t1) + (1 - alpha) * np.asarray(v2), atol=1e-6)
    if factor < 1.0:  # below the clip: the gradient as it is
      for a, b in zip(jax.tree_util.tree_leaves(mu), jax.tree_util.tree_leaves(g_f)):
        np.testing.assert_allclose(np.asarray(a) / (1.0 - b1), np.asarray(b), rtol=1e-5, atol=1e-9)
  bad = jax.tree_util.tree_map(lambda x: x.at[(0,) * x.ndim].set(jnp.nan), g)
  for loss_k, g_k in ((loss, bad), (jnp.float32(jnp.nan), g)):  # a NaN in the gradient, or in the loss alone
    ts3, stats = _alone(trainer.learn, ts, loss_k, g_k, tr, jax.random.PRNGKey(3))
    assert int(ts3.skipped) == 1 and float(stats["grad/nonfinite"]) == 1.0
    for a, b in zip(jax.tree_util.tree_leaves((ts3.policy, ts3.actor_opt)), jax.tree_util.tree_leaves(
        (ts.policy, ts.actor_opt))):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_gradient_statistics_on_a_toy_env(tmp_path):
  """One program (the window of the largest horizon, the horizon traced) gives, in one run, each batch's plain
  APG gradient of a shorter window: equal to jax.grad of that window itself, batch by batch; a non-finite
  gradient in the steps after the horizon stays out (and is there one step later); --grad-stats writes its
  table and plot, and a second call adds its horizons."""
  from jax.flatten_util import ravel_pytree

  run = _toy_run(tmp_path, "--probe-envs", "0")
  trainer = shac.SHACLearner(run, _toy_env())
  ts = trainer.init_state(jax.random.PRNGKey(0))
  head = jax.tree_util.tree_map_with_path(lambda p, x: x + 0.1 * jnp.ones_like(x) if "Dense_0" in str(p) else x,
                                          ts.policy)
  ts = ts.replace(policy=head)
  st = trainer.reset_envs(jax.random.PRNGKey(1))
  group = jnp.asarray(np.arange(8) // 2, jnp.int32)  # 4 batches of 2 envs
  for h in (2, 3):
    loss, g = trainer.batch_grads(ts, st, group, 4, 5, jnp.int32(h))
    ref = [ravel_pytree(jax.grad(lambda p, b=b: jnp.mean(
        trainer.window(p, ts.normalizer, ts.target_value, st, h, critic=False)[0][2 * b:2 * b + 2]))(ts.policy))[0]
           for b in range(4)]
    np.testing.assert_allclose(g, np.stack(ref), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(loss, trainer.window(ts.policy, ts.normalizer, ts.target_value, st, h, critic=False)[0],
                               rtol=1e-6)
  assert not np.allclose(g[0], g[1])
  nan_trainer = shac.SHACLearner(run, _toy_env(nan_from_step=3))
  g3 = nan_trainer.batch_grads(ts, st, group, 4, 5, jnp.int32(3))[1]
  np.testing.assert_allclose(g3, trainer.batch_grads(ts, st, group, 4, 5, jnp.int32(3))[1], rtol=1e-6)
  assert not np.isfinite(nan_trainer.batch_grads(ts, st, group, 4, 5, jnp.int32(4))[1]).all()
  rows = gradients.grad_stats(trainer, ts, jax.random.PRNGKey(2), [2, 4], 4, tmp_path / "gs")
  gradients.grad_stats(trainer, ts, jax.random.PRNGKey(2), [3], 4, tmp_path / "gs")  # a second call adds its horizon
  doc = json.loads((tmp_path / "gs" / "grad_stats.json").read_text())
  assert [r["horizon"] for r in doc["rows"]] == [2, 3, 4] and (tmp_path / "gs" / "grad_stats.png").exists()
  assert [r["program_horizon"] for r in doc["rows"]] == [4, 3, 4]
  for r in rows:
    assert r["nonfinite_share"] == 0.0 and r["norm_mean"] > 0 and (r["batches"], r["batch_size"]) == (4, 2)
    assert r["compile_s"] >= 0 and np.isfinite(r["rel_var"]) and r["norm_mean"] >= r["mean_grad_norm"] * 0.5


def test_arguments_are_validated(tmp_path):
  for argv, msg in ((["--horizon", "0"], "--envs and --horizon must be >= 1"),
                    (["--init", "sac:x"], "--init must be 'zero' or 'ppo:PATH'"),
                    (["--init", f"ppo:{tmp_path}/none.npz"], "policy file not found"),
                    (["--envs", "3", "--horizon", "3", "--critic-minibatches", "2"], "does not divide"),
                    (["--grad-stats", "5,x"], "--grad-stats expects comma-separated integers"),
                    (["--ctrl", "mpc_cfg.no_such_field=1"], "train.apg: error: .*no_such_field"),
                    (["--ctrl", "residual_box=wide"], "residual_box must be one of"),
                    (["--resume", "--out", str(tmp_path / "empty")], "no checkpoint in")):
    with pytest.raises(SystemExit, match=msg):
      apg.resolve(apg.parse_args(argv + (["--out", str(tmp_path / "o")] if "--out" not in argv else [])))


# The policy shipped until 2026-12-21 (a test fixture now): exported before ControllerConfig.residual_box existed, so
# its controller is rebuilt with the MPC's own box (the rule this test checks; the current export names its box).
PPO_POLICY = __import__("pathlib").Path(__file__).parent / "data" / "forward_hf_h100_e1024.npz"


def test_init_from_a_ppo_policy_takes_its_architecture_and_controller(tmp_path):
  run = apg.resolve(apg.parse_args(["--init", f"ppo:{PPO_POLICY}", "--out", str(tmp_path / "o")]))
  with np.load(PPO_POLICY) as f:
    meta = json.loads(str(f["meta_json"]))
    assert run.apg.hidden == tuple(int(f[f"policy/params/MLP_0/hidden_{i}/kernel"].shape[1]) for i in range(2))
  assert run.ctrl == dict(meta["env_config"].get("ctrl", {}), residual_box="mpc")  # eval.compare's rule
  assert run.init == f"ppo:{PPO_POLICY}"
  assert run.residual_law == () and run.components == ("x", "y", "yaw")  # exported before the law: none, all


SHIPPED = __import__("pathlib").Path(__file__).parents[1] / "policies" / "forward_hf_tuned.npz"  # the tuned recipe's


def test_init_from_the_shipped_policy_starts_where_it_is(tmp_path):
  """A policy of the current recipe (acting on x only, over the recipe's MPC) fine-tunes in its own action space
  and controller: the APG actor starts as that policy, action for action (the npz run by NumPy), and the zero-init
  default is train.ppo's recipe for the task."""
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  p = pol.load_policy(SHIPPED)
  law, comps = p.env_config["env"]["residual_law"], p.env_config["env"]["action_components"]
  ctrl = env_mod.policy_ctrl(p.env_config)
  assert comps == ["x"] and ctrl["t_extra_speed"]  # what the test is about: not the paper's action space and MPC
  run = apg.resolve(apg.parse_args(["--envs", "2", "--horizon", "4", "--probe-envs", "0", "--init", f"ppo:{SHIPPED}",
                                    "--out", str(tmp_path / "ft")]))
  assert run.residual_law == tuple(law) and run.components == tuple(comps) and run.ctrl == ctrl
  trainer = shac.SHACLearner(run, apg.make_env(run))
  assert trainer.env.ctrl.cfg.t_extra_speed == tuple(ctrl["t_extra_speed"])
  # the env it fine-tunes in applies the policy's law and masks the components it does not act on
  assert tuple(trainer.env.cfg.residual_law) == tuple(law)
  np.testing.assert_array_equal(trainer.env.action_mask, [1.0, 0.0, 0.0])
  norm, policy, _ = shac.init_params(trainer, str(SHIPPED), jax.random.PRNGKey(0))
  obs = np.random.default_rng(0).normal(size=(5, trainer.env.observation_size)).astype(np.float32)
  np.testing.assert_allclose(np.asarray(trainer.act(norm, policy, jnp.asarray(obs))), p(obs), atol=1e-5)
  zero = apg.resolve(apg.parse_args(["--recipe", "tuned", "--out", str(tmp_path / "z")]))
  assert zero.residual_law == tuple(law) and zero.components == tuple(comps)  # the tuned recipe, as train.ppo's
  recipe = ("t_extra_speed", "mpc_cfg")
  assert {k: zero.ctrl[k] for k in recipe} == {k: ctrl[k] for k in recipe}
  plain = apg.resolve(apg.parse_args(["--out", str(tmp_path / "p")]))  # the default recipe: the paper's
  assert plain.residual_law == () and plain.components == ("x", "y", "yaw")
  assert plain.ctrl == {"t_extra_speed": [0.0, 0.0], "mpc_cfg": {"u_x_max": 0.25}}
  with pytest.raises(SystemExit, match="--components"):
    apg.resolve(apg.parse_args(["--components", "x,z", "--out", str(tmp_path / "bad")]))
  # a law of more digits than a short print keeps comes over exactly
  with np.load(SHIPPED) as f:
    arrays = {k: f[k] for k in f.files}
  meta = json.loads(str(arrays["meta_json"]))
  meta["env_config"]["env"]["residual_law"] = long_law = [0.0, 0.0, 0.0512345678901, 0.45]
  arrays["meta_json"] = np.asarray(json.dumps(meta))
  np.savez(tmp_path / "long.npz", **arrays)
  run = apg.resolve(apg.parse_args(["--init", f"ppo:{tmp_path / 'long.npz'}", "--out", str(tmp_path / "l")]))
  assert run.residual_law == tuple(long_law)


# A 0.05 s initial balance (default 0.1 s): the residual acts from the 6th step on, 12 steps make two windows of it.
# The paper's plain action space (all three components, no law) over the authors' MPC (the forward recipe's
# controller overrides set back): the finite-difference check below was measured in it.
DRACO_ARGV = ["--envs", "2", "--horizon", "3", "--timesteps", "24", "--epoch-updates", "2", "--critic-iterations", "2",
              "--critic-minibatches", "2", "--probe-envs", "0", "--ctrl", "balance_time=0.05",
              "--ctrl", "t_extra_speed=[0,0]", "--ctrl", "mpc_cfg.u_x_max=0.25",
              "--residual-law", "none", "--components", "x,y,yaw"]
_CACHE = {}  # the DRACO run every slow test here reads: one Trainer, one compile of the window


@pytest.fixture(scope="module")
def draco_run(tmp_path_factory):
  """A tiny APG run on DRACO (2 envs, horizon 3, 2 epochs of 2 updates: 12 steps per env, out of the initial
  balance into the first footstep), with the Trainer that ran it."""
  if "run" not in _CACHE:
    out = tmp_path_factory.mktemp("apg") / "run"
    run = apg.resolve(apg.parse_args(DRACO_ARGV + ["--out", str(out)]))
    trainer = shac.SHACLearner(run, apg.make_env(run))
    init = trainer.init_state(jax.random.split(jax.random.PRNGKey(run.seed))[0])
    _, ts, hist = apg.train(run, progress=False, trainer=trainer)
    _CACHE["run"] = dict(run=run, out=out, trainer=trainer, init=init, ts=ts, hist=hist)
  return _CACHE["run"]


@pytest.mark.slow
def test_draco_run_trains_exports_and_reloads(draco_run):
  from mjx_draco import policy as pol

  trainer, ts, hist, out = draco_run["trainer"], draco_run["ts"], draco_run["hist"], draco_run["out"]
  assert len(hist) == 2 and run_folder.env_steps(ts) == 24 and int(ts.updates) == 4
  for r in hist:
    assert np.isfinite(r["grad/norm"]) and np.isfinite(r["loss/actor"]) and np.isfinite(r["loss/critic"])
  assert hist[-1]["grad/norm"] > 0  # out of the initial balance the residual acts: a gradient
  moved = [float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
           for a, b in zip(jax.tree_util.tree_leaves(ts.policy), jax.tree_util.tree_leaves(draco_run["init"].policy))]
  assert max(moved) > 0
  p = pol.load_policy(out / "policy.npz")
  p.check_env(trainer.env.obs_layout, task="forward", mode="high")
  assert p.env_config["env"]["differentiable"]
  obs = np.asarray(trainer.reset_envs(jax.random.PRNGKey(3)).obs)
  np.testing.assert_allclose(p(obs), np.asarray(trainer.act(ts.normalizer, ts.policy, jnp.asarray(obs))), atol=1e-5)


def _walking_envs(draco_run):
  """The run's training state and env states from its newest checkpoint (the envs are walking by then)."""
  trainer = draco_run["trainer"]
  key = jax.random.PRNGKey(0)
  ts, _, _, env = run_folder.restore_checkpoint(run_folder.manager(draco_run["out"]), draco_run["init"], key,
                                         jax.eval_shape(trainer.reset_envs, key))
  return apg._from_host((ts, env))


@pytest.mark.slow
def test_actor_gradient_matches_finite_differences(draco_run):
  """d(actor loss of a window)/d(policy params) through MJX, WBC and MPC, along the gradient and along a random
  direction of the mean head, against central differences of the same compiled window (measured 2026-12-17 at
  this state: 0.07 % apart along the gradient at eps 1e-3, float32 round-off from eps 1e-4 down)."""
  from jax.flatten_util import ravel_pytree

  trainer = draco_run["trainer"]
  ts, env = _walking_envs(draco_run)
  assert bool(np.all(np.asarray(env.info["ctrl"].planned)))  # single support: the residual acts
  rng = np.random.default_rng(0)
  head = lambda path: "Dense_0" in jax.tree_util.keystr(path)  # noqa: E731
  # a policy with a non-zero head (scale 0.3), so that every layer has a gradient
  policy = jax.tree_util.tree_map_with_path(
      lambda path, x: x + 0.3 * jnp.asarray(rng.normal(size=x.shape), x.dtype) if head(path) else x, ts.policy)
  flat, unravel = ravel_pytree(policy)
  f = lambda p: _alone(trainer.actor_grad, ts.replace(policy=unravel(p)), env)  # noqa: E731
  _, g, _ = f(flat)
  g = np.asarray(ravel_pytree(g)[0], np.float64)
  assert np.isfinite(g).all() and np.linalg.norm(g) > 0
  u = ravel_pytree(jax.tree_util.tree_map_with_path(
      lambda path, x: jnp.asarray(rng.normal(size=x.shape) if head(path) else np.zeros(x.shape), x.dtype), policy))[0]
  for name, d in (("gradient", g / np.linalg.norm(g)), ("random", np.asarray(u) / np.linalg.norm(u))):
    eps = 1e-3  # a 1e-3 step of the parameters moves the footstep by well under a millimetre
    step = jnp.asarray(eps * d, jnp.float32)
    fd = (float(f(flat + step)[0]) - float(f(flat - step)[0])) / (2 * eps)
    an = float(g @ d)
    print(name, "analytic", an, "finite differences", fd)
    assert abs(fd - an) < 0.02 * abs(an) + 1e-3 * np.linalg.norm(g), (name, an, fd)
  assert trainer.grad_traces == 1  # every call above reused the training's compiled window


@pytest.mark.slow
def test_draco_run_resumes(draco_run):
  out = draco_run["out"]
  run2 = apg.resolve(apg.parse_args(["--resume", "--out", str(out), "--timesteps", "36"]))
  _, ts, hist = apg.train(run2, progress=False, trainer=draco_run["trainer"])
  assert run_folder.env_steps(ts) == 36 and len(hist) == 3 and int(ts.updates) == 6
  assert draco_run["trainer"].grad_traces == 1


@pytest.mark.slow
def test_init_params_reproduce_the_ppo_policy(draco_run):
  """--init ppo:PATH: the actor starts as the PPO policy's deterministic action (NumPy's), normaliser included."""
  from mjx_draco import policy as pol

  trainer = draco_run["trainer"]
  norm, policy, value = shac.init_params(trainer, str(PPO_POLICY), jax.random.PRNGKey(0))
  obs = np.asarray(trainer.reset_envs(jax.random.PRNGKey(5)).obs) * np.float32(1.1)
  np.testing.assert_allclose(np.asarray(trainer.act(norm, policy, jnp.asarray(obs))), pol.load_policy(PPO_POLICY)(obs),
                             atol=1e-5)
  assert np.isfinite(np.asarray(trainer.nets.value_network.apply(norm, value, jnp.asarray(obs)))).all()
