"""Short-horizon actor-critic (SHAC, Xu et al. 2022) through the differentiable env: losses and updates.

One update: every env runs a window of H high-frequency steps with the deterministic actor; the actor
loss is minus the mean over envs of the window's discounted rewards plus gamma^H V(s_H) (a target critic;
an episode that ends inside the window contributes its discounted rewards up to its end, plus the value
of the state it was truncated in, 0 when it terminated), and its gradient flows back through env.step
(MJX, the WBC QP, the MPC QP) into the actor, also through the observations it acted on. The critic
(brax's value MLP) then fits TD-lambda targets of the window's rewards and target values, and the target
critic follows it by Polyak averaging. Envs continue across windows with the gradient cut between them,
and restart from their first state when done (brax's AutoResetWrapper, stepped here so that the
observation before a reset is kept for the truncation bootstrap, as SHAC does).

The actor is brax's PPO policy network of `mjx_draco.policy` (2 x 64 tanh, zero-initialised mean head,
so that the action starts at exactly 0, the MPC alone); its deterministic action clip(mean, -1, 1) is
what `policy.npz` exports and `load_policy` runs, and its unused log-std is carried along unchanged.
A non-finite actor gradient (a window in which MJX or a QP blew up under reverse mode) skips the actor
update and is counted; the critic still learns from the window's (finite) rewards.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from train.envs import stagger_reset
from train.run_config import coerce

# Floor of the observation std (brax's default is 1e-6): 1/std multiplies every gradient through an observation,
# and in the first windows (the initial balance) many observations barely move. With 1e-3 the actor gradient of
# a tiny run was 5 % off central differences; with 1e-2 (below every std of a trained PPO policy's normaliser
# except the constant command entries) 0.07 %.
NORM_STD_MIN = 1e-2


@struct.dataclass
class TrainingState:
  """Everything a checkpoint restores: both networks, the target critic, both Adam states, statistics."""

  policy: dict
  value: dict
  target_value: dict
  actor_opt: optax.OptState
  critic_opt: optax.OptState
  normalizer: object  # brax running_statistics.RunningStatisticsState
  env_steps: object  # brax types.UInt64
  updates: jax.Array
  skipped: jax.Array  # updates whose actor gradient was non-finite


def td_lambda(reward, done, v_next, gamma: float, lam: float):
  """TD(lambda) targets (H, N) of a window: G_t = r_t + gamma ((1 - lam) v_{t+1} + lam G_{t+1}), cut at a
  done step and at the window's end (G_t = r_t + gamma v_{t+1}); v_next is 0 after a termination."""
  done = done.at[-1].set(1.0)

  def body(g_next, x):
    r, d, v = x
    g = r + gamma * jnp.where(d > 0, v, (1.0 - lam) * v + lam * g_next)
    return g, g

  return jax.lax.scan(body, jnp.zeros_like(reward[0]), (reward, done, v_next), reverse=True)[1]


class SHACLearner:
  """SHAC on a brax-wrapped differentiable env: `actor_grad` (the window, the expensive compile) and `learn`
  (actor step, critic fit, normaliser) as two jitted functions; the epoch loops over them on the host.

  run.apg holds the hyperparameters (see train.apg's CLI); run.probe_envs adds, after the training
  envs, that many envs stepped with the zero residual and as many with the policy (same episodes,
  outside the loss), whose rewards give the gain over the MPC."""

  def __init__(self, run, env, population: int = 1):
    from brax.envs.wrappers import training as wrappers
    from brax.training.acme import running_statistics

    from mjx_draco import policy as pol

    if not env.cfg.differentiable:
      raise ValueError("train.apg needs the differentiable env (env.make(..., differentiable=True))")
    run = coerce(run)  # a train.run_config.RunConfig (a dict: config.json's run)
    self.run, c = run, run.apg
    self.env = env
    self.episode_length = env.episode_length
    self.wrapped = wrappers.wrap(env, episode_length=self.episode_length, action_repeat=1)
    self.rs = running_statistics
    self.nets = pol.make_networks(env.observation_size, env.action_size,
                                  preprocess_observations_fn=running_statistics.normalize,
                                  hidden=tuple(c.hidden), value_hidden=tuple(c.value_hidden),
                                  clip_obs=c.clip_obs)
    self.horizon, self.gamma, self.lam = int(c.horizon), float(c.discounting), float(c.td_lambda)
    self.n_envs, self.n_probe = int(c.num_envs), int(run.probe_envs)
    self.steps_per_update = self.n_envs * self.horizon
    self.grad_clip = float(c.grad_clip)
    self.actor_opt = optax.adam(c.learning_rate, b1=c.betas[0], b2=c.betas[1])
    self.critic_opt = optax.chain(optax.clip_by_global_norm(self.grad_clip),
                                  optax.adam(c.critic_learning_rate, b1=c.betas[0], b2=c.betas[1]))
    n_samples = self.steps_per_update
    self.critic_mb = int(c.critic_minibatches)
    if n_samples % self.critic_mb:
      raise ValueError(f"--critic-minibatches {self.critic_mb} does not divide the {n_samples} samples of a window "
                       f"({self.n_envs} envs x horizon {self.horizon})")
    self.metric_keys = ("sum_reward", "length") + tuple(env.metric_names)
    reset = self.wrapped.reset
    if run.stagger:
      reset = lambda keys: stagger_reset(self.wrapped.reset, keys, episode_length=self.episode_length)  # noqa: E731
    self._reset_one = reset
    kind = np.repeat([0, 1, 2], [self.n_envs, self.n_probe, self.n_probe])  # train / zero residual / policy
    self.kind = jnp.asarray(kind)
    self.grad_traces = 0  # traces of the window's gradient (more than 1: a recompile)
    self.compile_info = {}
    self.reset_envs = jax.jit(self._reset_all)
    # the policies trained together (1, or train.apg --seeds), vmapped in one program always: every input of
    # actor_grad, learn, update and compile has a leading policy axis of that size (1 for one run)
    self.population = int(population)
    self.actor_grad = jax.jit(jax.vmap(self._actor_grad))
    self.warm_up = jax.jit(self._warm_up, static_argnums=(2, 3))
    self.learn = jax.jit(jax.vmap(self._learn))

  # ------------------------------------------------------------------ state

  def _reset_all(self, key):
    keys = jax.random.split(key, self.n_envs)
    if self.n_probe:  # both probe groups start the same episodes: a paired difference
      probe = jax.random.split(jax.random.fold_in(key, 0x9B0E), self.n_probe)
      keys = jnp.concatenate([keys, probe, probe])
    return self._reset_one(keys)

  def init_state(self, key, init=None) -> TrainingState:
    """A fresh training state; init: (normalizer, policy, value) params to start from (--init ppo:PATH)."""
    from brax.training import types

    k_pol, k_val = jax.random.split(key)
    obs_spec = jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32)
    if init is None:
      norm = self.rs.init_state(obs_spec)
      policy, value = self.nets.policy_network.init(k_pol), self.nets.value_network.init(k_val)
    else:
      norm, policy, value = init
    return TrainingState(policy=policy, value=value, target_value=value, actor_opt=self.actor_opt.init(policy),
                         critic_opt=self.critic_opt.init(value), normalizer=norm,
                         env_steps=types.UInt64(hi=jnp.uint32(0), lo=jnp.uint32(0)), updates=jnp.int32(0),
                         skipped=jnp.int32(0))

  def params(self, ts):
    """(normalizer, policy, value): what mjx_draco.policy.export_npz writes."""
    return ts.normalizer, ts.policy, ts.value

  # ------------------------------------------------------------------ the window

  def act(self, norm, policy, obs):
    """The deterministic action clip(mean, -1, 1)."""
    return jnp.clip(self.nets.policy_network.apply(norm, policy, obs)[0], -1.0, 1.0)

  def step(self, state, action):
    """brax's AutoResetWrapper.step of the wrapped env, also returning the observation before the reset."""
    steps = jnp.where(state.done > 0, 0, state.info["steps"])
    state = state.replace(done=jnp.zeros_like(state.done), info={**state.info, "steps": steps})
    state = self.wrapped.env.step(state, action)
    pre_obs = state.obs
    done = state.done > 0
    where = lambda x, y: jnp.where(jnp.reshape(done, done.shape + (1,) * (x.ndim - 1)), x, y)  # noqa: E731
    pipeline = jax.tree_util.tree_map(where, state.info["first_pipeline_state"], state.pipeline_state)
    return state.replace(pipeline_state=pipeline, obs=where(state.info["first_obs"], state.obs)), pre_obs

  def window(self, policy, norm, target_value, env_state, horizon=None, critic=True, until=None, per_env=False):
    """Roll the envs over one window; returns (per-env actor losses (train envs), (env states, data)).

    Per env: -(1/H) sum over the window's episode pieces of sum_t gamma^t r_t + gamma^(t+1) V(s_{t+1}) at
    the piece's end (V = 0 after a termination; without `critic` V = 0 everywhere: plain APG).

    For --grad-stats (plain APG only): `until` (traced, <= horizon) makes the loss that of a window of `until`
    steps (H = until; the steps after it are run but cut from the gradient: their rewards count 0 and their
    states and actions are stop_gradient, selected by `where`, so a non-finite value there cannot leak in),
    and `per_env` takes policy params with a leading axis of envs (each env acts with its own copy)."""
    h = horizon or self.horizon
    n = self.n_envs
    kind = self.kind[:, None]
    if until is not None and critic:
      raise ValueError("window(until=...) is the plain APG loss (critic=False)")
    act = (jax.vmap(lambda p, o: self.act(norm, p, o)) if per_env else lambda p, o: self.act(norm, p, o))

    def cut(live, tree):  # tree where live, else tree with its gradient stopped
      return jax.tree_util.tree_map(lambda x: jnp.where(live, x, jax.lax.stop_gradient(x)), tree)

    def body(carry, t):
      st, gam, acc = carry
      live = True if until is None else t < until
      if until is not None:
        st = cut(live, st)
      a = act(policy, st.obs)
      if until is not None:
        a = cut(live, a)
      if self.n_probe:  # probes: the zero residual and the policy outside the loss
        a = jnp.where(kind == 0, a, jnp.where(kind == 1, 0.0, jax.lax.stop_gradient(a)))
      nst, pre_obs = self.step(st, a)
      r = nst.reward * self.run.apg.reward_scaling
      if until is not None:
        r = jnp.where(live, r, 0.0)
      done = nst.done
      term = done * (1.0 - nst.info["truncation"])
      v = self.nets.value_network.apply(norm, target_value, pre_obs) if critic else jnp.zeros_like(r)
      v_next = jnp.where(term > 0, 0.0, v)
      acc = acc + gam * r
      ret = acc + gam * self.gamma * v_next
      ex = nst.info["episode_metrics"]
      out = dict(obs=st.obs, reward=jax.lax.stop_gradient(r), done=done, v_next=jax.lax.stop_gradient(v_next),
                 ret=ret, episodes={k: done * ex[k] for k in self.metric_keys})
      acc = jnp.where(done > 0, 0.0, acc)
      gam = jnp.where(done > 0, 1.0, gam * self.gamma)
      return (nst, gam, acc), out

    n_all = env_state.done.shape[0]
    init = (env_state, jnp.ones((n_all,)), jnp.zeros((n_all,)))
    (env_state, _, _), tr = jax.lax.scan(body, init, jnp.arange(h))
    ends = tr["done"].at[-1].set(1.0)
    loss = -jnp.sum((tr["ret"] * ends)[:, :n], axis=0) / (h if until is None else until)
    return loss, (jax.lax.stop_gradient(env_state), jax.tree_util.tree_map(jax.lax.stop_gradient, tr))

  def _actor_grad(self, ts, env_state):
    """(actor loss, its gradient w.r.t. the policy params, (env states after the window, window data))."""
    self.grad_traces += 1

    def f(policy):
      loss, aux = self.window(policy, ts.normalizer, ts.target_value, env_state)
      return jnp.mean(loss), aux

    (loss, aux), g = jax.value_and_grad(f, has_aux=True)(ts.policy)
    return loss, g, aux

  # ------------------------------------------------------------------ the update

  def _learn(self, ts, loss, grad, tr, key):
    """Actor step (clipped by global norm; skipped when non-finite), critic fit, target critic, normaliser."""
    c, n = self.run.apg, self.n_envs
    g_norm = optax.tree.norm(grad)
    ok = jnp.isfinite(g_norm) & jnp.isfinite(loss)
    scale = jnp.where(ok, jnp.minimum(1.0, self.grad_clip / jnp.maximum(g_norm, 1e-12)), 0.0)
    grad = jax.tree_util.tree_map(lambda x: jnp.where(ok, x, 0.0) * scale, grad)
    upd, a_opt = self.actor_opt.update(grad, ts.actor_opt)
    keep = lambda new, old: jax.tree_util.tree_map(lambda x, y: jnp.where(ok, x, y), new, old)  # noqa: E731
    policy = keep(optax.apply_updates(ts.policy, upd), ts.policy)
    a_opt = keep(a_opt, ts.actor_opt)

    train = jax.tree_util.tree_map(lambda x: x[:, :n], {k: tr[k] for k in ("obs", "reward", "done", "v_next")})
    target = td_lambda(train["reward"], train["done"], train["v_next"], self.gamma, self.lam)
    obs = jnp.reshape(train["obs"], (-1, train["obs"].shape[-1]))
    target = jnp.reshape(target, (-1,))

    def critic_loss(value, o, t):
      return jnp.mean(jnp.square(self.nets.value_network.apply(ts.normalizer, value, o) - t))

    def minibatch(carry, mb):
      value, opt = carry
      l, g = jax.value_and_grad(critic_loss)(value, *mb)
      upd, opt = self.critic_opt.update(g, opt)
      return (optax.apply_updates(value, upd), opt), l

    def sweep(carry, k):
      perm = jax.random.permutation(k, obs.shape[0])
      mbs = (jnp.reshape(obs[perm], (self.critic_mb, -1, obs.shape[-1])),
             jnp.reshape(target[perm], (self.critic_mb, -1)))
      carry, l = jax.lax.scan(minibatch, carry, mbs)
      return carry, jnp.mean(l)

    keys = jax.random.split(key, c.critic_iterations)
    (value, c_opt), c_loss = jax.lax.scan(sweep, (ts.value, ts.critic_opt), keys)
    alpha = c.target_alpha
    target_value = jax.tree_util.tree_map(lambda t, v: alpha * t + (1.0 - alpha) * v, ts.target_value, value)
    norm = self.rs.update(ts.normalizer, obs, std_min_value=NORM_STD_MIN)
    ts = ts.replace(policy=policy, value=value, target_value=target_value, actor_opt=a_opt, critic_opt=c_opt,
                    normalizer=norm, env_steps=ts.env_steps + self.steps_per_update, updates=ts.updates + 1,
                    skipped=ts.skipped + (~ok).astype(jnp.int32))
    stats = {k: jnp.sum(v[:, :n]) for k, v in tr["episodes"].items()}
    stats.update(episodes=jnp.sum(tr["done"][:, :n]), reward_per_step=jnp.mean(tr["reward"][:, :n]))
    if self.n_probe:
      p = self.n_probe
      stats["probe/zero_reward_per_step"] = jnp.mean(tr["reward"][:, n:n + p])
      stats["probe/policy_reward_per_step"] = jnp.mean(tr["reward"][:, n + p:])
    stats.update({"grad/norm": g_norm, "grad/nonfinite": (~ok).astype(jnp.float32), "loss/actor": loss,
                  "loss/critic_first": c_loss[0], "loss/critic": c_loss[-1], "critic/target_mean": jnp.mean(target)})
    return ts, stats

  def compile(self, ts, env_state) -> dict:
    """Trace and compile the window's gradient ahead of the first update (later calls reuse it): times and
    the compiled program's memory (jax's memory_analysis, also per env). Once per learner."""
    if self.compile_info:
      return self.compile_info
    t0 = time.time()
    lowered = self.actor_grad.lower(ts, env_state)
    t1 = time.time()
    compiled = lowered.compile()
    self.compile_info = dict(trace_s=t1 - t0, compile_s=time.time() - t1, horizon=self.horizon,
                             **program_memory(compiled, int(env_state.done.size)))
    return self.compile_info

  def update(self, ts, env_state, key):
    """One SHAC update: (training state, env states, stats on the device)."""
    loss, grad, (env_state, tr) = self.actor_grad(ts, env_state)
    ts, stats = self.learn(ts, loss, grad, tr, key)
    return ts, env_state, stats

  # ------------------------------------------------------------------ gradient health

  def _warm_up(self, env_state, key, lo: int, hi: int):
    """Every env stepped with the zero residual for its own draw of [lo, hi) steps (out of the initial
    balance, at spread phases of a footstep); forward only."""
    n_all = env_state.done.shape[0]
    k = jax.random.randint(key, (n_all,), lo, hi)
    zero = jnp.zeros((n_all, self.env.action_size))

    def body(st, t):
      nst, _ = self.step(st, zero)
      on = t < k
      return jax.tree_util.tree_map(lambda a, b: jnp.where(jnp.reshape(on, on.shape + (1,) * (a.ndim - 1)), a, b),
                                    nst, st), None

    return jax.lax.scan(body, env_state, jnp.arange(hi))[0]

  def batch_grads(self, ts, env_state, group, n_batches: int, horizon: int, until):
    """(per-env plain-APG losses (N,), the flat gradients (n_batches, P) of each batch's mean loss) of a window
    of `until` steps (traced, <= horizon: every horizon up to `horizon` runs this one program); group (N,)
    puts each env in a batch. One pass gives every batch's gradient: each batch acts with its own copy of the
    policy params, and the gradient of the sum of the batch means w.r.t. copy b is batch b's gradient."""
    from jax.flatten_util import ravel_pytree

    copies = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n_batches,) + x.shape), ts.policy)
    size = jax.ops.segment_sum(jnp.ones_like(group, jnp.float32), group, n_batches)

    def f(c):
      per_env = jax.tree_util.tree_map(lambda x: x[group], c)
      loss, _ = self.window(per_env, ts.normalizer, ts.target_value, env_state, horizon=horizon, critic=False,
                            until=until, per_env=True)
      return jnp.sum(jax.ops.segment_sum(loss, group, n_batches) / size), loss

    g, loss = jax.grad(f, has_aux=True)(copies)
    return loss, jax.vmap(lambda t: ravel_pytree(t)[0])(g)


def program_memory(compiled, n_envs: int) -> dict:
  """The compiled program's memory (jax's memory_analysis; {} where the backend gives none), also per env."""
  try:
    m = compiled.memory_analysis()
  except Exception:  # noqa: BLE001  (not implemented on some backends)
    m = None
  if m is None:
    return {}
  mib = 2.0**-20
  temp, args, outs = (int(getattr(m, f"{k}_size_in_bytes", 0) or 0) for k in ("temp", "argument", "output"))
  return dict(temp_mib=temp * mib, argument_mib=args * mib, output_mib=outs * mib,
              per_env_mib=(temp + args + outs) * mib / n_envs)


def _raise(msg):
  raise ValueError(msg)


def load_init(path: str, err=_raise) -> dict:
  """A PPO policy.npz as (architecture, task, mode, controller, arrays) for train.apg --init ppo:PATH;
  `err(msg)` reports a file that is none (train.apg's one-line error)."""
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  try:
    p = pol.load_policy(path)
    with np.load(path, allow_pickle=False) as f:
      arrays = {k: f[k] for k in f.files if k != "meta_json"}
  except (FileNotFoundError, ValueError) as e:
    err(f"--init ppo:{path}: {e}")
  n_value = len([k for k in arrays if k.startswith("value/params/hidden_") and k.endswith("/kernel")])
  value_hidden = [int(arrays[f"value/params/hidden_{i}/kernel"].shape[1]) for i in range(n_value - 1)]
  env = p.env_config.get("env", {})  # the action space it acts in (exports before the law: none, all three)
  law = env.get("residual_law") or []
  action = dict(residual_law=",".join(repr(float(x)) for x in law) if law else "none",  # exact: parsed again
                components=",".join(env.get("action_components", env_mod.COMPONENTS)))
  return dict(hidden=[int(w.shape[1]) for w, _ in p.layers], value_hidden=value_hidden, task=p.task, mode=p.mode,
              ctrl=env_mod.policy_ctrl(p.env_config), action=action, policy=p, arrays=arrays)


def init_params(trainer, path: str, key, err=_raise):
  """(normalizer, policy, value) from a PPO policy.npz, laid out as the trainer's networks: same keys as
  export_npz wrote them; the normaliser's running sums are rebuilt from its mean, std and count. `err(msg)`
  reports a policy of another architecture."""
  from brax.training import types

  p = load_init(path, err)
  p["policy"].check_env(trainer.env.obs_layout, task=trainer.env.task.name, mode=trainer.env.cfg.mode)
  arrays = p["arrays"]
  k_pol, k_val = jax.random.split(key)

  def fill(tree, prefix):
    def leaf(path, x):
      name = prefix + "/".join(str(getattr(q, "key", getattr(q, "idx", q))) for q in path)
      if name not in arrays or arrays[name].shape != x.shape:
        err(f"--init: {path} has no {name} of shape {x.shape} (not a PPO policy of this architecture)")
      return jnp.asarray(arrays[name], x.dtype)
    return jax.tree_util.tree_map_with_path(leaf, tree)

  policy = fill(trainer.nets.policy_network.init(k_pol), "policy/")
  value = fill(trainer.nets.value_network.init(k_val), "value/")
  norm = trainer.rs.init_state(jax.ShapeDtypeStruct((trainer.env.observation_size,), jnp.float32))
  count = int(arrays["obs_count"])
  std = jnp.asarray(arrays["obs_std"])
  norm = norm.replace(mean=jnp.asarray(arrays["obs_mean"]), std=std, summed_variance=jnp.square(std) * count,
                      count=types.UInt64(hi=jnp.uint32(count >> 32), lo=jnp.uint32(count & 0xFFFFFFFF)))
  return norm, policy, value
