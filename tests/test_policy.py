"""Residual policy network: zero-initialised mean head, .npz export, NumPy inference == brax's JAX policy."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics

from mjx_draco import env as env_mod
from mjx_draco import policy as pol

N_OBS = len(env_mod.HIGH_OBS)


def _env_info(layout=env_mod.HIGH_OBS, task="forward", mode="high"):
  return dict(obs_layout=list(layout), residual_scale=[0.05, 0.05, 0.05], env=dict(task=task, mode=mode),
              task=dict(name=task), reward={}, episode_length=1120, dt=0.00875)


def _nets():
  return pol.make_networks(N_OBS, 3, preprocess_observations_fn=running_statistics.normalize)


def _params(key, random_weights):
  nets = _nets()
  k1, k2, k3, k4 = jax.random.split(key, 4)
  policy = nets.policy_network.init(k1)
  value = nets.value_network.init(k2)
  if random_weights:  # every weight non-zero, so the comparison sees every layer
    leaves, tree = jax.tree_util.tree_flatten(policy)
    keys = jax.random.split(k3, len(leaves))
    policy = jax.tree_util.tree_unflatten(tree, [0.5 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])
  norm = running_statistics.init_state(jax.ShapeDtypeStruct((N_OBS,), jnp.float32))
  batch = 3.0 * jax.random.normal(k4, (256, N_OBS)) + jnp.arange(N_OBS)
  norm = running_statistics.update(norm, batch)
  return nets, (norm, policy, value)


def test_initial_policy_is_the_mpc():
  nets, params = _params(jax.random.PRNGKey(0), random_weights=False)
  obs = 10.0 * jax.random.normal(jax.random.PRNGKey(1), (64, N_OBS))
  a = pol.jax_inference(nets, params)(obs)
  assert np.asarray(a).shape == (64, 3)
  assert (np.asarray(a) == 0.0).all()
  assert (np.asarray(params[1]["params"]["Dense_0"]["kernel"]) == 0).all()
  # exploration: learned log-std, std 1 at the start
  logits = nets.policy_network.apply(params[0], params[1], obs)
  dist = nets.parametric_action_distribution.create_dist(logits)
  np.testing.assert_allclose(np.asarray(dist.scale), 1.0, rtol=1e-6)
  sizes = [params[1]["params"]["MLP_0"][f"hidden_{i}"]["kernel"].shape for i in range(2)]
  assert sizes == [(N_OBS, 64), (64, 64)]


def test_export_and_numpy_inference(tmp_path):
  nets, params = _params(jax.random.PRNGKey(2), random_weights=True)
  path = pol.export_npz(tmp_path / "p.npz", params, _env_info())
  p = pol.load_policy(path)
  assert p.observation_size == N_OBS and p.action_size == 3
  assert p.task == "forward" and p.mode == "high" and p.obs_layout == env_mod.HIGH_OBS
  np.testing.assert_allclose(p.action_scale, [0.05, 0.05, 0.05])
  # every weight is in the file
  with np.load(path) as f:
    names = set(f.files)
  n_leaves = len(jax.tree_util.tree_leaves(params[1])) + len(jax.tree_util.tree_leaves(params[2]))
  assert len([n for n in names if n.startswith(("policy/", "value/"))]) == n_leaves
  assert json.loads(str(np.load(path)["meta_json"]))["env_config"]["episode_length"] == 1120
  extra = dict(env_steps=3145728, run="runs/x/seed3", recipe="paper")  # what train.ppo records beside the weights
  assert pol.load_policy(pol.export_npz(tmp_path / "e.npz", params, _env_info(), extra=extra)).meta["extra"] == extra
  from brax.training import types

  big = params[0].replace(count=types.UInt64(hi=jnp.uint32(3), lo=jnp.uint32(7)))  # a count past 2^32
  with np.load(pol.export_npz(tmp_path / "big.npz", (big, params[1], params[2]), _env_info())) as f:
    assert float(f["obs_count"]) == 3 * 2.0**32 + 7
  obs = 3.0 * np.random.default_rng(0).normal(size=(500, N_OBS)).astype(np.float32) + np.arange(N_OBS)
  a_jax = np.clip(np.asarray(pol.jax_inference(nets, params)(jnp.asarray(obs))), -1.0, 1.0)
  a_np = p(obs)
  assert np.abs(a_jax).max() > 0.1 and (np.abs(a_jax) < 1.0).mean() > 0.2  # not all zero, not all clipped
  np.testing.assert_allclose(a_np, a_jax, atol=1e-5)
  np.testing.assert_allclose(p(obs[0]), a_np[0], atol=1e-6)  # a single observation works too
  np.testing.assert_allclose(np.asarray(p.as_jax()(jnp.asarray(obs))), a_np, atol=1e-5)  # jnp twin (rollouts)


def test_numpy_policy_clips_after_normalising(tmp_path):
  """Observations far outside the normaliser's range (a fall, a blown-up state): NumPy clips the normalised
  value at +-60 as brax's JAX policy does, not the raw one. A small first layer keeps tanh out of saturation,
  so clipping in the wrong place changes the action."""
  nets, (norm, policy, value) = _params(jax.random.PRNGKey(4), random_weights=True)
  policy = jax.tree_util.tree_map_with_path(
      lambda p, x: 0.01 * x if "hidden_0" in jax.tree_util.keystr(p) and "kernel" in jax.tree_util.keystr(p) else x,
      policy)
  p = pol.load_policy(pol.export_npz(tmp_path / "far.npz", (norm, policy, value), _env_info()))
  sign = np.where(np.random.default_rng(1).random((64, N_OBS)) < 0.5, -1.0, 1.0)
  far = (np.asarray(norm.mean) + 500.0 * np.asarray(norm.std) * sign).astype(np.float32)
  a_jax = np.clip(np.asarray(pol.jax_inference(nets, (norm, policy, value))(jnp.asarray(far))), -1.0, 1.0)
  np.testing.assert_allclose(p(far), a_jax, atol=1e-5)
  raw_clipped = np.clip(far, -60.0, 60.0)  # the wrong order gives other actions
  wrong = np.clip(np.asarray(pol.jax_inference(nets, (norm, policy, value))(jnp.asarray(raw_clipped))), -1, 1)
  assert np.abs(wrong - a_jax).max() > 1e-2
  # the jnp twin that eval.compare and eval.rollout run (weights as jit arguments, and as constants)
  np.testing.assert_allclose(np.asarray(jax.jit(pol.jax_apply)(p.jax_params(), jnp.asarray(far))), a_jax, atol=1e-5)
  np.testing.assert_allclose(np.asarray(p.as_jax()(jnp.asarray(far))), a_jax, atol=1e-5)


def test_every_layer_of_the_inference_matters(tmp_path):
  """NumPy, jnp and brax's inference agree on observations inside and far outside the normaliser's range (up to
  1e4 standard deviations: the clip at +-60 acts), with random weights in every layer; and each layer changes
  the action, so an inference that skipped or reordered one would not agree."""
  nets, (norm, policy, value) = _params(jax.random.PRNGKey(7), random_weights=True)
  shrink = {"hidden_0": 0.02, "Dense_0": 0.1}  # tanh away from saturation, the clip visible; few actions at +-1
  policy = jax.tree_util.tree_map_with_path(
      lambda p, x: x * next((f for k, f in shrink.items() if k in jax.tree_util.keystr(p)
                             and "kernel" in jax.tree_util.keystr(p)), 1.0), policy)
  p = pol.load_policy(pol.export_npz(tmp_path / "all.npz", (norm, policy, value), _env_info()))
  rng = np.random.default_rng(3)
  scale = 10.0 ** rng.uniform(-1, 4, (256, 1))  # 0.1 to 1e4 standard deviations off the mean
  obs = (np.asarray(norm.mean) + scale * rng.normal(size=(256, N_OBS)) * np.asarray(norm.std)).astype(np.float32)
  ref = np.clip(np.asarray(pol.jax_inference(nets, (norm, policy, value))(jnp.asarray(obs))), -1.0, 1.0)
  assert (np.abs(ref) < 1.0).mean() > 0.3 and np.abs(ref).max() > 0.2  # neither all clipped nor all zero
  np.testing.assert_allclose(p(obs), ref, atol=2e-5)
  np.testing.assert_allclose(np.asarray(jax.jit(pol.jax_apply)(p.jax_params(), jnp.asarray(obs))), ref, atol=2e-5)
  leaves = [k for k in p.jax_params()]
  assert leaves == ["layers", "head", "mean", "std", "clip"]
  for name in ("hidden_0", "hidden_1", "Dense_0"):  # zero one layer's bias: the actions move
    moved = jax.tree_util.tree_map_with_path(
        lambda q, x: 0.0 * x if name in jax.tree_util.keystr(q) and "bias" in jax.tree_util.keystr(q) else x, policy)
    other = np.clip(np.asarray(pol.jax_inference(nets, (norm, moved, value))(jnp.asarray(obs))), -1.0, 1.0)
    assert np.abs(other - ref).max() > 1e-2, name


def test_policy_file_errors(tmp_path):
  nets, params = _params(jax.random.PRNGKey(3), random_weights=False)
  p = pol.load_policy(pol.export_npz(tmp_path / "p.npz", params, _env_info()))
  with pytest.raises(ValueError, match="observation layout mismatch"):
    p.check_env(env_mod.LOW_OBS)
  with pytest.raises(ValueError, match="task mismatch"):
    p.check_env(env_mod.HIGH_OBS, task="turning")
  with pytest.raises(ValueError, match="mode mismatch"):
    p.check_env(env_mod.HIGH_OBS, mode="low")
  p.check_env(env_mod.HIGH_OBS, task="forward", mode="high")
  with pytest.raises(ValueError, match="observation has"):
    p(np.zeros(N_OBS - 1))
  with pytest.raises(FileNotFoundError):
    pol.load_policy(tmp_path / "missing.npz")
  (tmp_path / "junk.npz").write_bytes(b"not a zip")
  with pytest.raises(ValueError, match="cannot read"):
    pol.load_policy(tmp_path / "junk.npz")
  np.savez(tmp_path / "other.npz", x=np.zeros(3))
  with pytest.raises(ValueError, match="not an mjx_draco policy"):
    pol.load_policy(tmp_path / "other.npz")
  with np.load(tmp_path / "p.npz") as f:
    arrays = {k: f[k] for k in f.files}
  meta = json.loads(str(arrays["meta_json"]))
  with_meta = lambda **kw: dict(arrays, meta_json=np.array(json.dumps(dict(meta, **kw))))  # noqa: E731
  for name, bad in (("norm", dict(arrays, obs_mean=arrays["obs_mean"][:-1])),
                    ("layout", with_meta(obs_layout=meta["obs_layout"][1:])),
                    ("format", with_meta(format="mjx_draco.policy/0"))):
    np.savez(tmp_path / f"{name}.npz", **bad)
    with pytest.raises(ValueError, match="inconsistent" if name != "format" else "unsupported policy format"):
      pol.load_policy(tmp_path / f"{name}.npz")
  assert pol.load_policy(tmp_path / "p.npz").observation_size == N_OBS


def test_rollout_policy_mismatch_errors(tmp_path):
  """eval.rollout --policy refuses a policy of the other mode or with a different observation layout."""
  _, params = _params(jax.random.PRNGKey(4), random_weights=False)
  lf = pol.export_npz(tmp_path / "lf.npz", params, _env_info(mode="low"))
  with pytest.raises(ValueError, match="trained in mode 'low', the rollout runs mode 'high'"):
    pol.rollout_residual(lf, once_per_step=False)
  bad = list(env_mod.HIGH_OBS)
  bad[1], bad[2] = bad[2], bad[1]
  wrong = pol.export_npz(tmp_path / "wrong.npz", params, _env_info(layout=bad))
  with pytest.raises(ValueError, match="observation layout mismatch"):
    pol.rollout_residual(wrong, once_per_step=False)
  with pytest.raises(FileNotFoundError, match="policy file not found"):
    pol.rollout_residual(tmp_path / "nope.npz", once_per_step=False)


def test_rollout_policy_keeps_the_task_prior(tmp_path):
  """eval.rollout --policy of an RL-only (no-mpc) policy runs the controller with prior="none", as it trained;
  an MPC-residual policy keeps the controller's default prior."""
  _, params = _params(jax.random.PRNGKey(5), random_weights=False)
  for task, kw in (("no-mpc", {"prior": "none"}), ("forward", {})):
    path = pol.export_npz(tmp_path / f"{task}.npz", params, _env_info(task=task))
    fn, got = pol.rollout_residual(path, once_per_step=False)
    assert got == kw and callable(fn)
