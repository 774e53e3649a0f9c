"""Tests for mjx_draco.compat: device_put shims, brax PPO on jax >= 0.10, runtime flags, quiet start-up."""

import os
import subprocess
import sys
import textwrap

import mjx_draco.compat as compat  # noqa: I001  (must come first)

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def test_import_idempotent_and_shims_installed():
  """Re-importing/reinstalling is a no-op and jax exposes working device_put_* functions."""
  import importlib

  importlib.import_module("mjx_draco.compat")
  assert compat.install_shims() == []
  assert callable(jax.device_put_replicated) and callable(jax.device_put_sharded)


def test_replicated_shape_values_and_pmap():
  """device_put_replicated adds a leading device axis to every leaf and pmap consumes it."""
  devices = jax.local_devices()
  tree = {"a": jnp.arange(6.0).reshape(2, 3), "b": np.int32(7), "key": jax.random.PRNGKey(3)}
  out = compat.device_put_replicated(tree, devices)
  n = len(devices)
  assert out["a"].shape == (n, 2, 3) and out["b"].shape == (n,) and out["key"].shape == (n, 2)
  np.testing.assert_array_equal(np.asarray(out["a"][0]), np.asarray(tree["a"]))
  assert int(out["b"][0]) == 7
  doubled = jax.pmap(lambda t: t["a"] * 2 + t["b"])(out)
  np.testing.assert_allclose(np.asarray(doubled[0]), np.asarray(tree["a"]) * 2 + 7)


def test_sharded_shape_values():
  """device_put_sharded stacks one shard per device and rejects a count mismatch."""
  devices = jax.local_devices()
  shards = [{"x": jnp.full((2,), float(i))} for i in range(len(devices))]
  out = compat.device_put_sharded(shards, devices)
  assert out["x"].shape == (len(devices), 2)
  np.testing.assert_array_equal(np.asarray(out["x"][:, 0]), np.arange(len(devices), dtype=np.float32))
  with pytest.raises(ValueError):
    compat.device_put_sharded(shards + shards, devices)


def test_shims_on_two_host_devices():
  """Fresh process with 2 CPU devices: flags set on import; each device holds its own slice."""
  code = textwrap.dedent("""
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        os.environ["JAX_PLATFORMS"] = "cpu"
        import mjx_draco.compat as compat
        import jax, jax.numpy as jnp, numpy as np
        devs = jax.local_devices()
        assert len(devs) == 2, devs
        assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
        assert jax.config.jax_compilation_cache_dir == compat.cache_dir_default()
        r = jax.device_put_replicated({"a": jnp.arange(3.0)}, devs)["a"]
        assert r.shape == (2, 3)
        assert {s.device for s in r.addressable_shards} == set(devs)
        for s in r.addressable_shards:
            np.testing.assert_array_equal(np.asarray(s.data), [[0.0, 1.0, 2.0]])
        s = jax.device_put_sharded([jnp.zeros(2), jnp.ones(2)], devs)
        by_dev = {sh.device: np.asarray(sh.data) for sh in s.addressable_shards}
        np.testing.assert_array_equal(by_dev[devs[1]], [[1.0, 1.0]])
        out = jax.pmap(lambda x: x + jax.lax.axis_index("i"), axis_name="i")(s)
        np.testing.assert_array_equal(np.asarray(out), [[0.0, 0.0], [2.0, 2.0]])
        print("OK")
        """)
  env = dict(os.environ)
  env.pop("XLA_FLAGS", None)
  env.pop("XLA_PYTHON_CLIENT_PREALLOCATE", None)
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
  res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
  assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-3000:]


def test_compilation_cache_dir_takes_effect(tmp_path):
  """configure(cache_dir=...) points jax's persistent cache there and entries get written."""
  old_dir = jax.config.jax_compilation_cache_dir
  old_min = jax.config.jax_persistent_cache_min_compile_time_secs
  try:
    path = compat.configure(cache_dir=str(tmp_path / "cache"), min_compile_time_s=0.0)
    assert path == str(tmp_path / "cache")
    assert jax.config.jax_compilation_cache_dir == path
    assert jax.config.jax_persistent_cache_min_entry_size_bytes == -1

    @jax.jit
    def f(x):
      return jnp.sin(x) @ jnp.cos(x).T + 0.123456  # unique constant: fresh cache key

    f(jnp.ones((7, 5))).block_until_ready()
    assert os.listdir(path), "no entry written to the persistent compilation cache"
  finally:
    compat.configure(cache_dir=old_dir, min_compile_time_s=old_min)
  assert jax.config.jax_compilation_cache_dir == old_dir


def test_default_cache_dir_env_var(monkeypatch, tmp_path):
  """$MJX_DRACO_CACHE overrides the default cache location."""
  monkeypatch.setenv(compat.ENV_CACHE_DIR, str(tmp_path / "c"))
  assert compat.cache_dir_default() == str(tmp_path / "c")
  monkeypatch.delenv(compat.ENV_CACHE_DIR)
  assert compat.cache_dir_default() == os.path.expanduser(os.path.join("~", ".cache", "mjx_draco", "jax"))


def _run_python(code):
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
  return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        timeout=120, cwd=root)


def test_quiet_startup():
  """Importing the package (compat first) and mjx prints nothing, on stdout or stderr."""
  res = _run_python("import mjx_draco.compat\nfrom mujoco import mjx\n"
                    "from mjx_draco import alip, controller, geometry, mpc, qp, robot, swing, wbc\n"
                    "import mujoco.mjx.warp as w\nassert w.WARP_INSTALLED in (True, False)\n")
  assert res.returncode == 0, res.stderr[-3000:]
  assert res.stdout == "" and res.stderr == "", (res.stdout, res.stderr)
  # The premise: without the hook, mjx does print (as long as warp is not installed).
  bare = _run_python("from mujoco import mjx\nimport mujoco.mjx.warp as w\nprint(w.WARP_INSTALLED)")
  if bare.stdout.strip().endswith("False"):
    assert "Failed to import warp: No module named 'warp'" in bare.stdout, bare.stdout


def test_only_the_warp_missing_lines_are_dropped():
  """The start-up filter drops exactly the two 'warp not installed' lines and keeps the rest."""
  printed = ("Failed to import warp: No module named 'warp'\nkeep me\n"
             "Failed to import mujoco_warp: No module named 'warp'\n"
             "Failed to import warp: libcuda.so not found\n")  # installed but broken: reported
  assert compat.without_warp_missing(printed) == "keep me\nFailed to import warp: libcuda.so not found\n"
  assert compat.without_warp_missing("") == ""


@pytest.mark.slow
def test_brax_ppo_runs_with_shim():
  """brax 0.14.2 PPO trains a few iterations on brax's 'fast' toy env."""
  from brax import envs
  from brax.training.agents.ppo import train as ppo

  calls = []
  _, params, metrics = ppo.train(
      envs.get_environment("fast"),
      num_timesteps=2**12,
      episode_length=32,
      num_envs=16,
      learning_rate=3e-4,
      entropy_cost=1e-2,
      discounting=0.95,
      unroll_length=4,
      batch_size=16,
      num_minibatches=4,
      num_updates_per_batch=2,
      normalize_observations=True,
      num_evals=2,
      num_eval_envs=16,
      seed=1,
      progress_fn=lambda step, m: calls.append((step, dict(m))),
  )
  leaves = jax.tree_util.tree_leaves(params)
  assert leaves and all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
  assert "eval/episode_reward" in metrics and np.isfinite(metrics["eval/episode_reward"])
  assert len(calls) >= 2 and calls[-1][0] >= 2**12


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs a multi-core affinity mask to change")
def test_cpu_stall_warning_follows_the_affinity_mask():
  """Warned only for a batch of 64 envs or more on a CPU whose affinity mask holds several cores; pinned to one
  core (what `taskset -c 0` does, the known cure) it is silent."""
  cores = os.sched_getaffinity(0)
  assert compat.cpu_stall_warning(63, "x") is None
  msg = compat.cpu_stall_warning(760, "eval.compare")
  assert msg.startswith(f"note: eval.compare runs 760 envs in one CPU program on {len(cores)} cores")
  assert "taskset -c 0" in msg
  try:
    os.sched_setaffinity(0, {min(cores)})
    assert compat.cpu_stall_warning(760, "eval.compare") is None
  finally:
    os.sched_setaffinity(0, cores)
