"""train.ppo data-parallel over 2 devices: one-line errors for splits the devices cannot take, and a tiny
training whose replicas stay identical (gradients and normaliser statistics averaged over the devices),
exported and checkpointed un-replicated, then resumed.

The device count is fixed when jax starts, so each test runs this file as a child process on 2 CPU
host devices (XLA_FLAGS=--xla_force_host_platform_device_count=2); the child prints one RESULT line
of JSON that the test checks. The child inherits the persistent compilation cache of conftest.py.

The training child swaps `mjx_draco.env.make` for a small pure-JAX env (`PointEnv`): what is under
test is the data-parallel machinery of train.ppo (sharding, pmean of gradients, psum of normaliser
statistics, checkpoints, resume), which does not depend on the env, and compiling the DRACO stack
under pmap would add about two minutes of CI. The DRACO env's own training path is test_train.py.
"""

import json
import os
import pathlib
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
N_DEV = 2
# The smallest config of test_train.py with 2 envs per device: 4 envs x 4 unrolls of 4 steps = 64 samples
# per update, split over the 2 devices into 2 minibatches of 4 trajectories each.
TINY = ["--envs", "4", "--unroll-length", "4", "--batch-size", "8", "--num-minibatches", "2", "--episode-length",
        "20", "--epoch-updates", "1", "--no-progress", "--seed", "1"]
ERRORS = [  # (argv, the message's start); the child has 2 local devices
    (["--envs", "3", "--devices", "2"], "--envs 3 is not divisible by --devices 2"),
    (["--envs", "3"], "--envs 3 is not divisible by --devices 2"),  # default: all local devices
    (["--devices", "3"], "--devices 3 exceeds the 2 local devices"),
    (["--devices", "0"], "--devices must be >= 1, got 0"),
    (["--envs", "2", "--batch-size", "3", "--num-minibatches", "2", "--devices", "2"],
     "--batch-size 3 is not divisible by --devices 2"),
]


def _child_env() -> dict:
  flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={N_DEV}".strip()
  return dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", XLA_FLAGS=flags)


def _child(*argv, timeout=900) -> dict:
  r = subprocess.run([sys.executable, __file__, *argv], capture_output=True, text=True, cwd=ROOT, env=_child_env(),
                     timeout=timeout)
  assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
  lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
  assert lines, r.stdout[-3000:] + r.stderr[-3000:]
  return json.loads(lines[-1][len("RESULT "):])


def test_device_split_errors(tmp_path):
  res = _child("errors", str(tmp_path / "run"))
  assert res["local_devices"] == N_DEV
  for (argv, start), msg in zip(ERRORS, res["messages"]):
    assert msg is not None and msg.startswith(f"train.ppo: error: {start}"), (argv, msg)
  assert not (tmp_path / "run").exists()  # rejected before anything was written
  # the command line: one line on stderr, no traceback
  r = subprocess.run([sys.executable, "-m", "train.ppo", "--envs", "3", "--out", str(tmp_path / "cli")],
                     capture_output=True, text=True, cwd=ROOT, env=_child_env())
  assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
  assert r.stderr.strip().splitlines()[-1] == f"train.ppo: error: {ERRORS[1][1]} (every device steps the same " \
                                              "number of envs)"


@pytest.mark.slow
def test_two_device_training(tmp_path):
  out = tmp_path / "run"
  t0 = time.time()
  r = _child("train", str(out))
  print(f"2-device child: {time.time() - t0:.0f} s ({json.dumps(r['timing'])})")
  assert r["devices"] == N_DEV and r["config_devices"] == N_DEV  # the default is every local device
  # Replicated training state after one more update: a leading device axis and identical copies, although
  # the two devices stepped different envs (so their unaveraged gradients would differ).
  assert r["leading_axes"] == [N_DEV]
  assert r["obs_shape"][:2] == [N_DEV, 2] and r["envs_differ"]
  assert r["replicas_equal"] and r["params_moved"]
  # The normaliser counts every device's samples (psum), i.e. exactly the global env steps.
  assert r["norm_count_after_train"] == r["env_steps_after_train"] == 128
  assert r["norm_count_after_epoch"] == r["env_steps_after_epoch"] == 192
  assert r["epoch_traces"] == 1  # 2 epochs of train() + 1 from a fresh replicated state: one compile
  assert r["stats_scalar"] and r["stats_finite"]
  # Outputs hold device 0's un-replicated copy: the checkpoint restores into a 1-copy template unchanged
  # and policy.npz runs (NumPy) like the JAX policy of those params.
  assert r["ckpt_equals_host"] and r["ckpt_epoch"] == 2
  assert r["npz_obs_size_ok"] and r["npz_max_err"] < 1e-5 and r["npz_nonzero"]
  # Resume on the same device count continues to the new target from the full training state.
  assert r["resume_steps"] == [64, 128, 192] and r["resume_epoch"] == 3
  assert r["resume_adam_count"] == 3 * 10 * 2  # epochs x updates per batch x minibatches
  for f in ("policy.npz", "config.json", "learning_curve.png", "metrics.jsonl"):
    assert (out / f).exists(), f


# ----------------------------------------------------------------------------- the child (2 host devices)


def _count(c) -> int:
  return int(c.hi) << 32 | int(c.lo) if hasattr(c, "hi") else int(c)


def _child_errors(out: str) -> dict:
  import jax

  from train import ppo

  messages = []
  for argv, _ in ERRORS:
    try:
      ppo.main(argv + ["--out", out])
      messages.append(None)
    except SystemExit as e:
      messages.append(str(e))
  return dict(local_devices=jax.local_device_count(), messages=messages)


class PointEnv:
  """A brax-style env of a 3-D point with a drawn goal: obs (pos, vel, goal), action = acceleration,
  reward = -|pos - goal|^2 - 0.01 |a|^2; the interface train.ppo uses of DracoEnv."""

  observation_size, action_size, episode_length, metric_names = 9, 3, 20, ("dist",)
  obs_layout = tuple(f"{n}_{c}" for n in ("pos", "vel", "goal") for c in "xyz")

  def config_dict(self) -> dict:
    return dict(env=dict(task="forward", mode="high"), task={}, reward={}, obs_layout=list(self.obs_layout),
                residual_scale=[0.05, 0.05, 0.1], episode_length=self.episode_length, dt=0.05)

  def _state(self, x, v, g, reward, done, info):
    import jax.numpy as jnp
    from brax.envs import base

    return base.State(pipeline_state=None, obs=jnp.concatenate([x, v, g]), reward=reward, done=done,
                      metrics=dict(dist=jnp.linalg.norm(x - g)), info=dict(info, x=x, v=v, g=g))

  def reset(self, rng):
    import jax
    import jax.numpy as jnp

    k1, k2 = jax.random.split(rng)
    x, g = jax.random.uniform(k1, (3,), minval=-1.0, maxval=1.0), jax.random.uniform(k2, (3,), minval=-1.0, maxval=1.0)
    return self._state(x, jnp.zeros(3), g, jnp.float32(0.0), jnp.float32(0.0), {})

  def step(self, state, action):
    import jax.numpy as jnp

    info = state.info
    v = info["v"] + 0.05 * action
    x = info["x"] + 0.05 * v
    r = -jnp.sum((x - info["g"]) ** 2) - 0.01 * jnp.sum(action ** 2)
    return self._state(x, v, info["g"], r, (jnp.abs(x) > 3.0).any().astype(jnp.float32), info)


def _child_train(out: str) -> dict:
  import jax
  import jax.numpy as jnp
  import numpy as np

  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol
  from train import ppo, run_folder

  env_mod.make = lambda *a, **k: PointEnv()  # noqa: E731  (the same swap for the resumed run below)
  t0 = time.time()
  out_p = pathlib.Path(out)
  trainer, ts, _ = ppo.train(ppo.resolve(ppo.parse_args(TINY + ["--out", out, "--timesteps", "128"])), progress=False)
  t_train = time.time() - t0
  r = dict(devices=trainer.n_devices, config_devices=json.loads((out_p / "config.json").read_text())["run"]["devices"],
           env_steps_after_train=run_folder.env_steps(ts), norm_count_after_train=_count(ts.normalizer_params.count))

  # one more update on the replicated state (the same compiled epoch)
  rep, st, stats = trainer.epoch(trainer.replicate(ts), trainer.reset_envs(jax.random.PRNGKey(7)),
                                 jax.random.PRNGKey(8))
  leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(rep)]
  obs = np.asarray(st["st"].obs)[:, :trainer.envs_local]  # each device: its training envs, then its probes
  host = trainer.unreplicate(rep)
  kernel = lambda t: np.asarray(t.params.policy["params"]["Dense_0"]["kernel"])  # noqa: E731
  r.update(leading_axes=sorted({x.shape[0] for x in leaves}),
           replicas_equal=all(np.array_equal(x[0], x[1]) for x in leaves),
           obs_shape=list(obs.shape), envs_differ=not np.allclose(obs[0], obs[1]),
           params_moved=not np.allclose(kernel(host), kernel(ts)), epoch_traces=trainer.epoch_traces,
           env_steps_after_epoch=run_folder.env_steps(host),
           norm_count_after_epoch=_count(host.normalizer_params.count),
           stats_scalar=all(np.shape(v) == () for v in stats.values()),
           stats_finite=all(np.isfinite(np.asarray(v)).all() for v in stats.values()))

  # checkpoint and export: device 0's copy
  template = trainer.init_state(jax.random.PRNGKey(0))
  ck, _, epoch, _ = run_folder.restore_checkpoint(run_folder.manager(out_p), template, jax.random.PRNGKey(0),
                                           jax.eval_shape(trainer.reset_envs, jax.random.PRNGKey(0)))
  r.update(ckpt_epoch=epoch, ckpt_equals_host=all(
      np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(ck), jax.tree_util.tree_leaves(ts))))
  p = pol.load_policy(out_p / "policy.npz")
  flat = obs.reshape(-1, obs.shape[-1])
  a_jax = np.clip(np.asarray(pol.jax_inference(trainer.nets, trainer.params(ts))(jnp.asarray(flat))), -1, 1)
  r.update(npz_obs_size_ok=p.observation_size == trainer.env.observation_size,
           npz_max_err=float(np.abs(p(flat) - a_jax).max()), npz_nonzero=bool(np.abs(a_jax).max() > 0))
  t1 = time.time()

  # resume with the same (default: all) device count
  assert ppo.main(["--resume", "--out", out, "--timesteps", "192", "--no-progress"]) == 0
  rows = [json.loads(x) for x in (out_p / "metrics.jsonl").read_text().splitlines()]
  ck2, _, epoch2, _ = run_folder.restore_checkpoint(run_folder.manager(out_p), template, jax.random.PRNGKey(0),
                                           jax.eval_shape(trainer.reset_envs, jax.random.PRNGKey(0)))
  r.update(resume_steps=[x["env_steps"] for x in rows], resume_epoch=epoch2,
           resume_adam_count=int(ck2.optimizer_state[1][0].count),
           timing=dict(train_s=round(t_train, 1), checks_s=round(t1 - t0 - t_train, 1),
                       resume_s=round(time.time() - t1, 1)))
  return r


if __name__ == "__main__":
  sys.path.insert(0, str(ROOT))
  import mjx_draco.compat  # noqa: F401,E402  (first: shims, flags, compilation cache)

  mode, out_dir = sys.argv[1], sys.argv[2]
  result = _child_errors(out_dir) if mode == "errors" else _child_train(out_dir)
  print("RESULT " + json.dumps(result), flush=True)
