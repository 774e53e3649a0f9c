"""Whole episodes of an RL env under any action rule, counted up to the first termination.

Shared by the studies in tools/ (tools.train_dist_eval, tools.explore_noise):

  from eval.episodes import masked_episode
  alive, ret, steps, terms = jax.vmap(lambda k: masked_episode(env, k, lambda obs, k: 0.0 * obs[:3]))(keys)

brax's auto-reset would start a new episode after a termination; here the env is stepped without the
wrapper for exactly `length` steps, and every sum stops at the first `done`.
"""
import jax
import jax.numpy as jnp


def masked_episode(env, reset_key, action_fn, step_keys=None, length=None, law=None, hold: bool = False,
                   action_stats: bool = False):
  """One episode from env.reset(reset_key): action_fn(obs, k) -> action at each of `length` steps
  (default env.episode_length), k from step_keys (one per step) or the step index. Returns
  (alive at the end (0/1), return, steps counted, {reward/<term>: episode sum}), all summed only up
  to the first termination. `law` (a bool, may be traced): keep the env's scripted law (DracoEnv.with_law).
  `hold`: k stays the first step's until a step ends a footstep (a leg switch), then takes that step's
  successor's, as train.ppo's footstep-held exploration noise (--noise footstep) redraws. `action_stats`: the
  sums also hold "action/abs", the sum of |action| per component, and "action/change", the sum of
  |action - the previous step's| per component (from the second step), over the counted steps."""
  length = env.episode_length if length is None else length
  st = env.reset(reset_key)
  if law is not None:
    st = env.with_law(st, law)
  xs = jnp.arange(length) if step_keys is None else step_keys

  def body(carry, k):
    st, alive, ret, n, terms, held, fresh, prev = carry
    if hold:
      k = jax.tree_util.tree_map(lambda a, b: jnp.where(fresh, a, b), k, held)
    a = action_fn(st.obs, k)
    nx = env.step(st, a)
    ret = ret + alive * nx.reward
    upd = {name: nx.metrics[name] for name in terms if name.startswith("reward/")}
    if action_stats:
      upd.update({"action/abs": jnp.abs(a), "action/change": jnp.where(n > 0, jnp.abs(a - prev), 0.0)})
    terms = {name: terms[name] + alive * upd[name] for name in terms}
    n = n + alive
    alive = alive * (1.0 - nx.done)
    return (nx, alive, ret, n, terms, k, nx.metrics["switch"] > 0, jnp.asarray(a, jnp.float32)), None

  terms0 = {name: jnp.float32(0.0) for name in st.metrics if name.startswith("reward/")}
  k0 = jax.tree_util.tree_map(lambda x: x[0], xs)
  a0 = jnp.zeros(jax.eval_shape(lambda: action_fn(st.obs, k0)).shape, jnp.float32)  # the previous action
  if action_stats:
    terms0.update({"action/abs": a0, "action/change": a0})
  init = (st, 1.0, 0.0, 0.0, terms0, k0, jnp.array(True), a0)
  (_, alive, ret, n, terms, _, _, _), _ = jax.lax.scan(body, init, xs)
  return alive, ret, n, terms
