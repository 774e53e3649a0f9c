"""Residual policy: the paper's actor as a brax PPO network factory, `.npz` export, NumPy inference.

Actor (docs/REFERENCE.md §6.6): MLP 2 x 64, tanh, a linear mean head whose kernel starts at zero (and
whose bias starts at zero, brax's default), so that the deterministic action is exactly 0 at the
start of training: the policy starts as the MPC-only controller. Gaussian exploration with a learned
state-independent log-std (init std 1 in action units, log-std 0: one of rpc's two starts, docs/REFERENCE.md
§6.6). The env clips actions to [-1, 1] and the controller multiplies them by the residual scale
(5 cm, 5 cm, 0.05 rad). Observations are normalised by brax's running mean/std and clipped to
+-clip_obs (60, as VecNormalize in the authors' code). Critic: 2 x 64 tanh.

`export_npz` writes every weight (policy and value), the normaliser, the action scale, the
observation layout, task, mode and env config; `load_policy` reads it back with NumPy only and
returns a callable obs -> action in [-1, 1]^3 (the env's action units).

jax, brax, flax and `mjx_draco.env` are imported inside the functions that use them, so that reading and
running a policy file (`load_policy`, `NumpyPolicy`) needs NumPy alone and starts in a fraction of a second.
"""

import functools
import json
import os

import numpy as np

from mjx_draco import tasks

POLICY_HIDDEN = (64, 64)
VALUE_HIDDEN = (64, 64)
CLIP_OBS = 60.0
FORMAT = "mjx_draco.policy/1"


def make_networks(observation_size, action_size, preprocess_observations_fn=None, hidden=POLICY_HIDDEN,
                  value_hidden=VALUE_HIDDEN, init_noise_std=1.0, clip_obs=CLIP_OBS):
  """brax PPONetworks of the paper's actor/critic (a `network_factory` for `ppo.train`)."""
  import jax
  import jax.numpy as jnp
  from brax.training import types
  from brax.training.agents.ppo import networks as ppo_networks
  from flax import linen

  pre = preprocess_observations_fn or types.identity_observation_preprocessor

  def preprocess(obs, params):
    return jnp.clip(pre(obs, params), -clip_obs, clip_obs)

  return ppo_networks.make_ppo_networks(
      observation_size, action_size, preprocess_observations_fn=preprocess,
      policy_hidden_layer_sizes=tuple(hidden), value_hidden_layer_sizes=tuple(value_hidden),
      activation=linen.tanh, distribution_type="normal", noise_std_type="log", init_noise_std=init_noise_std,
      mean_kernel_init_fn=jax.nn.initializers.constant, mean_kernel_init_kwargs={"value": 0.0})


def network_factory(**kw):
  """`ppo.train(network_factory=...)` with fixed options (hidden sizes, std, clip)."""
  return functools.partial(make_networks, **kw)


def _flat(tree, prefix):
  import jax

  out = {}
  for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
    key = prefix + "/".join(str(getattr(p, "key", getattr(p, "idx", p))) for p in path)
    out[key] = np.asarray(leaf)
  return out


def export_npz(path, params, env_info: dict, clip_obs=CLIP_OBS, extra: dict | None = None):
  """Write (normalizer, policy, value) params and the env description to `path` (.npz).

  env_info: `DracoEnv.config_dict()` (obs_layout, residual_scale, env (task, mode, ...), task, reward).
  """
  import jax

  normalizer, policy, value = params[0], params[1], params[2]
  arrays = {}
  arrays.update(_flat(policy, "policy/"))
  arrays.update(_flat(value, "value/"))
  arrays["obs_mean"] = np.asarray(normalizer.mean, np.float32)
  arrays["obs_std"] = np.asarray(normalizer.std, np.float32)
  c = jax.device_get(normalizer.count)
  arrays["obs_count"] = np.float64(float(c.hi) * 2.0**32 + float(c.lo) if hasattr(c, "hi") else float(c))
  arrays["action_scale"] = np.asarray(env_info["residual_scale"], np.float32)
  arrays["clip_obs"] = np.float32(clip_obs)
  meta = dict(format=FORMAT, obs_layout=list(env_info["obs_layout"]), task=env_info["env"]["task"],
              mode=env_info["env"]["mode"], env_config=env_info, extra=extra or {})
  arrays["meta_json"] = np.array(json.dumps(meta))
  path = str(path)
  tmp = path + ".tmp.npz"
  np.savez(tmp, **arrays)
  os.replace(tmp, path)
  return path


class NumpyPolicy:
  """Deterministic residual policy in NumPy: obs (..., n_obs) -> action (..., 3) in [-1, 1]."""

  def __init__(self, arrays: dict, meta: dict):
    n_hidden = len([k for k in arrays if k.startswith("policy/params/MLP_0/hidden_") and k.endswith("/kernel")])
    if n_hidden == 0:
      raise ValueError("policy file has no hidden layers (policy/params/MLP_0/hidden_*/kernel)")
    self.layers = [(arrays[f"policy/params/MLP_0/hidden_{i}/kernel"], arrays[f"policy/params/MLP_0/hidden_{i}/bias"])
                   for i in range(n_hidden)]
    self.head = (arrays["policy/params/Dense_0/kernel"], arrays["policy/params/Dense_0/bias"])
    self.mean, self.std = arrays["obs_mean"], arrays["obs_std"]
    self.clip_obs = float(arrays["clip_obs"])
    self.action_scale = arrays["action_scale"]
    self.meta = meta
    self.obs_layout = tuple(meta["obs_layout"])
    self.task, self.mode, self.env_config = meta["task"], meta["mode"], meta["env_config"]
    self.observation_size = int(self.layers[0][0].shape[0])
    self.action_size = int(self.head[0].shape[1])
    if self.mean.shape != (self.observation_size,) or len(self.obs_layout) != self.observation_size:
      raise ValueError(f"policy file is inconsistent: {self.observation_size} inputs, normaliser "
                       f"{self.mean.shape}, layout of {len(self.obs_layout)}")

  def __call__(self, obs):
    obs = np.asarray(obs, np.float32)
    if obs.shape[-1] != self.observation_size:
      raise ValueError(f"observation has {obs.shape[-1]} entries, the policy expects {self.observation_size}")
    h = np.clip((obs - self.mean) / self.std, -self.clip_obs, self.clip_obs)
    for w, b in self.layers:
      h = np.tanh(h @ w + b)
    a = h @ self.head[0] + self.head[1]
    return np.clip(a, -1.0, 1.0)

  def jax_params(self) -> dict:
    """The weights as jnp arrays, for `jax_apply` (pass them as jit arguments: one compile for any policy)."""
    import jax.numpy as jnp

    return dict(layers=[(jnp.asarray(w), jnp.asarray(b)) for w, b in self.layers],
                head=(jnp.asarray(self.head[0]), jnp.asarray(self.head[1])), mean=jnp.asarray(self.mean),
                std=jnp.asarray(self.std), clip=jnp.float32(self.clip_obs))

  def as_jax(self):
    """The same deterministic policy as a jnp function of obs (weights as constants)."""
    params = self.jax_params()
    return lambda obs: jax_apply(params, obs)

  def check_env(self, obs_layout, task=None, mode=None):
    """Raise ValueError with a clear message if an env does not match this policy."""
    if tuple(obs_layout) != self.obs_layout:
      raise ValueError(f"observation layout mismatch: the policy was trained on {list(self.obs_layout)}, "
                       f"the env gives {list(obs_layout)}")
    if mode is not None and mode != self.mode:
      raise ValueError(f"mode mismatch: the policy was trained in mode '{self.mode}', the env is '{mode}'")
    if task is not None and task != self.task:
      raise ValueError(f"task mismatch: the policy was trained on task '{self.task}', the env is '{task}'")


def load_policy(path) -> NumpyPolicy:
  """Read a `.npz` written by export_npz (NumPy only)."""
  try:
    with np.load(str(path), allow_pickle=False) as f:
      arrays = {k: f[k] for k in f.files}
  except FileNotFoundError:
    raise FileNotFoundError(f"policy file not found: {path}")
  except (IsADirectoryError, PermissionError) as e:
    raise ValueError(f"cannot read policy file {path}: {e.strerror}") from None
  except Exception:  # noqa: BLE001  (numpy's own words for bytes that are no archive speak of pickles)
    raise ValueError(f"cannot read policy file {path}: it is corrupt (not a readable .npz archive)") from None
  if "meta_json" not in arrays:
    raise ValueError(f"{path} is not an mjx_draco policy file (no meta_json)")
  meta = json.loads(str(arrays.pop("meta_json")))
  if meta.get("format") != FORMAT:
    raise ValueError(f"{path}: unsupported policy format {meta.get('format')!r} (expected {FORMAT})")
  return NumpyPolicy(arrays, meta)


def jax_inference(networks, params, deterministic=True):
  """brax's own inference function for (normalizer, policy[, value]) params: obs -> action (unclipped)."""
  import jax
  from brax.training.agents.ppo import networks as ppo_networks

  fn = ppo_networks.make_inference_fn(networks)((params[0], params[1]), deterministic=deterministic)
  return lambda obs, key=jax.random.PRNGKey(0): fn(obs, key)[0]


def rollout_residual(path, once_per_step: bool):
  """For `eval.rollout --policy`: (fn(mx, d, s, cmd (3,)) -> residual, control_step kwargs), after checking that
  the policy fits the rollout. FileNotFoundError, ValueError or NotImplementedError (a one-line message)
  otherwise."""
  p = load_policy(path)
  mode = "low" if once_per_step else "high"
  if p.mode != mode:
    raise ValueError(f"{path} was trained in mode '{p.mode}', the rollout runs mode '{mode}' "
                     f"(once_per_step={once_per_step})")
  from mjx_draco import env as env_mod  # jax, mujoco and brax: see the module docstring

  env = env_mod.make(p.task, mode=p.mode, **env_mod.dynamics_overrides(p.env_config))
  p.check_env(env.obs_layout, mode=mode)
  fn = p.as_jax()
  prior = tasks.get_task(p.task).prior
  kw = {} if prior == "mpc" else {"prior": prior}

  def residual(mx, d, s, cmd):  # as env.step: its components, on top of its law if any
    obs = env.observation(env.measure(mx, d, s, cmd))
    return env.residual(fn(obs), obs)

  return residual, kw


def jax_apply(params: dict, obs):
  """NumpyPolicy.__call__ in jnp (full-precision matmuls)."""
  import jax
  import jax.numpy as jnp

  hi = jax.lax.Precision.HIGHEST
  h = jnp.clip((obs - params["mean"]) / params["std"], -params["clip"], params["clip"])
  for w, b in params["layers"]:
    h = jnp.tanh(jnp.matmul(h, w, precision=hi) + b)
  return jnp.clip(jnp.matmul(h, params["head"][0], precision=hi) + params["head"][1], -1.0, 1.0)
