"""The PPO learner of train.ppo (PPOLearner): brax's PPO pieces (losses, unrolls, running observation statistics,
`envs.training.wrap`) in one compiled multi-update epoch of a population of policies, vmapped over a leading policy
axis always (one run: a population of one; --seeds, --task A,B: several), or of one policy data-parallel over local
devices (pmap over the axis `i`, the policy axis inside the pmapped function).

Nothing here touches the file system: train.ppo drives the epochs and train.run_folder keeps the run folder.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from train import config as tconfig
from train.envs import env_overrides, stagger_reset, task_and_reward
from train.run_config import coerce
from train.run_folder import member, member_runs, stack

AXIS = "i"  # the pmap axis (brax's _PMAP_AXIS_NAME)


class PPOLearner:
  """brax PPO pieces with a compiled multi-update epoch: `jax.jit` on one device, `jax.pmap` over
  run.devices local devices (envs split evenly, gradients and normaliser statistics averaged).

  Every tree carries the policy axis (size `pop`): training states, keys and stats lead with it, env states too on
  one device. With several devices, `replicate` / `unreplicate` move a training state to / from the devices
  (a leading axis of size devices before the policy axis), `reset_envs` returns env states sharded over them,
  (device, policy, env, ...), and `epoch` takes and returns the replicated training state (its stats come back
  un-replicated); `env_axis` is the policy axis of env states. A key without the policy axis (one policy's, as
  eval.bench and the tests pass it) makes `init_state`, `reset_envs` and `epoch` take and give that policy's trees
  without it."""

  def __init__(self, run, env=None):
    import optax
    from brax.envs.wrappers import training as wrappers
    from brax.training import gradients
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import losses as ppo_losses
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    from mjx_draco import env as env_mod
    from mjx_draco import policy as pol

    run = coerce(run)  # a train.run_config.RunConfig (a dict: config.json's run)
    self.run, c = run, run.ppo
    self.env = env or env_mod.make(run.task, mode=run.mode, **env_overrides(run))
    self.episode_length = self.env.episode_length
    self.wrapped = wrappers.wrap(NonFiniteGuard(self.env), episode_length=self.episode_length, action_repeat=1)
    self.nets = pol.make_networks(self.env.observation_size, self.env.action_size,
                                  preprocess_observations_fn=running_statistics.normalize,
                                  init_noise_std=c.init_noise_std, clip_obs=c.clip_obs, hidden=c.policy_hidden,
                                  value_hidden=c.value_hidden)
    self.make_policy = ppo_networks.make_inference_fn(self.nets)
    self.optimizer = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.learning_rate))
    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss, ppo_network=self.nets, entropy_cost=c.entropy_cost,
        discounting=c.discounting, reward_scaling=c.reward_scaling, gae_lambda=c.gae_lambda,
        clipping_epsilon=c.clipping_epsilon, normalize_advantage=c.normalize_advantage,
        vf_coefficient=c.vf_loss_coefficient)
    self.n_devices = int(run.devices)
    self.axis = AXIS if self.n_devices > 1 else None  # None: the single-device (jit) path
    self.pop = len(member_runs(run))  # policies trained together (vmapped), --seeds (and --task A,B)
    self.specs = None  # a population over tasks: each member's task and reward as data (DracoEnv.spec), stacked
    if len(run.tasks) > 1:
      self.specs = stack([self.env.spec(*task_and_reward(m)) for m in member_runs(run)])
    self.n_probe = int(run.probe_envs)
    self.noise = c.noise  # runs written before --noise existed drew it every step (run_config.PPO_LEGACY)
    self.sigma = tconfig.noise_schedule(c.noise_schedule)  # None: a learned std
    self.grad_fn = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=self.axis, has_aux=True)
    self.rs = running_statistics
    self.TrainingState, self.PPONetworkParams = brax_ppo.TrainingState, ppo_losses.PPONetworkParams
    self.n_envs, self.unroll = c.num_envs, c.unroll_length
    self.bs, self.nmb, self.n_sgd = c.batch_size, c.num_minibatches, c.num_updates_per_batch
    self.n_unrolls = self.bs * self.nmb // self.n_envs  # on every device: envs / devices envs each
    self.envs_local = self.n_envs // max(1, self.n_devices)  # training envs on each device
    msg = tconfig.device_error(self.n_devices, jax.local_device_count(), self.n_envs, self.bs, self.nmb)
    if msg:  # the CLI checks this first; a PPOLearner built from Python gets the same message
      raise ValueError(msg)
    self.steps_per_update = self.bs * self.nmb * self.unroll
    n_updates = -(-run.timesteps // self.steps_per_update)
    self.epoch_updates = run.epoch_updates or max(1, -(-n_updates // 50))
    self.n_epochs = -(-n_updates // self.epoch_updates)
    self.metric_keys = ("sum_reward", "length") + tuple(self.env.metric_names)
    self.epoch_traces = 0
    reset = self.wrapped.reset
    if run.stagger:  # runs written before --stagger existed start in phase (run_config.LEGACY)
      reset = functools.partial(stagger_reset, self.wrapped.reset, episode_length=self.episode_length)
    self._reset_one = reset
    self.env_axis = 0 if self.axis is None else 1  # the policy axis of env states (and of a replicated state)
    if self.axis is None:
      self.devices = jax.local_devices()[:1]
      self._epoch = jax.jit(jax.vmap(self._epoch_fn), donate_argnums=(0, 1))
      self._reset = jax.jit(jax.vmap(self._reset_all))
    else:
      self.devices = jax.local_devices()[:self.n_devices]
      self._per_device = jax.sharding.NamedSharding(jax.sharding.Mesh(np.asarray(self.devices), (AXIS,)),
                                                    jax.sharding.PartitionSpec(AXIS))
      self._epoch = jax.pmap(jax.vmap(self._epoch_fn), axis_name=AXIS, devices=self.devices, donate_argnums=(0, 1))
      self._reset = jax.pmap(jax.vmap(self._reset_all), axis_name=AXIS, devices=self.devices)

  def _reset_all(self, keys, spec=None):
    """Env states of one policy: the training envs (keys) and, with probes, n_probe envs stepped with the zero
    residual and n_probe with the deterministic policy (the same keys for both groups, drawn from the first
    training key), in one batch (training envs first), so that one compiled env step serves all of them."""
    if self.n_probe:  # both probe groups start the same episodes, so their difference is paired
      probe = jax.random.split(jax.random.fold_in(keys[0], 0x9B0E), self.n_probe)
      keys = jnp.concatenate([keys, probe, probe])
    eps = jax.random.normal(jax.random.fold_in(keys[0], 0xE95), (keys.shape[0], self.env.action_size))
    st = self._reset_one(keys)
    if spec is not None:  # this member's task: every env (probes too) restarted on its spec, kept by later episodes
      st = jax.vmap(self.env.retask, in_axes=(0, None))(st, spec)
    return dict(st=st, eps=eps)

  def init_state(self, key):
    """A fresh training state of every policy from one key each, stacked on the policy axis (a key alone: that
    policy's state alone)."""
    lone = _lone(key)
    ts = jax.vmap(self._init_one)(key[None] if lone else key)
    return member(ts, 0) if lone else ts

  def _init_one(self, key):
    from brax.training import types

    k_pol, k_val = jax.random.split(key)
    params = self.PPONetworkParams(policy=self.nets.policy_network.init(k_pol),
                                   value=self.nets.value_network.init(k_val))
    obs_spec = jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32)
    return self.TrainingState(optimizer_state=self.optimizer.init(params), params=params,
                              normalizer_params=self.rs.init_state(obs_spec),
                              env_steps=types.UInt64(hi=jnp.uint32(0), lo=jnp.uint32(0)))

  def replicate(self, tree):
    """A host/single-device pytree -> one copy per device (identity on one device), laid out as the
    epoch's outputs are, so that a fresh or restored state does not make the epoch trace again."""
    if self.axis is None:
      return tree
    return jax.tree_util.tree_map(
        lambda x: self._split_over_devices(jnp.broadcast_to(x, (self.n_devices,) + jnp.shape(x))), tree)

  def unreplicate(self, tree):
    """Device 0's copy of a replicated pytree (identity on one device); as brax's `_unpmap`."""
    if self.axis is None:
      return tree
    return jax.tree_util.tree_map(lambda x: x.addressable_shards[0].data.squeeze(0), tree)

  def reset_envs(self, key):
    """Every policy's env states from one key each (a key alone: that policy's env states alone)."""
    lone = _lone(key)
    keys = jax.vmap(lambda k: jax.random.split(k, self.n_envs))(key[None] if lone else key)
    if self.axis is not None:  # the same env keys as one device, envs / devices per device
      keys = jnp.reshape(keys, (keys.shape[0], self.n_devices, -1) + keys.shape[2:])
      keys = self._split_over_devices(jnp.swapaxes(keys, 0, 1))
    env = self._reset(keys, self.specs)
    return self._placed(self.env_member(env, 0)) if lone else env

  def env_member(self, env, k: int):
    """Policy k's env states (on several devices still sharded over them, as one policy's were before the axis)."""
    return member(env, k, self.env_axis)

  def place_envs(self, envs: list):
    """Each policy's env states (`env_member`'s layout, restored on the host) stacked and laid out as `reset_envs`
    lays them out (sharded over the devices)."""
    return self._placed(stack(envs, self.env_axis))

  def _placed(self, tree):
    """A tree of device arrays (leading axis: devices) sharded over the devices (identity on one device)."""
    if self.axis is None:
      return tree
    return jax.tree_util.tree_map(self._split_over_devices, tree)

  def _split_over_devices(self, x):
    """Slice i of x's leading axis onto device i (pmap refuses an input committed to one device, e.g. a
    key restored from a checkpoint)."""
    return jax.device_put(x, self._per_device)

  def _scheduled_std(self, ts):
    """With --noise-schedule: ts whose policy log-std is the schedule's at ts's env-step count (set before and
    after every update; its gradient is zeroed, so it acts and enters the loss as a constant)."""
    if self.sigma is None:
      return ts
    log_std = jnp.log(self.sigma[0] + (self.sigma[1] - self.sigma[0]) * self._progress(ts))
    pol = ts.params.policy
    std = pol["params"]["std_logparam"]
    pol = {**pol, "params": {**pol["params"], "std_logparam": {**std, "log_value": jnp.full_like(
        std["log_value"], log_std)}}}
    return ts.replace(params=ts.params.replace(policy=pol))

  def _progress(self, ts):
    """The share of the run's target (--timesteps) that ts's env-step count has reached, in [0, 1]: where the
    --noise-schedule and --lr-end schedules stand."""
    steps = ts.env_steps.lo.astype(jnp.float32) + ts.env_steps.hi.astype(jnp.float32) * 4294967296.0
    return jnp.clip(steps / max(1, self.run.timesteps), 0.0, 1.0)

  def _lr_factor(self, ts):
    """--lr-end: the learning rate's share at ts's env-step count, linear from 1 at the first step to lr_end at the
    run's target (--timesteps) and lr_end after it (Adam's step is linear in its rate, so its update is scaled)."""
    return 1.0 + (self.run.ppo.lr_end - 1.0) * self._progress(ts)

  def _update(self, ts, env_state, key):
    ts = self._scheduled_std(ts)
    lr_factor = self._lr_factor(ts)
    k_unroll, k_sgd = jax.random.split(key)
    extra = ("truncation", "episode_metrics", "episode_done")
    step = functools.partial(self._actor_step, ts.normalizer_params, ts.params.policy, extra=extra)

    def collect(carry, _):
      st, k = carry
      k, k_next = jax.random.split(k)
      st, data = jax.lax.scan(step, st, jax.random.split(k, self.unroll))
      return (st, k_next), data

    (env_state, _), data = jax.lax.scan(collect, (env_state, k_unroll), (), length=self.n_unrolls)
    probe = {"count/nonfinite": jnp.sum(data.extras["state_extras"]["nonfinite"])}  # training and probe envs
    if self.n_probe:
      e, p = self.envs_local, self.n_probe
      probe["probe/zero_reward_per_step"] = jnp.mean(data.reward[:, :, e:e + p])
      probe["probe/policy_reward_per_step"] = jnp.mean(data.reward[:, :, e + p:])
      data = jax.tree_util.tree_map(lambda x: x[:, :, :e], data)
    # (n_unrolls, unroll, envs, ...) -> (n_unrolls * envs, unroll, ...)
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 1, 2), data)
    data = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
    norm = self.rs.update(ts.normalizer_params, data.observation, pmap_axis_name=self.axis)

    def minibatch(carry, mb):
      opt, params, k = carry
      k, k_loss = jax.random.split(k)
      (_, m), g = self.grad_fn(params, norm, mb, k_loss)
      if self.sigma is not None:  # a scheduled std is a constant of the loss
        g = g.replace(policy=jax.tree_util.tree_map_with_path(
            lambda p, x: jnp.zeros_like(x) if "std_logparam" in jax.tree_util.keystr(p) else x, g.policy))
      upd, opt = self.optimizer.update(g, opt)
      if self.run.ppo.lr_end != 1.0:
        upd = jax.tree_util.tree_map(lambda u: u * lr_factor, upd)
      import optax

      return (opt, optax.apply_updates(params, upd), k), m

    def sgd(carry, _):
      opt, params, k = carry
      k, k_perm, k_mb = jax.random.split(k, 3)
      shuf = jax.tree_util.tree_map(
          lambda x: jnp.reshape(jax.random.permutation(k_perm, x), (self.nmb, -1) + x.shape[1:]), data)
      (opt, params, _), m = jax.lax.scan(minibatch, (opt, params, k_mb), shuf)
      return (opt, params, k), m

    (opt, params, _), loss_m = jax.lax.scan(sgd, (ts.optimizer_state, ts.params, k_sgd), (), length=self.n_sgd)
    ts = self._scheduled_std(self.TrainingState(optimizer_state=opt, params=params, normalizer_params=norm,
                                                env_steps=ts.env_steps + self.steps_per_update))
    ex = data.extras["state_extras"]
    done = ex["episode_done"]
    stats = {k: jnp.sum(ex["episode_metrics"][k] * done) for k in self.metric_keys}
    stats["episodes"] = jnp.sum(done)
    stats["reward_per_step"] = jnp.mean(data.reward)
    stats.update({f"loss/{k}": jnp.mean(v) for k, v in loss_m.items()})
    stats.update(probe)
    return ts, env_state, stats

  def _actor_step(self, normalizer_params, policy_params, env, key, extra=()):
    """One env step of every env of a policy (brax's `acting.actor_step` with two additions): the exploration
    noise is drawn afresh every step (noise "step", brax's) or held from one footstep to the next (noise
    "footstep": redrawn after a leg switch and at an episode's start), and the probe envs after the training
    envs take the zero residual and the deterministic action."""
    st, eps = env["st"], env["eps"]
    loc, scale = self.nets.policy_network.apply(normalizer_params, policy_params, st.obs)
    fresh = jax.random.normal(key, loc.shape, loc.dtype)
    if self.noise == "footstep":
      switched = st.metrics.get("switch", jnp.zeros_like(st.done))  # the last step ended a footstep
      redraw = (switched > 0) | (st.done > 0)
      eps = jnp.where(redraw[:, None], fresh, eps)
    else:
      eps = fresh
    raw = loc + scale * eps
    dist = self.nets.parametric_action_distribution
    extras = dict(log_prob=dist.log_prob((loc, scale), raw), raw_action=raw, distribution_params=(loc, scale))
    action = dist.postprocess(raw)
    if self.n_probe:
      kind = jnp.asarray(np.repeat([0, 1, 2], [self.envs_local, self.n_probe, self.n_probe]))[:, None]
      action = jnp.where(kind == 0, action, jnp.where(kind == 1, 0.0, dist.postprocess(loc)))
    nst = self.wrapped.step(st, action)  # a non-finite step was ended by NonFiniteGuard, then auto-reset
    from brax.training import types

    state_extras = {x: nst.info[x] for x in extra}
    state_extras["nonfinite"] = nst.info["nonfinite"]
    tr = types.Transition(observation=st.obs, action=action, reward=nst.reward, discount=1 - nst.done,
                          next_observation=nst.obs, extras=dict(policy_extras=extras, state_extras=state_extras))
    return dict(st=nst, eps=eps), tr

  def _epoch_fn(self, ts, env_state, key):
    self.epoch_traces += 1  # at trace time only: more than 1 means a recompile
    def body(carry, k):
      ts, st = carry
      ts, st, stats = self._update(ts, st, k)
      return (ts, st), stats

    (ts, env_state), stats = jax.lax.scan(body, (ts, env_state), jax.random.split(key, self.epoch_updates))
    means = ("loss/", "reward_per_step", "probe/")
    summed = {k: (jnp.sum(v) if not k.startswith(means) else jnp.mean(v)) for k, v in stats.items()}
    if self.axis is not None:  # episode sums and counts add up over the devices; equal batches: mean of means
      summed = {k: (jax.lax.pmean(v, AXIS) if k.startswith(means) else jax.lax.psum(v, AXIS))
                for k, v in summed.items()}
    return ts, env_state, summed

  def member(self, tree, k: int):
    """Policy k's slice of a host tree (training state, key, stats) of every policy. eval.bench holds one policy's
    trees without the axis (from a key alone): with one policy (pop 1) they are their own member."""
    return tree if self.pop == 1 else member(tree, k)

  def epoch(self, ts, env_state, key):
    """One compiled epoch of every policy; (training state, env states, stats), stats un-replicated, each with
    the policy axis (one key per policy; a key alone: one policy's trees without the axis, in and out)."""
    lone, ax = _lone(key), self.env_axis
    if lone:
      from mjx_draco import robot  # pylint: disable=import-outside-toplevel

      ts, env_state = self._placed(robot.map_envs(lambda x: jnp.expand_dims(x, ax), (ts, env_state)))
      key = key[None]
    ts, env_state = _strip_weak_type((ts, env_state))  # one compile whatever the arrays' origin
    if self.axis is None:
      ts, env_state, stats = self._epoch(ts, env_state, key)
    else:  # device d's key of policy p: split(key[p], devices)[d], as one policy's before the axis
      keys = self._split_over_devices(jax.vmap(lambda k: jax.random.split(k, self.n_devices), out_axes=1)(key))
      ts, env_state, stats = self._epoch(ts, env_state, keys)
      stats = self.unreplicate(stats)
    if lone:
      return (*self._placed(member((ts, env_state), 0, ax)), member(stats, 0))
    return ts, env_state, stats

  def params(self, ts):
    return (ts.normalizer_params, ts.params.policy, ts.params.value)


class NonFiniteGuard:
  """Wraps a single-env brax Env, under brax's training wrappers: a step whose observation or reward is not
  finite (an env that blew up) ends the episode with reward 0 and `info["nonfinite"]` = 1, so brax's auto-reset
  restarts the env from its first state in the same step (its one select) and no update sees the values."""

  def __init__(self, env):
    self.env = env

  def __getattr__(self, name):
    return getattr(self.env, name)

  def reset(self, rng):
    state = self.env.reset(rng)
    return state.replace(info={**state.info, "nonfinite": jnp.zeros((), jnp.float32)})

  def step(self, state, action):
    nst = self.env.step(state, action)
    bad = ~(jnp.isfinite(nst.obs).all() & jnp.isfinite(nst.reward))
    return nst.replace(obs=jnp.where(bad, 0.0, nst.obs), reward=jnp.where(bad, 0.0, nst.reward),
                       done=jnp.where(bad, 1.0, nst.done), info={**nst.info, "nonfinite": bad.astype(jnp.float32)})


def _lone(key) -> bool:
  """Whether `key` is one policy's key alone, without the policy axis (a raw key's shape is (2,), a typed one's ())."""
  return jnp.ndim(key) == (0 if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else 1)


def _strip_weak_type(tree):
  """Every leaf a strongly typed array (Python scalars too, e.g. the normaliser's std_eps), so that the
  epoch's inputs have the same types as its outputs: one compile, also after a resume."""
  return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=jnp.asarray(x).dtype), tree)
