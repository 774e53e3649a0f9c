"""train.ppo: argument errors (one line, no traceback), batch adaptation, and a smoke run that trains,
checkpoints, resumes from the full training state, and exports a policy that NumPy runs like JAX."""

import contextlib
import dataclasses
import json
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import config as tconfig
from train import envs as train_envs
from train import ppo, run_config, run_folder, runner
from train.trainer import PPOLearner


def _cli_error(*argv, tmp_path):
  """The one-line message train.ppo exits with (in-process: argument errors come before any compile), run in
  tmp_path, where a bad input must leave no run folder behind."""
  with contextlib.chdir(tmp_path), pytest.raises(SystemExit) as e:
    ppo.main(list(argv))
  assert not (tmp_path / "runs").exists(), f"{argv} left a run folder"
  return str(e.value)


def test_arguments_are_validated(tmp_path):
  # Through the real CLI once: one line on stderr, no traceback.
  r = subprocess.run([sys.executable, "-m", "train.ppo", "--task", "flying"], capture_output=True, text=True,
                     cwd=tmp_path, env=dict(__import__("os").environ,
                                            PYTHONPATH=str(__import__("pathlib").Path(__file__).parents[1])))
  assert r.returncode != 0 and "Traceback" not in r.stderr
  assert r.stderr.strip().splitlines()[-1].startswith("train.ppo: error: unknown task 'flying'")
  assert "unknown task 'flying'" in _cli_error("--task", "flying", tmp_path=tmp_path)
  assert "unknown mode 'medium'" in _cli_error("--mode", "medium", tmp_path=tmp_path)
  assert "--timesteps must be > 0" in _cli_error("--timesteps", "0", tmp_path=tmp_path)
  assert "--init-noise-std must be > 0" in _cli_error("--init-noise-std", "0", tmp_path=tmp_path)
  assert "cannot be used with batch_size" in _cli_error("--envs", "3", "--batch-size", "4", "--num-minibatches", "2",
                                                          tmp_path=tmp_path)
  assert "no checkpoint in" in _cli_error("--resume", "--out", str(tmp_path / "empty"), tmp_path=tmp_path)
  assert "--seeds expects comma-separated integers" in _cli_error("--seeds", "1,b", tmp_path=tmp_path)
  assert "--seeds needs distinct integers" in _cli_error("--seeds", "1,1", tmp_path=tmp_path)
  assert "--probe-envs must be >= 0" in _cli_error("--probe-envs", "-1", tmp_path=tmp_path)
  assert "--time-limit must be > 0" in _cli_error("--time-limit", "0", tmp_path=tmp_path)
  assert "--ckpt-seconds must be > 0" in _cli_error("--ckpt-seconds", "0", tmp_path=tmp_path)
  assert "--ckpt-every and --epoch-updates >= 0" in _cli_error("--ckpt-every", "-1", tmp_path=tmp_path)
  assert "--reward" in _cli_error("--reward", "no_such_term=1", tmp_path=tmp_path)
  assert "--reward" in _cli_error("--reward", "s_pi=wide", tmp_path=tmp_path)
  assert "residual_box must be one of" in _cli_error("--ctrl", "residual_box=wide", tmp_path=tmp_path)
  assert "--residual-law: expected K,B[,A[,V]]" in _cli_error("--residual-law", "0.2", tmp_path=tmp_path)
  assert "--residual-law: expected K,B[,A[,V]]" in _cli_error("--residual-law", "0,nan", tmp_path=tmp_path)
  assert "--residual-law: expected K,B[,A[,V]]" in _cli_error("--residual-law", "0,0,a", tmp_path=tmp_path)
  (tmp_path / "file").write_text("")
  assert "cannot write --out" in _cli_error("--out", str(tmp_path / "file" / "run"), tmp_path=tmp_path)


def test_checkpoint_cadence():
  """--ckpt-every N counts epochs; the default (0) checkpoints by the clock, --ckpt-seconds after the last one.
  A run dict from before --ckpt-seconds (ckpt_every 1) keeps checkpointing every epoch."""
  due = run_folder.checkpoint_due
  run = lambda **kw: dataclasses.replace(run_config.RunConfig(), **kw)  # noqa: E731
  assert [due(run(ckpt_every=3), e, 0.0) for e in range(1, 7)] == [False, False, True, False, False, True]
  by_clock = run(ckpt_every=0, ckpt_seconds=60.0)
  assert not due(by_clock, 5, 59.9) and due(by_clock, 1, 60.0)
  secs = run_folder.CKPT_SECONDS
  assert due(run(ckpt_every=0), 1, secs) and not due(run(ckpt_every=0), 1, secs - 1)
  old = {k: v for k, v in run_config.RunConfig().to_dict().items() if k not in ("ckpt_every", "ckpt_seconds")}
  assert all(due(run(ckpt_every=1), e, 0.0) for e in range(1, 4)) and due(run_config.RunConfig.from_dict(old), 7, 0.0)
  assert ppo.parse_args([]).ckpt_every == 0 and ppo.parse_args([]).ckpt_seconds == run_folder.CKPT_SECONDS


def test_compare_arguments_are_validated(tmp_path):
  from eval import compare

  for argv, msg in ((["--episodes", "0"], "--episodes must be >= 1"), (["--bootstrap", "10"], "--bootstrap must be"),
                    (["--out", str(tmp_path / "f" / "x")], "cannot write --out"),
                    (["--policy", str(tmp_path / "missing.npz")], "policy file not found")):
    (tmp_path / "f").write_text("")
    full = ["--policy", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o")] + argv
    with pytest.raises(SystemExit, match=msg):
      compare.main(full)


def test_reward_overrides_reach_the_training_env_only(tmp_path):
  """--reward s_pi=0.1 changes the training env's reward (recorded in the run); an evaluation rebuilds the
  policy's dynamics (controller, solver) but scores with the task's own reward."""
  from mjx_draco import env as env_mod

  run = ppo.resolve(ppo.parse_args(["--reward", "s_pi=0.1", "--reward", "w_res_xy=0.5", "--out", str(tmp_path / "r")]))
  assert run.reward == {"s_pi": 0.1, "w_res_xy": 0.5}
  env = env_mod.make(run.task, mode=run.mode, **train_envs.env_overrides(run))
  assert (env.rew.s_pi, env.rew.w_res_xy, env.rew.w_pi) == (0.1, 0.5, env_mod.make("forward").rew.w_pi)
  assert env.config_dict()["reward"]["s_pi"] == 0.1
  assert "s_pi" not in env_mod.dynamics_overrides(env.config_dict())
  # --residual-law (a list that may start with a negative gain) reaches the training env and the exported config
  run = ppo.resolve(ppo.parse_args(["--residual-law", "-0.02,0,0.05,0.45", "--out", str(tmp_path / "l")]))
  assert run.residual_law == (-0.02, 0.0, 0.05, 0.45)
  env = env_mod.make(run.task, mode=run.mode, **train_envs.env_overrides(run))
  np.testing.assert_array_equal(env.law, np.float32([-0.02, 0.0, 0.05, 0.45]))
  assert env_mod.dynamics_overrides(env.config_dict())["residual_law"] == (-0.02, 0.0, 0.05, 0.45)
  # The named recipes. 'paper' (the default): the authors' MPC unchanged, all three components, no law, std 0.5 and
  # its budget; 'tuned': x alone over an MPC whose remaining time follows the command's lag and whose box reaches
  # 0.30 m, std 0.1. A flag given wins over the recipe's value; the run records the recipe by name and in full.
  fwd = ppo.resolve(ppo.parse_args(["--out", str(tmp_path / "n")]))
  assert fwd.residual_law == () and fwd.components == ("x", "y", "yaw")
  assert fwd.ctrl == {"t_extra_speed": [0.0, 0.0], "mpc_cfg": {"u_x_max": 0.25}}
  assert fwd.ppo.init_noise_std == 0.5 and fwd.recipe.name == "paper"
  env = env_mod.make(fwd.task, mode=fwd.mode, **train_envs.env_overrides(fwd))
  assert env.ctrl.cfg.t_extra_speed == (0.0, 0.0) and env.ctrl.mpc.cfg.u_x_max == 0.25
  assert list(env.action_mask) == [1.0, 1.0, 1.0]
  tuned = ppo.resolve(ppo.parse_args(["--recipe", "tuned", "--out", str(tmp_path / "tu")]))
  assert tuned.residual_law == () and tuned.components == ("x",) and tuned.recipe.name == "tuned"
  assert tuned.ctrl == {"t_extra_speed": [0.08, 0.4], "mpc_cfg": {"u_x_max": 0.3}}
  assert tuned.ppo.init_noise_std == 0.1
  env = env_mod.make(tuned.task, mode=tuned.mode, **train_envs.env_overrides(tuned))
  assert env.cfg.action_components == ("x",) and list(env.action_mask) == [1.0, 0.0, 0.0]
  assert env.ctrl.cfg.t_extra_speed == (0.08, 0.4) and env.ctrl.cfg.mpc_cfg.u_x_max == 0.3
  assert env.ctrl.mpc.cfg.u_x_max == 0.3  # the MPC the controller built, not only its config
  assert env_mod.dynamics_overrides(env.config_dict())["ctrl_cfg"] == env.ctrl.cfg  # what a policy keeps
  mixed = ppo.resolve(ppo.parse_args(["--recipe", "tuned", "--init-noise-std", "0.3", "--components", "x,y",
                                      "--ctrl", "mpc_cfg.u_x_max=0.25", "--out", str(tmp_path / "mx")]))
  assert mixed.ppo.init_noise_std == 0.3 and mixed.components == ("x", "y")
  assert mixed.ctrl == {"t_extra_speed": [0.08, 0.4], "mpc_cfg": {"u_x_max": 0.25}}
  with pytest.raises(SystemExit, match="forward-walking recipe"):
    ppo.resolve(ppo.parse_args(["--recipe", "tuned", "--task", "lateral", "--out", str(tmp_path / "bad")]))
  assert not (tmp_path / "bad").exists()
  with pytest.raises(SystemExit, match="t_extra_speed"):
    ppo.resolve(ppo.parse_args(["--ctrl", "t_extra_speed=[-1,0]", "--out", str(tmp_path / "bad")]))
  assert not (tmp_path / "bad").exists()
  lat = ppo.resolve(ppo.parse_args(["--task", "lateral", "--out", str(tmp_path / "lat")]))
  assert lat.residual_law == () and lat.components == ("x", "y", "yaw") and lat.ctrl == {}
  over = env_mod.dynamics_overrides(env_mod.make("forward", **train_envs.env_overrides(fwd)).config_dict())
  assert "residual_law" not in over and "action_components" not in over
  # --cmd-tilt reaches the training env's draw (its spec), not the evaluation's dynamics; a negative one is refused
  tilt = ppo.resolve(ppo.parse_args(["--cmd-tilt", "2", "--out", str(tmp_path / "t")]))
  env = env_mod.make(tilt.task, mode=tilt.mode, **train_envs.env_overrides(tilt))
  assert float(env.spec()["tilt"]) == 2.0 and float(env_mod.make("forward").spec()["tilt"]) == 0.0
  assert "cmd_tilt" not in env_mod.dynamics_overrides(env.config_dict())
  with pytest.raises(SystemExit):
    ppo.resolve(ppo.parse_args(["--cmd-tilt", "-1", "--out", str(tmp_path / "bad")]))
  assert not (tmp_path / "bad").exists()


def test_batch_adaptation():
  assert tconfig.adapt_batch(4096, 8, 16_000_000) == (256, 16)  # 8-step unrolls: 32768 samples per update
  d = tconfig.ppo_config()  # the defaults at 4096 envs are what adapt_batch picks for them
  assert tconfig.adapt_batch(4096, d.unroll_length, 16_000_000) == (d.batch_size, d.num_minibatches) == (64, 64)
  for envs, steps in ((8, 2000), (3, 100), (1, 8), (1000, 10**7), (6, 50)):
    bs, nmb = tconfig.adapt_batch(envs, 8, steps)
    assert tconfig.batch_error(envs, bs, nmb) is None
    assert bs * nmb * 8 <= max(steps, envs * 8)  # no more samples per update than the run asks for
  assert tconfig.batch_error(3, 4, 2) is not None


class _Counter:
  """A brax Env of no physics (obs = a step count), cheap to compile: what brax's wrappers do with it
  is what they do with DracoEnv."""

  def __new__(cls):
    from brax.envs import base

    class Env(base.Env):
      observation_size, action_size, backend = 1, 1, "none"

      def reset(self, rng):
        return base.State(pipeline_state=jnp.zeros(()), obs=jnp.zeros(1), reward=jnp.zeros(()),
                          done=jnp.zeros(()), metrics={}, info={})

      def step(self, state, action):
        return state.replace(pipeline_state=state.pipeline_state + 1, obs=state.obs + 1)

    return Env()


def test_stagger_spreads_first_episodes():
  """--stagger: every env's first episode is truncated after episode_length - draw steps (brax's own
  EpisodeWrapper + AutoResetWrapper do the cutting), the draws are spread and reproducible, and the
  second episode runs the full length."""
  from brax.envs.wrappers import training as wrappers

  length, n = 10, 64
  env = wrappers.wrap(_Counter(), episode_length=length, action_repeat=1)
  keys = jax.random.split(jax.random.PRNGKey(3), n)
  reset = jax.jit(lambda k: train_envs.stagger_reset(env.reset, k, episode_length=length))
  st = reset(keys)
  draw = np.asarray(st.info["steps"]).astype(int)
  np.testing.assert_array_equal(draw, np.asarray(reset(keys).info["steps"]).astype(int))
  assert draw.min() >= 0 and draw.max() < length and len(set(draw)) >= 8  # 64 draws over 10 values
  assert np.all(np.asarray(env.reset(keys).info["steps"]) == 0)  # the plain reset starts in phase

  step = jax.jit(env.step)
  done, trunc = [], []
  for _ in range(2 * length):
    st = step(st, jnp.zeros((n, 1)))
    done.append(np.asarray(st.done))
    trunc.append(np.asarray(st.info["truncation"]))
  done, trunc = np.array(done), np.array(trunc)
  first = done.argmax(0) + 1  # steps until the first episode ended
  np.testing.assert_array_equal(first, length - draw)
  assert np.all(trunc[first - 1, np.arange(n)] == 1)  # a time limit, not a fall
  second = np.array([np.flatnonzero(done[:, i])[1] + 1 for i in range(n)]) - first
  np.testing.assert_array_equal(second, length)


def _toy_env(obs_reward_switch):
  """A brax Env of no physics: the state is a step count t; obs_reward_switch(t, action) -> (obs (2,), reward,
  switch) gives what a step shows (`switch`: the leg-switch metric DracoEnv reports)."""
  from brax.envs import base

  class Env(base.Env):
    observation_size, action_size, backend, episode_length, metric_names = 2, 3, "none", 50, ("switch",)

    def reset(self, rng):
      z = jnp.zeros(())
      return base.State(pipeline_state=z, obs=jnp.zeros(2), reward=z, done=z, metrics={"switch": z}, info={})

    def step(self, state, action):
      t = state.pipeline_state + 1
      obs, reward, switch = obs_reward_switch(t, action)
      return state.replace(pipeline_state=t, obs=obs, reward=reward, metrics={"switch": switch})

    def config_dict(self):  # what train.ppo exports with the policy
      return dict(env=dict(task="forward", mode="high"), obs_layout=["t", "zero"], residual_scale=[1.0] * 3)

  return Env()


def _Tick():
  """A toy env whose 'footstep' ends every 3 steps."""
  return _toy_env(lambda t, a: (jnp.stack([t, 0.0 * t]), -jnp.sum(a ** 2), (t % 3 == 0).astype(jnp.float32)))


@pytest.mark.parametrize("noise", ["footstep", "step"])
def test_exploration_noise_and_probes(noise, tmp_path):
  """--noise footstep holds the exploration draw from one leg switch to the next (redrawn right after it);
  --noise step draws anew every step; the probe envs take exactly the zero residual and the mean action."""
  args = ppo.parse_args(["--envs", "4", "--unroll-length", "12", "--batch-size", "4", "--num-minibatches", "1",
                         "--timesteps", "96", "--probe-envs", "2", "--no-stagger", "--noise", noise,
                         "--init-noise-std", "0.5", "--out", str(tmp_path / "run")])
  trainer = PPOLearner(ppo.resolve(args), env=_Tick())
  ts = trainer.init_state(jax.random.PRNGKey(0))
  bias = jnp.array([0.3, -0.2, 0.1])  # a non-zero mean action
  pol = jax.tree_util.tree_map_with_path(
      lambda p, x: bias if "Dense_0" in jax.tree_util.keystr(p) and "bias" in jax.tree_util.keystr(p) else x,
      ts.params.policy)
  st = trainer.reset_envs(jax.random.PRNGKey(1))
  step = jax.jit(lambda env, k: trainer._actor_step(ts.normalizer_params, pol, env, k))
  acts, raws = [], []
  for i in range(9):
    st, tr = step(st, jax.random.PRNGKey(10 + i))
    acts.append(np.asarray(tr.action))
    raws.append(np.asarray(tr.extras["policy_extras"]["raw_action"]))
  acts, raws = np.array(acts), np.array(raws)  # (steps, 4 + 2 + 2 envs, 3)
  np.testing.assert_array_equal(acts[:, 4:6], 0.0)  # zero-residual probes
  np.testing.assert_allclose(acts[:, 6:], np.broadcast_to(np.asarray(bias), (9, 2, 3)), atol=1e-6)  # deterministic
  train = raws[:, :4]
  assert np.abs(train - np.asarray(bias)).std() > 0.2  # exploring, about --init-noise-std
  same = np.abs(np.diff(train, axis=0)).max(axis=(1, 2)) < 1e-7  # step i -> i + 1 kept the draw
  if noise == "footstep":  # switches after steps 3, 6 (the metric of the state the action is taken in)
    np.testing.assert_array_equal(same, [True, True, False, True, True, False, True, True])
  else:
    assert not same.any()


def _trainer(tmp_path, env, *extra):
  args = ppo.parse_args(["--envs", "4", "--unroll-length", "12", "--batch-size", "4", "--num-minibatches", "1",
                         "--timesteps", "96", "--probe-envs", "2", "--no-stagger", "--out", str(tmp_path / "run"),
                         *extra])
  return PPOLearner(ppo.resolve(args), env=env)


def test_one_policy_is_a_population_of_one(tmp_path):
  """The policy axis is always there: one policy's keys stacked give its trees with a leading axis of 1, and one
  compiled (vmapped) epoch; its key alone gives the same trees without the axis (eval.bench's and these tests'
  calls), bit for bit, through the same program; train.ppo's loop holds the axis and returns the state without."""
  from train import run_folder as rf

  trainer = _trainer(tmp_path, _Tick())
  k0, k1, k2 = (jax.random.PRNGKey(i) for i in range(3))
  ts, st = trainer.init_state(k0[None]), trainer.reset_envs(k1[None])
  assert {np.shape(x)[0] for x in jax.tree_util.tree_leaves((ts, st))} == {1}
  ts, st, stats = trainer.epoch(ts, st, k2[None])
  assert {np.shape(x)[0] for x in jax.tree_util.tree_leaves((ts, st, stats))} == {1}
  alone = trainer.epoch(trainer.init_state(k0), trainer.reset_envs(k1), k2)
  for a, b in zip(jax.tree_util.tree_leaves(alone), jax.tree_util.tree_leaves(rf.member((ts, st, stats), 0))):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert trainer._epoch._cache_size() == 1 and trainer.epoch_traces == 1


def test_footstep_noise_is_redrawn_at_an_episode_reset(tmp_path):
  """--noise footstep in a toy env whose footsteps never end but whose episodes do (every 4 steps, brax's time
  limit): the training envs' draw changes right after each reset and only then."""
  env = _toy_env(lambda t, a: (jnp.stack([t, 1.0]), 0.0 * t, jnp.zeros(())))
  env.episode_length = 4
  trainer = _trainer(tmp_path, env, "--noise", "footstep", "--init-noise-std", "0.5")
  ts = trainer.init_state(jax.random.PRNGKey(0))
  st = trainer.reset_envs(jax.random.PRNGKey(1))
  step = jax.jit(lambda env, k: trainer._actor_step(ts.normalizer_params, ts.params.policy, env, k))
  raws, dones = [], []
  for i in range(10):
    st, tr = step(st, jax.random.PRNGKey(20 + i))
    raws.append(np.asarray(tr.extras["policy_extras"]["raw_action"])[:4])
    dones.append(np.asarray(tr.discount)[:4] == 0.0)
  same = np.abs(np.diff(np.array(raws), axis=0)).max(axis=(1, 2)) < 1e-7  # step i -> i + 1 kept the draw
  np.testing.assert_array_equal(np.array(dones)[:, 0], [i % 4 == 3 for i in range(10)])  # steps 4 and 8 end one
  np.testing.assert_array_equal(same, [i % 4 != 3 for i in range(9)])


def test_probe_rewards_and_the_gain_sign(tmp_path):
  """The probe envs' logged rewards on a toy env where the zero residual earns 1 + c per step and the
  deterministic policy (mean action (0.3, -0.2, 0.1)) 1 + c - 0.14, c an env's own draw: the epoch's probe/*
  values are exactly those, and the gain policy - zero is -0.14 (a policy worse than the MPC shows a negative
  gain)."""
  from brax.envs import base

  class Env(base.Env):  # each env draws a bonus c in [0, 2) at reset; the reward is 1 + c - |a|^2
    observation_size, action_size, backend, episode_length, metric_names = 2, 3, "none", 4, ("switch",)

    def reset(self, rng):
      z = jnp.zeros(())
      c = 2.0 * jax.random.uniform(rng, ())
      return base.State(pipeline_state=jnp.stack([z, c]), obs=jnp.stack([z, c]), reward=z, done=z,
                        metrics={"switch": z}, info={})

    def step(self, state, action):
      t, c = state.pipeline_state[0] + 1, state.pipeline_state[1]
      return state.replace(pipeline_state=jnp.stack([t, c]), obs=jnp.stack([t, c]),
                           reward=1.0 + c - jnp.sum(action ** 2))

  # 2 updates in the epoch (its stats: sums of the counts, means of the rates), 3 whole episodes of 4 steps per env
  # in each update's 12 steps; a learning rate so small that the second update acts as the first
  trainer = _trainer(tmp_path, Env(), "--noise", "step", "--epoch-updates", "2", "--timesteps", "96",
                     "--init-noise-std", "1.0", "--learning-rate", "1e-9")
  ts = trainer.init_state(jax.random.PRNGKey(0))
  bias = jnp.array([0.3, -0.2, 0.1])
  pol = jax.tree_util.tree_map_with_path(
      lambda p, x: bias if "Dense_0" in jax.tree_util.keystr(p) and "bias" in jax.tree_util.keystr(p) else x,
      ts.params.policy)
  ts = ts.replace(params=ts.params.replace(policy=pol))
  envs = trainer.reset_envs(jax.random.PRNGKey(1))
  c = np.asarray(envs["st"].pipeline_state[:, 1])  # 4 training envs, 2 zero-residual probes, 2 policy probes
  np.testing.assert_array_equal(c[4:6], c[6:])  # the probe groups run the same episodes
  assert len(set(c.tolist())) == 6
  _, _, stats = trainer.epoch(ts, envs, jax.random.PRNGKey(2))
  row = runner.epoch_metrics(jax.device_get(stats))
  assert row["probe/zero_reward_per_step"] == pytest.approx(1.0 + c[4:6].mean(), abs=1e-6)
  assert row["probe/policy_reward_per_step"] == pytest.approx(0.86 + c[6:].mean(), abs=1e-6)
  assert row["probe/gain_per_step"] == pytest.approx(-0.14, abs=1e-6)
  assert row["train/reward_per_step"] < -1.0  # the exploring envs: noise of std 1 costs about 3 per step
  # the episodes that ended: the 4 training envs' (not the probes'), each of 4 steps
  assert row["train/episodes"] == 24 and row["train/episode_length"] == 4.0
  assert row["train/episode_reward"] == pytest.approx(4 * row["train/reward_per_step"], rel=1e-5)


def test_epoch_metrics_and_history(tmp_path, capsys):
  """epoch_metrics: episode sums over the episodes that ended, losses and counts renamed, the gain policy - zero;
  load_history keeps the rows up to the checkpoint's env steps (and those before a torn line) and rewrites the
  file; env_steps joins the two 32-bit halves."""
  stats = {"episodes": 4.0, "sum_reward": 10.0, "length": 80.0, "reward/ly": 2.0, "switch": 12.0,
           "reward_per_step": 0.25, "loss/total": 1.5, "count/nonfinite": 3.0, "probe/zero_reward_per_step": 0.5,
           "probe/policy_reward_per_step": 0.75}
  row = runner.epoch_metrics(stats)
  assert row == {"train/reward_per_step": 0.25, "train/episodes": 4.0, "train/loss/total": 1.5,
                 "train/nonfinite": 3.0, "probe/zero_reward_per_step": 0.5, "probe/policy_reward_per_step": 0.75,
                 "probe/gain_per_step": 0.25, "train/episode_reward": 2.5, "train/episode_length": 20.0,
                 "reward/ly": 0.5, "episode/switch": 3.0}
  none = runner.epoch_metrics(dict(stats, episodes=0.0))
  assert "train/episode_reward" not in none and none["train/episodes"] == 0.0
  import types

  from brax.training import types as brax_types

  count = brax_types.UInt64(hi=np.uint32(1), lo=np.uint32(5))
  assert run_folder.env_steps(types.SimpleNamespace(env_steps=count)) == 2**32 + 5
  path = tmp_path / "metrics.jsonl"
  path.write_text("".join(json.dumps(dict(env_steps=s)) + "\n" for s in (64, 128, 192)))
  assert [r["env_steps"] for r in run_folder.load_history(tmp_path, 128)] == [64, 128]
  assert [json.loads(x)["env_steps"] for x in path.read_text().splitlines()] == [64, 128]
  path.write_text(path.read_text() + '{"env_st\n' + json.dumps(dict(env_steps=192)) + "\n")
  assert [r["env_steps"] for r in run_folder.load_history(tmp_path, 1000)] == [64, 128]
  assert "an unreadable line after 2 rows" in capsys.readouterr().err
  assert run_folder.load_history(tmp_path / "none", 10) == []


def test_resumed_run_compiles_its_epoch_once(tmp_path, monkeypatch):
  """A run resumed from its checkpoint (training state, key and env states restored by orbax) calls the epoch with
  inputs typed and placed as a fresh run's (orbax's arrays come committed to a device): one compilation in the
  resumed program, as in the fresh one. (That it continues exactly: test_train_resume_export.)"""
  def run(out, steps, *extra):
    argv = ["--envs", "4", "--unroll-length", "4", "--batch-size", "4", "--num-minibatches", "1", "--timesteps",
            str(steps), "--epoch-updates", "1", "--probe-envs", "2", "--no-progress", "--out",
            str(out), *extra]
    return ppo.train(ppo.resolve(ppo.parse_args(argv)), progress=False, env=_Tick())

  from train import run_folder

  monkeypatch.setattr(run_folder, "plot_curve", lambda *a, **k: None)  # matplotlib: seconds, and not the point here
  trainer, _, _ = run(tmp_path / "r", 32)
  assert trainer._epoch._cache_size() == 1 and trainer.epoch_traces == 1  # 2 epochs of 16 env steps
  trainer, _, hist = run(tmp_path / "r", 64, "--resume")
  assert [h["env_steps"] for h in hist] == [16, 32, 48, 64]
  assert trainer._epoch._cache_size() == 1 and trainer.epoch_traces == 1, trainer._epoch._cache_size()


def test_noise_schedule_sets_the_std_of_every_update(tmp_path):
  """--noise-schedule 0.6:0.1 anneals the exploration std linearly in env steps and does not learn it: every
  update acts and takes its loss with the schedule's std at the update's first env step (the loss metrics' mean
  std); the run's end holds the std at its last step. Without a schedule the std is learned: it moves off its start."""
  def run(extra):
    args = ppo.parse_args(["--envs", "8", "--unroll-length", "6", "--batch-size", "8", "--num-minibatches", "1",
                           "--timesteps", "192", "--epoch-updates", "1", "--probe-envs", "0", "--no-stagger",
                           "--noise", "step", "--init-noise-std", "0.6", "--learning-rate", "0.05",
                           "--out", str(tmp_path / "run")] + extra)
    trainer = PPOLearner(ppo.resolve(args), env=_Tick())  # reward -|a|^2: the gradient pushes the std down
    ts, st = trainer.init_state(jax.random.PRNGKey(0)), trainer.reset_envs(jax.random.PRNGKey(1))
    stds = []
    for i in range(4):  # 4 updates of 48 env steps
      ts, st, stats = trainer.epoch(ts, st, jax.random.PRNGKey(2 + i))
      stds.append(float(stats["loss/policy_dist_mean_std"]))
    return np.array(stds), np.exp(np.asarray(ts.params.policy["params"]["std_logparam"]["log_value"]))

  stds, final = run(["--noise-schedule", "0.6:0.1"])
  np.testing.assert_allclose(stds, 0.6 - 0.5 * np.arange(4) * 48 / 192, rtol=1e-5)  # 0.6, 0.475, 0.35, 0.225
  np.testing.assert_allclose(final, 0.1, rtol=1e-5)
  learned, _ = run([])
  assert np.abs(learned - 0.6).max() > 0.02  # learned: the same updates move it
  with pytest.raises(SystemExit, match="--noise-schedule"):
    ppo.resolve(ppo.parse_args(["--noise-schedule", "0.5"]))
  with pytest.raises(SystemExit, match="must be > 0"):
    ppo.resolve(ppo.parse_args(["--noise-schedule", "0.5:0"]))


def test_nonfinite_steps_are_reset_and_counted(tmp_path):
  """An env whose observation turns NaN (every 4th step of this toy env) is ended and restarted within the
  step; the transition carries reward 0 and a finite observation, the update stays finite, and the epoch
  counts every such step (training and probe envs)."""
  blowup = _toy_env(lambda t, a: (jnp.stack([t, jnp.where(t % 4 == 0, jnp.nan, 1.0)]), 1.0 - jnp.sum(a ** 2),
                                  jnp.zeros(())))  # one entry of the observation NaN: enough
  args = ppo.parse_args(["--envs", "4", "--unroll-length", "12", "--batch-size", "4", "--num-minibatches", "1",
                         "--timesteps", "96", "--probe-envs", "2", "--no-stagger", "--out", str(tmp_path / "run")])
  trainer = PPOLearner(ppo.resolve(args), env=blowup)
  ts = trainer.init_state(jax.random.PRNGKey(0))
  st = trainer.reset_envs(jax.random.PRNGKey(1))
  step = jax.jit(lambda env, k: trainer._actor_step(ts.normalizer_params, ts.params.policy, env, k))
  for i in range(4):
    st, tr = step(st, jax.random.PRNGKey(i))
  assert np.isfinite(np.asarray(tr.next_observation)).all() and (np.asarray(tr.reward) == 0.0).all()
  assert (np.asarray(tr.discount) == 0.0).all() and (np.asarray(st["st"].pipeline_state) == 0.0).all()
  ts2, _, stats = trainer.epoch(ts, trainer.reset_envs(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
  assert float(stats["count/nonfinite"]) == 3 * (4 + 2 * 2)  # steps 4, 8, 12 of every env
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(ts2.params))
  assert runner.epoch_metrics(stats)["train/nonfinite"] == 24.0


def test_checkpoint_of_an_older_env_layout_restores_the_training_state(tmp_path):
  """A checkpoint whose env states have another layout than this code's (older code, one leaf fewer) still
  resumes: the training state, key and epoch come back exactly, the env states are dropped (None: new
  episodes); the same layout gives the env states back."""
  rng = np.random.default_rng(0)
  ts = dict(w=rng.normal(size=(3, 4)).astype(np.float32), n=np.int32(7))
  key = jax.random.PRNGKey(3)
  old_env = dict(q=rng.normal(size=(5, 2)).astype(np.float32), t=np.arange(5, dtype=np.float32))
  new_env = dict(old_env, mask=np.ones((5, 3), np.float32))  # the leaf added since
  run_folder.save_checkpoint(run_folder.manager(tmp_path / "old"), 4, ts, key, old_env)
  run_folder.save_checkpoint(run_folder.manager(tmp_path / "same"), 4, ts, key, new_env)
  tmpl = jax.tree_util.tree_map(np.zeros_like, ts)
  shape = jax.eval_shape(lambda: jax.tree_util.tree_map(jnp.asarray, new_env))
  ts2, key2, epoch, env = run_folder.restore_checkpoint(run_folder.manager(tmp_path / "old"), tmpl, key, shape)
  assert epoch == 4 and env is None and int(ts2["n"]) == 7
  np.testing.assert_array_equal(np.asarray(ts2["w"]), ts["w"])
  np.testing.assert_array_equal(np.asarray(key2), np.asarray(key))
  _, _, _, env = run_folder.restore_checkpoint(run_folder.manager(tmp_path / "same"), tmpl, key, shape)
  np.testing.assert_array_equal(np.asarray(env["mask"]), 1.0)
  np.testing.assert_array_equal(np.asarray(env["q"]), old_env["q"])


def test_damaged_checkpoints_are_reported_in_one_line(tmp_path, capfd):
  """Every checkpoint damaged: one CheckpointError naming each and why, and nothing else on stderr (orbax's own
  logging of every file it failed to read is silenced). A damaged newest one above a good one: one line."""
  ts = dict(w=np.arange(12, dtype=np.float32).reshape(3, 4))
  key = jax.random.PRNGKey(3)
  env = dict(q=np.ones((5, 2), np.float32))
  shape = jax.eval_shape(lambda: jax.tree_util.tree_map(jnp.asarray, env))

  def damage(folder, step):
    for f in (folder / "checkpoints" / str(step)).rglob("*"):
      if f.is_file() and f.stat().st_size > 10:
        f.write_bytes(f.read_bytes()[:10])

  for name in ("all", "newest"):
    mgr = run_folder.manager(tmp_path / name)
    for e in (1, 2):
      run_folder.save_checkpoint(mgr, e, ts, key, env)
  damage(tmp_path / "all", 1)
  damage(tmp_path / "all", 2)
  damage(tmp_path / "newest", 2)
  capfd.readouterr()
  with pytest.raises(run_folder.CheckpointError) as e:
    run_folder.restore_checkpoint(run_folder.manager(tmp_path / "all"), ts, key, shape)
  msg = str(e.value)
  assert "none of the checkpoints [1, 2]" in msg and "1: " in msg and "; 2: " in msg and "\n" not in msg, msg
  assert capfd.readouterr().err == ""
  ts2, _, epoch, env2 = run_folder.restore_checkpoint(run_folder.manager(tmp_path / "newest"), ts, key, shape)
  err = capfd.readouterr().err.strip().splitlines()
  assert epoch == 1 and len(err) == 1 and "checkpoint 2 " in err[0] and "taking checkpoint 1" in err[0], err
  assert run_folder.manager(tmp_path / "newest").all_steps() == [1]  # the damaged one is deleted: the run rewrites it
  np.testing.assert_array_equal(np.asarray(ts2["w"]), ts["w"])
  np.testing.assert_array_equal(np.asarray(env2["q"]), env["q"])


_RUNS = {}  # the single-seed run of test_train_resume_export, for the population test


@pytest.mark.slow
def test_train_resume_export(tmp_path):
  out = tmp_path / "run"
  base = ["--envs", "2", "--unroll-length", "4", "--batch-size", "8", "--num-minibatches", "2", "--episode-length",
          "20", "--epoch-updates", "1", "--no-progress", "--out", str(out), "--seed", "1", "--stagger"]
  trainer, ts1, _ = ppo.train(ppo.resolve(ppo.parse_args(base + ["--timesteps", "128"])), progress=False)
  assert trainer._epoch._cache_size() == 1  # 2 epochs of one 64-sample update, one compile
  _RUNS["seed1"] = (base, jax.device_get(ts1.params.policy))
  _RUNS["seed1_first_row"] = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])["train/reward_per_step"]
  for f in ("policy.npz", "config.json", "learning_curve.png", "metrics.jsonl"):
    assert (out / f).exists(), f
  rows = [json.loads(r) for r in (out / "metrics.jsonl").read_text().splitlines()]
  assert [r["env_steps"] for r in rows] == [64, 128]
  assert all(np.isfinite(r["train/reward_per_step"]) for r in rows)
  assert any(k.startswith("reward/") for k in rows[-1])  # reward terms reach the logs
  assert list((out / "tb").iterdir())

  # The checkpoint holds the full training state: restore it into a fresh trainer and compare.
  run = json.loads((out / "config.json").read_text())["run"]
  assert run["stagger"]  # kept for --resume
  trainer = PPOLearner(run)
  template = trainer.init_state(jax.random.PRNGKey(0))
  ts, key, epoch, _ = run_folder.restore_checkpoint(run_folder.manager(out), template, jax.random.PRNGKey(0),
                                           jax.eval_shape(trainer.reset_envs, jax.random.PRNGKey(0)))
  assert epoch == 2 and run_folder.env_steps(ts) == 128
  adam = ts.optimizer_state[1][0]
  assert int(adam.count) == 2 * run["ppo"]["num_updates_per_batch"] * run["ppo"]["num_minibatches"]
  assert float(jnp.abs(adam.mu.policy["params"]["Dense_0"]["kernel"]).max()) > 0
  assert run_folder.env_steps(template) == 0

  # NumPy inference of the exported policy == brax's JAX policy of the checkpointed params.
  from mjx_draco import policy as pol

  p = pol.load_policy(out / "policy.npz")
  assert p.observation_size == trainer.env.observation_size and p.task == "forward" and p.mode == "high"
  obs = np.asarray(jax.vmap(trainer.env.reset)(jax.random.split(jax.random.PRNGKey(5), 64)).obs)
  obs = obs + np.random.default_rng(0).normal(size=obs.shape).astype(np.float32) * np.abs(obs).mean(0)
  a_jax = np.clip(np.asarray(pol.jax_inference(trainer.nets, trainer.params(ts))(jnp.asarray(obs))), -1, 1)
  np.testing.assert_allclose(p(obs), a_jax, atol=1e-5)
  assert np.abs(a_jax).max() > 0  # trained: no longer the zero residual

  # Resume continues from the checkpoint (step count, epoch); --time-limit ends it after one epoch of the four.
  assert ppo.main(["--resume", "--out", str(out), "--timesteps", "384", "--no-progress", "--time-limit", "1e-3"]) == 0
  rows = [json.loads(r) for r in (out / "metrics.jsonl").read_text().splitlines()]
  assert [r["env_steps"] for r in rows] == [64, 128, 192] and rows[-1]["epoch"] == 3
  ts2, _, epoch2, _ = run_folder.restore_checkpoint(run_folder.manager(out), template, jax.random.PRNGKey(0),
                                           jax.eval_shape(trainer.reset_envs, jax.random.PRNGKey(0)))
  assert epoch2 == 3 and int(ts2.optimizer_state[1][0].count) == 3 * 10 * run["ppo"]["num_minibatches"]
  with pytest.raises(SystemExit, match="already holds a run"):
    ppo.main(base + ["--timesteps", "128"])
  # Exact continuation: the checkpoint holds the env states and the key, so 128 steps + resume to 192 is the
  # uninterrupted 192-step run.
  straight = tmp_path / "straight"
  argv = list(base)
  argv[argv.index("--out") + 1] = str(straight)
  _, ts_straight, _ = ppo.train(ppo.resolve(ppo.parse_args(argv + ["--timesteps", "192"])), progress=False)
  for a, b in zip(jax.tree_util.tree_leaves(ts2.params), jax.tree_util.tree_leaves(ts_straight.params)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6)

  # A copy resumed with --out COPY continues in the copy and leaves the original byte for byte; a damaged
  # newest checkpoint is reported in one line and the older one taken.
  import hashlib
  import shutil

  copy = tmp_path / "copy"
  shutil.copytree(out, copy)
  digest = lambda root: {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()  # noqa: E731
                         for f in sorted(root.rglob("*")) if f.is_file()}
  before = digest(out)
  for f in (copy / "checkpoints" / "3").rglob("*"):
    if f.is_file() and f.stat().st_size > 10:
      f.write_bytes(f.read_bytes()[:10])
  # SIGTERM (what `timeout` and schedulers send) ends the run after the epoch in flight, checkpointed.
  import signal
  import time

  proc = subprocess.Popen([sys.executable, "-m", "train.ppo", "--resume", "--out", str(copy), "--timesteps", "64000",
                           "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=dict(__import__("os").environ,
                                   PYTHONPATH=str(__import__("pathlib").Path(__file__).parents[1])))
  deadline = time.time() + 600
  while len((copy / "metrics.jsonl").read_text().splitlines()) < 4 and proc.poll() is None and time.time() < deadline:
    time.sleep(0.2)  # after the damaged checkpoint 3 it rewinds to 128 steps: wait for 2 new epochs
  proc.send_signal(signal.SIGTERM)
  stdout, stderr = proc.communicate(timeout=300)
  assert proc.returncode == 0, stderr[-3000:]
  notes = [ln for ln in stderr.splitlines() if "does not restore" in ln]
  assert len(notes) == 1 and "checkpoint 3 " in notes[0], stderr[-3000:]
  assert "stopped by signal SIGTERM" in stdout, stdout[-2000:]
  rows = [json.loads(x) for x in (copy / "metrics.jsonl").read_text().splitlines()]
  steps = [x["env_steps"] for x in rows]
  assert steps[:4] == [64, 128, 192, 256] and steps == list(range(64, 64 * len(steps) + 1, 64)) and steps[-1] < 64000
  ts3, _, epoch3, _ = run_folder.restore_checkpoint(run_folder.manager(copy), template, jax.random.PRNGKey(0),
                                           jax.eval_shape(trainer.reset_envs, jax.random.PRNGKey(0)))
  assert run_folder.env_steps(ts3) == steps[-1] and epoch3 == len(steps)  # the last epoch logged is the one saved
  assert json.loads((copy / "config.json").read_text())["run"]["out"] == str(copy)
  assert digest(out) == before


@pytest.mark.slow
def test_seeds_train_in_one_program(tmp_path):
  """--seeds 1,2: two policies in one compiled program, a folder each; seed 1's policy is the one the plain
  single-seed run of seed 1 trains (vmapped arithmetic, float tolerance), seed 2's another; resume continues both."""
  first = lambda d: json.loads((d / "metrics.jsonl").read_text().splitlines()[0])  # noqa: E731
  if "seed1" not in _RUNS:
    single = tmp_path / "single"
    base = ["--envs", "2", "--unroll-length", "4", "--batch-size", "8", "--num-minibatches", "2", "--episode-length",
            "20", "--epoch-updates", "1", "--no-progress", "--out", str(single), "--seed", "1", "--stagger"]
    _, ts1, _ = ppo.train(ppo.resolve(ppo.parse_args(base + ["--timesteps", "128"])), progress=False)
    _RUNS["seed1"] = (base, jax.device_get(ts1.params.policy))
    _RUNS["seed1_first_row"] = first(single)["train/reward_per_step"]
  base, single_params = _RUNS["seed1"]
  out = tmp_path / "pop"
  i = base.index("--seed")
  argv = base[:i] + base[i + 2:]
  argv[argv.index("--out") + 1] = str(out)
  trainer, ts, hist = ppo.train(ppo.resolve(ppo.parse_args(argv + ["--seeds", "1,2", "--timesteps", "128"])),
                                progress=False)
  assert trainer._epoch._cache_size() == 1 and len(hist) == 2
  for k in (1, 2):
    for f in ("policy.npz", "config.json", "learning_curve.png", "metrics.jsonl"):
      assert (out / f"seed{k}" / f).exists(), (k, f)
  assert (out / "learning_curves.png").exists() and (out / "config.json").exists()
  # The first epoch's rollouts (initial parameters, same keys) are the single run's; after the updates the
  # parameters agree up to Adam's sign-sensitive first steps (float rounding differs under vmap).
  assert first(out / "seed1")["train/reward_per_step"] == pytest.approx(_RUNS["seed1_first_row"], rel=1e-5)
  pop = jax.device_get(ts.params.policy)
  flat1, flat_pop = jax.tree_util.tree_leaves(single_params), jax.tree_util.tree_leaves(pop)
  init = jax.tree_util.tree_leaves(jax.device_get(trainer._init_one(jax.random.split(jax.random.PRNGKey(1))[0])
                                                  .params.policy))
  step1 = np.concatenate([(a - c).ravel() for a, c in zip(flat1, init)])  # what the single run learned
  d1 = np.concatenate([(b[0] - a).ravel() for a, b in zip(flat1, flat_pop)])
  d2 = np.concatenate([(b[1] - a).ravel() for a, b in zip(flat1, flat_pop)])
  assert np.linalg.norm(step1) > 1e-2
  n1, n2 = np.linalg.norm(d1), np.linalg.norm(d2)
  assert n1 < 0.15 * np.linalg.norm(step1) < n2, (n1, n2)
  rows = [json.loads(r) for r in (out / "seed2" / "metrics.jsonl").read_text().splitlines()]
  assert "probe/gain_per_step" in rows[-1] and np.isfinite(rows[-1]["probe/zero_reward_per_step"])
  assert ppo.main(["--resume", "--out", str(out), "--timesteps", "192", "--no-progress"]) == 0
  for k in (1, 2):
    rows = [json.loads(r) for r in (out / f"seed{k}" / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [64, 128, 192]


@pytest.mark.slow
def test_compare_zero_policy_equals_baseline(tmp_path):
  """eval.compare runs the policies and the zero residual on the same distinct held-out episodes: a zero-weight
  policy gives the baseline's numbers exactly (difference 0, CI [0, 0]); a policy that always steps 5 cm further
  differs; two seeds are reported each and pooled; a mid-episode fall counts against survival."""
  from brax.training.acme import running_statistics

  from eval import compare
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  env = env_mod.make("forward", episode_length=24)
  nets = pol.make_networks(env.observation_size, 3, preprocess_observations_fn=running_statistics.normalize)
  k1, k2 = jax.random.split(jax.random.PRNGKey(0))
  params = (running_statistics.init_state(jax.ShapeDtypeStruct((env.observation_size,), jnp.float32)),
            nets.policy_network.init(k1), nets.value_network.init(k2))
  zero = pol.export_npz(tmp_path / "zero.npz", params, env.config_dict())
  pushed = jax.tree_util.tree_map_with_path(
      lambda path, x: jnp.array([1.0, 0.0, 0.0]) if "Dense_0" in jax.tree_util.keystr(path) and
      "bias" in jax.tree_util.keystr(path) else x, params[1])
  (tmp_path / "pop" / "seed3").mkdir(parents=True)
  (tmp_path / "pop" / "seed4").mkdir()
  pol.export_npz(tmp_path / "pop" / "seed3" / "policy.npz", params, env.config_dict())
  pol.export_npz(tmp_path / "pop" / "seed4" / "policy.npz", (params[0], pushed, params[2]), env.config_dict())
  common = ["--episodes", "3", "--commands", "0.0,0.4", "--episode-length", "24", "--bootstrap", "200"]
  assert compare.main(["--policy", str(tmp_path / "pop"), "--out", str(tmp_path / "c")] + common) == 0
  res = json.loads((tmp_path / "c" / "compare.json").read_text())
  assert res["names"] == ["seed3", "seed4"] and [r["command"] for r in res["rows"]] == [0.0, 0.4]
  for r in res["rows"]:
    z, a, b = r["zero_residual"], r["seed3"], r["seed4"]
    assert a["mean_return"] == z["mean_return"] and a["survival"] == z["survival"]
    assert a["diff_vs_zero"] == dict(mean=0.0, ci=[0.0, 0.0])
    assert b["mean_return"] != z["mean_return"] and b["diff_vs_zero"]["ci"][0] <= b["diff_vs_zero"]["mean"]
    assert z["return_ci"][0] <= z["mean_return"] <= z["return_ci"][1]
    assert r["seeds"]["diff_vs_zero"]["mean"] == pytest.approx(0.5 * b["diff_vs_zero"]["mean"])
  assert "| +0.40 |" in (tmp_path / "c" / "compare.md").read_text() and (tmp_path / "c" / "compare.png").exists()
  # A zero policy trained on the scripted law dx = +5 cm (train.ppo --residual-law 0,0.05: one full action unit)
  # walks exactly as the always-+1 policy on the plain env, and its zero residual stays the MPC alone.
  law_env = env_mod.make("forward", episode_length=24, residual_law=(0.0, 0.05))
  assert tuple(env_mod.dynamics_overrides(law_env.config_dict())["residual_law"]) == (0.0, 0.05)
  law = pol.export_npz(tmp_path / "law.npz", params, law_env.config_dict())
  assert compare.main(["--policy", str(law), "--out", str(tmp_path / "cl")] + common) == 0
  res_law = json.loads((tmp_path / "cl" / "compare.json").read_text())
  for r, q in zip(res_law["rows"], res["rows"]):  # equal up to float32 rounding (another batch size)
    assert r["zero_residual"]["mean_return"] == pytest.approx(q["zero_residual"]["mean_return"], rel=1e-5)
    assert r["policy"]["mean_return"] == pytest.approx(q["seed4"]["mean_return"], rel=1e-5)
    assert r["policy"]["survival"] == q["seed4"]["survival"]
    assert abs(r["policy"]["mean_return"] - r["zero_residual"]["mean_return"]) > 1e-3
    # the law alone runs beside them: a zero policy on top of it is the law exactly (the same batch)
    assert r["law_alone"]["mean_return"] == r["policy"]["mean_return"]
    assert r["policy"]["diff_vs_law"] == dict(mean=0.0, ci=[0.0, 0.0])
    assert r["law_alone"]["diff_vs_zero"]["mean"] == pytest.approx(r["policy"]["diff_vs_zero"]["mean"], abs=1e-6)
  assert res_law["residual_law"] == [0.0, 0.05] and "vs law" in (tmp_path / "cl" / "compare.md").read_text()
  # eval.recipes pairs the two evaluations episode by episode: the law recipe's one policy (the +5 cm walk) minus
  # the mean of the population's two seeds (the MPC and the +5 cm walk) is half the walk's gain over the MPC.
  from eval import recipes
  assert recipes.main([str(tmp_path / "cl"), str(tmp_path / "c"), "--out", str(tmp_path / "r"), "--bootstrap",
                       "200"]) == 0
  rr = json.loads((tmp_path / "r" / "recipes.json").read_text())
  assert rr["names"] == ["cl", "c"] and rr["seeds"] == dict(cl=["policy"], c=["seed3", "seed4"])
  for r, q, ql in zip(rr["rows"], res["rows"], res_law["rows"]):
    assert r["diff"]["mean"] == pytest.approx(q["seeds"]["diff_vs_zero"]["mean"], rel=1e-4)
    assert abs(r["diff"]["mean"]) > 1e-3
    assert r["cl"]["survival"] == ql["policy"]["survival"] and r["mpc_return"] == pytest.approx(
        q["zero_residual"]["mean_return"], rel=1e-5)
  assert rr["overall"]["mpc"]["max_return_gap"] < 1e-2 and (tmp_path / "r" / "recipes.png").exists()
  assert rr["residual_law"] == dict(cl=[0.0, 0.05], c=None) and "on the law 0,0.05" in (
      tmp_path / "r" / "recipes.md").read_text()
  # one policy of an evaluation taken alone (FOLDER:NAME): seed3 (the MPC) minus the law's walk is minus twice the
  # above, the walk's whole gain
  assert recipes.main([f"{tmp_path / 'c'}:seed3", str(tmp_path / "cl"), "--out", str(tmp_path / "rs"),
                       "--bootstrap", "200"]) == 0
  rs = json.loads((tmp_path / "rs" / "recipes.json").read_text())
  assert rs["seeds"] == {"c:seed3": ["seed3"], "cl": ["policy"]}
  for r, q in zip(rs["rows"], rr["rows"]):
    assert r["diff"]["mean"] == pytest.approx(-2 * q["diff"]["mean"], abs=2e-2)
  with pytest.raises(SystemExit, match="has no policy seed9"):
    recipes.main([f"{tmp_path / 'c'}:seed9", str(tmp_path / "cl"), "--out", str(tmp_path / "r4")])
  other = json.loads((tmp_path / "c" / "compare.json").read_text())
  (tmp_path / "c9").mkdir()
  shutil.copy(tmp_path / "c" / "episodes.npz", tmp_path / "c9")
  (tmp_path / "c9" / "compare.json").write_text(json.dumps(dict(other, seed=other["seed"] + 1)))
  with pytest.raises(SystemExit, match="differ in seed"):
    recipes.main([str(tmp_path / "cl"), str(tmp_path / "c9"), "--out", str(tmp_path / "r2")])
  (tmp_path / "c9" / "episodes.npz").unlink()  # an evaluation written before episodes.npz
  with pytest.raises(SystemExit, match="has no episodes.npz"):
    recipes.main([str(tmp_path / "cl"), str(tmp_path / "c9"), "--out", str(tmp_path / "r3")])
  with pytest.raises(SystemExit, match="task mismatch"):
    compare.main(["--policy", str(zero), "--out", str(tmp_path / "c2"), "--task", "turning"] + common)
  # seed3 exported as a forward-changing policy and evaluated with --task forward beside the forward seed4 walks
  # exactly as the forward seed3 (the evaluation holds one command per episode), and the files say where each trained
  fc = env_mod.make("forward-changing", episode_length=24).config_dict()
  (tmp_path / "popfc" / "seed3").mkdir(parents=True)
  pol.export_npz(tmp_path / "popfc" / "seed3" / "policy.npz", params, fc)
  mixed = f"{tmp_path / 'popfc' / 'seed3' / 'policy.npz'},{tmp_path / 'pop' / 'seed4' / 'policy.npz'}"
  with pytest.raises(SystemExit, match="together with --task"):
    compare.main(["--policy", mixed, "--out", str(tmp_path / "cfc")] + common)
  assert compare.main(["--policy", mixed, "--out", str(tmp_path / "cfc"), "--task", "forward"] + common) == 0
  res_fc = json.loads((tmp_path / "cfc" / "compare.json").read_text())
  assert (res_fc["task"], res_fc["trained_tasks"], res["trained_tasks"]) == (
      "forward", ["forward-changing", "forward"], ["forward", "forward"])
  assert res_fc["rows"] == res["rows"] and "forward (trained on forward-changing, forward)" in (
      tmp_path / "cfc" / "compare.md").read_text()
  with pytest.raises(SystemExit, match="task mismatch"):  # another prior: the policy is the footstep itself
    compare.main(["--policy", str(zero), "--out", str(tmp_path / "c2"), "--task", "no-mpc"] + common)
  with pytest.raises(SystemExit, match="holds no policy"):
    compare.main(["--policy", str(tmp_path / "c"), "--out", str(tmp_path / "c3")] + common)
  low = dict(env.config_dict(), obs_layout=list(env_mod.LOW_OBS))  # a policy of another observation layout
  nets_low = pol.make_networks(len(env_mod.LOW_OBS), 3, preprocess_observations_fn=running_statistics.normalize)
  p_low = (running_statistics.init_state(jax.ShapeDtypeStruct((len(env_mod.LOW_OBS),), jnp.float32)),
           nets_low.policy_network.init(k1), nets_low.value_network.init(k2))
  other = pol.export_npz(tmp_path / "low.npz", p_low, low)
  with pytest.raises(SystemExit, match="observation layout mismatch"):
    compare.main(["--policy", str(other), "--out", str(tmp_path / "c4")] + common)
  with pytest.raises(SystemExit, match="compare seeds of one recipe"):
    compare.main(["--policy", f"{zero},{other}", "--out", str(tmp_path / "c5")] + common)


def test_recipe_ci_pairs_the_episodes_and_resamples_the_seeds():
  """eval.recipes' interval: episodes are shared by the two recipes (their common part cancels: the interval is
  the paired one, 1.96 sd / sqrt(n)), and seeds are resampled within each recipe (a seed spread widens it)."""
  from eval import recipes

  rng = np.random.default_rng(0)
  n = 2000
  e = rng.normal(0, 20.0, n)  # the episode's own difficulty, shared
  a = (e + 1.0 + rng.normal(0, 1.0, n))[None]
  b = e[None]
  m, lo, hi = recipes.recipe_ci(a, b, 2000, np.random.default_rng(1))
  assert m == pytest.approx(1.0, abs=0.1) and lo < 1.0 < hi
  assert (hi - lo) / 2 == pytest.approx(1.96 / np.sqrt(n), rel=0.15)  # unpaired it would be ~28x wider
  spread = np.stack([a[0] - 3.0, a[0] + 3.0])  # two seeds 6 apart: seed resampling gives about +-3 / sqrt(2) * 1.96
  _, lo2, hi2 = recipes.recipe_ci(spread, b, 2000, np.random.default_rng(1))
  assert 3.0 < hi2 - lo2 < 9.0
  with pytest.raises(ValueError, match="ran 2000 and 3 episodes"):
    recipes.recipe_ci(a, b[:, :3], 10, rng)


def test_compare_statistics():
  """Survival counts a fall mid-episode, tracking reads L_y / (m z_H) at the switches after the onset, the
  bootstrap interval covers the mean and shrinks with n, the frontier stops at the first failing command."""
  from eval import compare

  n_ep, n_t = 2, 6
  rec = dict(r=np.ones((n_ep, n_t)), alive=np.ones((n_ep, n_t), bool), switch=np.zeros((n_ep, n_t), bool),
             lx=np.zeros((n_ep, n_t)), ly=np.zeros((n_ep, n_t)), yaw=np.zeros((n_ep, n_t)),
             t=np.tile(np.arange(n_t, dtype=float), (n_ep, 1)))
  rec["alive"][1, 5:] = False  # episode 1 falls at step 5
  rec["switch"][:, [0, 2, 4, 5]] = True
  rec["ly"][:] = 10.0
  rec["ly"][:, 0] = 99.0  # before onset + settle: not counted
  draws = dict(t_on=np.array([0.5, -0.5]))
  cmds = np.array([[0.4, 0, 0], [0.4, 0, 0]], np.float32)
  r, surv, err = compare.episode_metrics(rec, draws, cmds, 0, mzh=20.0)
  np.testing.assert_array_equal(surv, [True, False])
  np.testing.assert_allclose(err, [0.1, 0.1])  # 10 / 20 = 0.5 against 0.4 (switches 2, 4, 5 and 2, 4)
  slow = dict(rec, ly=np.where(np.arange(n_t) == 0, 99.0, np.array([[10.0], [6.0]])))  # episode 1: 0.3 m/s
  _, _, bias = compare.episode_metrics(slow, draws, cmds, 0, mzh=20.0, signed=True)
  np.testing.assert_allclose(bias, [0.1, -0.1])  # the sign says fast (+) or slow (-)
  s = compare._summary(np.ones(2), surv, np.abs(bias), np.ones(2), 200, np.random.default_rng(0), bias)
  assert s["tracking_error"] == pytest.approx(0.1) and s["tracking_bias"] == pytest.approx(0.0, abs=1e-6)
  rec["ly"][1, 5] = 99.0  # after the fall: not counted
  draws["t_on"][1] = 3.5  # onset + settle past every switch before the fall: no measurement
  assert np.isnan(compare.episode_metrics(rec, draws, cmds, 0, mzh=20.0)[2][1])
  rng = np.random.default_rng(0)
  x = rng.normal(3.0, 1.0, 400)
  m, lo, hi = compare.bootstrap_ci(x, 2000, rng)
  assert lo < m < hi and hi - lo == pytest.approx(2 * 1.96 / 20, rel=0.2)
  assert compare.frontier([-0.4, -0.2, 0.0, 0.2, 0.4, 0.6], [0.5, 1.0, 1.0, 1.0, 0.9, 1.0]) == dict(forward=0.2,
                                                                                                   backward=0.2)
  assert compare.frontier([-0.2, 0.0, 0.2], [1.0, 0.5, 1.0]) == dict(forward=None, backward=None)


def test_tasks_train_in_one_program(tmp_path):
  """--task lateral,turning --seeds 3: one compiled program, a folder per task and seed; each member's envs draw its
  own task's commands and carry its own reward (turning's alive bonus 2.0, lateral's 0.3), its policy records them,
  <out>/<task> is a --seeds run of its own, and --resume finds every member. Tasks that cannot share one env are
  refused in one line."""
  out = tmp_path / "tp"
  argv = ["--envs", "2", "--unroll-length", "4", "--batch-size", "8", "--num-minibatches", "2", "--episode-length",
          "20", "--epoch-updates", "1", "--no-progress", "--probe-envs", "1", "--task", "lateral,turning", "--seeds",
          "3", "--timesteps", "64", "--out", str(out)]
  run = ppo.resolve(ppo.parse_args(argv))
  assert run.tasks == ("lateral", "turning") and run.task == "lateral"
  trainer, ts, hist = ppo.train(run, progress=False)
  assert trainer.pop == 2 and trainer._epoch._cache_size() == 1 and len(hist) == 2
  hi = np.asarray(trainer.specs["hi"])
  np.testing.assert_allclose(hi, [[0.0, 0.83, 0.0], [0.0, 0.0, 1.27]], rtol=1e-6)
  state = trainer.reset_envs(jax.vmap(jax.random.PRNGKey)(jnp.arange(2)))["st"]
  alive = np.asarray(state.info["spec"]["rew"]["alive"])  # (members, envs + probes)
  assert alive.shape == (2, 4) and (alive[0] == 0.3).all() and (alive[1] == 2.0).all()
  cmd = np.asarray(trainer.env.spec()["hi"])
  assert cmd.tolist() == pytest.approx([0.0, 0.83, 0.0])  # the program's env is the first task's
  for task, alive_bonus in (("lateral", 0.3), ("turning", 2.0)):
    member = out / task / "seed3"
    cfg = json.loads((member / "config.json").read_text())
    assert cfg["run"]["task"] == task and cfg["env"]["task"]["name"] == task and cfg["env"]["env"]["task"] == task
    assert cfg["env"]["reward"]["alive"] == alive_bonus
    from mjx_draco import policy as pol

    assert pol.load_policy(member / "policy.npz").task == task
    sub = json.loads((out / task / "config.json").read_text())
    assert sub["run"]["task"] == task and sub["members"] == [str(member)]
  assert (out / "lateral" / "learning_curves.png").exists() and not (out / "learning_curves.png").exists()
  top = json.loads((out / "config.json").read_text())
  assert top["members"] == [str(out / "lateral" / "seed3"), str(out / "turning" / "seed3")]
  resumed = ppo.resolve(ppo.parse_args(["--resume", "--out", str(out)]))
  assert [m.out for m in run_folder.member_runs(resumed)] == top["members"]
  for bad, msg in ((["--task", "lateral,lateral"], "distinct"), (["--task", "forward,no-mpc"], "priors"),
                   (["--task", "forward,lateral", "--recipe", "tuned"], "forward-walking recipe"),
                   (["--task", "lateral,flying"], "unknown task")):
    with pytest.raises(SystemExit, match=msg):
      ppo.resolve(ppo.parse_args(bad + ["--out", str(tmp_path / "bad")]))
  assert not (tmp_path / "bad").exists()


def test_lr_end_scales_each_step_by_the_share_the_run_has_reached(tmp_path):
  """--lr-end 0.2 over 192 env steps: an update made at env step 96 moves the params by 0.6 of the constant rate's
  move from the same state (one Adam step per update, whose step is linear in the rate), at step 0 by the same, and
  at or past the target by 0.2; the flag refuses shares outside [0, 1]."""
  from brax.training import types as btypes

  def learner(extra):
    args = ppo.parse_args(["--envs", "8", "--unroll-length", "6", "--batch-size", "8", "--num-minibatches", "1",
                           "--updates-per-batch", "1", "--timesteps", "192", "--epoch-updates", "1",
                           "--probe-envs", "0", "--no-stagger", "--out", str(tmp_path / "run")] + extra)
    return PPOLearner(ppo.resolve(args), env=_Tick())

  def delta(trainer, at):  # the env-step count is data: one compiled epoch serves every `at`
    ts = trainer.init_state(jax.random.PRNGKey(0))
    ts = ts.replace(env_steps=btypes.UInt64(hi=jnp.uint32(0), lo=jnp.uint32(at)))
    new, _, _ = trainer.epoch(ts, trainer.reset_envs(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    return jax.tree_util.tree_map(lambda a, b: np.asarray(a) - np.asarray(b), new.params.policy, ts.params.policy)

  constant, scheduled = learner([]), learner(["--lr-end", "0.2"])
  for at, share in ((0, 1.0), (96, 0.6), (192, 0.2), (400, 0.2)):
    const, sched = delta(constant, at), delta(scheduled, at)
    leaves = list(zip(jax.tree_util.tree_leaves(const), jax.tree_util.tree_leaves(sched)))
    assert max(np.abs(c).max() for c, _ in leaves) > 1e-5  # the update moved the params
    for c, s in leaves:
      np.testing.assert_allclose(s, share * c, rtol=1e-3, atol=1e-7)  # float32 rounding of params - params
  for bad in ("-0.1", "1.5"):
    with pytest.raises(SystemExit, match="--lr-end is a share"):
      ppo.resolve(ppo.parse_args(["--lr-end", bad, "--out", str(tmp_path / "bad")]))


def test_default_budget_on_a_gpu_follows_the_recipe_and_the_mode(tmp_path, monkeypatch):
  """Without --timesteps a GPU run trains the recipe's budget at high frequency (paper 72, tuned 18 updates of 4096
  envs x 32 steps) and 8 such updates of footsteps at low frequency, about the authors' 0.9 M low-frequency steps."""
  monkeypatch.setattr(ppo.jax, "default_backend", lambda: "gpu")
  for argv, steps in ((["--recipe", "paper"], 72 * 131072), (["--recipe", "tuned"], 18 * 131072),
                      (["--mode", "low"], 8 * 131072), (["--mode", "low", "--timesteps", "4096"], 4096)):
    run = ppo.resolve(ppo.parse_args(argv + ["--out", str(tmp_path / f"r{len(argv)}{steps}")]))
    assert run.timesteps == steps and run.ppo.num_envs == 4096, argv
