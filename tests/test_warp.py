"""The RL env on MuJoCo Warp (EnvConfig.physics="warp"): the batch-wide contact buffer through selects, slices and
stacks (robot.map_envs; on any machine), and the Warp env against the JAX env through brax's wrappers (where warp-lang
is installed: not in CI; `pip install warp-lang` runs it on a CPU in about two minutes)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_draco import robot


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class _FakeWarpImpl:
  """The two kinds of leaf a MuJoCo Warp Data holds: per env (qacc_warmstart) and batch-wide (contact__pos)."""
  qacc_warmstart: jax.Array
  contact__pos: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class _FakeData:
  qpos: jax.Array
  _impl: _FakeWarpImpl


def _fake(n, value, contacts=24):
  return _FakeData(qpos=jnp.full((n, 3), value, jnp.float32),
                   _impl=_FakeWarpImpl(qacc_warmstart=jnp.full((n, 2), value, jnp.float32),
                                       contact__pos=jnp.full((contacts, 3), 10.0 * value, jnp.float32)))


def test_the_batch_wide_fields_are_mjx_warps():
  # the names robot.map_envs keeps whole are those MJX's own vmap rule keeps unbatched
  from mujoco.mjx.warp import types as warp_types

  assert robot.WARP_SHARED == frozenset(warp_types.DATA_NON_VMAP)
  assert {"contact__pos", "contact__worldid", "nacon", "naconmax"} <= robot.WARP_SHARED
  assert "qpos" not in robot.WARP_SHARED and "qacc_warmstart" not in robot.WARP_SHARED


def test_jax_data_has_no_batch_wide_field():
  # on the JAX implementation map_envs is tree_map: no leaf of its Data is mistaken for Warp's contact buffer
  from mujoco import mjx

  d = mjx.make_data(robot.load_model(), impl="jax")
  paths = [p for p, _ in jax.tree_util.tree_flatten_with_path(d)[0]]
  assert len(paths) > 50 and not any(robot.shared_leaf(p) for p in paths)


def test_where_take_and_slices_leave_the_contact_buffer_whole():
  from train import run_folder

  a, b = _fake(4, 1.0), _fake(4, 2.0, contacts=24)
  # a select, as env.step writes it: per-env leaves selected, the buffer from b
  c = jnp.array([True, False, True, False])
  out = robot.data_where(c[:, None], a, b)  # c over the envs of (4, 3) and (4, 2)
  np.testing.assert_array_equal(out.qpos[:, 0], [1.0, 2.0, 1.0, 2.0])
  np.testing.assert_array_equal(out._impl.qacc_warmstart[:, 1], [1.0, 2.0, 1.0, 2.0])
  np.testing.assert_array_equal(out._impl.contact__pos, b._impl.contact__pos)  # not selected: b's, whole
  # a table entry: per-env leaves indexed, the buffer as it is (indexing it would take contact 2's position)
  t = robot.data_take(_fake(3, 1.0), 2)
  assert t.qpos.shape == (3,) and t._impl.contact__pos.shape == (24, 3)
  # the policy axis of a population: stacked and sliced on the per-env leaves only
  s = run_folder.stack([_fake(4, 1.0), _fake(4, 2.0)])
  assert s.qpos.shape == (2, 4, 3) and s._impl.contact__pos.shape == (24, 3)
  np.testing.assert_array_equal(s._impl.contact__pos, 10.0)  # the first tree's
  m = run_folder.member(s, 1)
  assert m.qpos.shape == (4, 3) and float(m.qpos[0, 0]) == 2.0 and m._impl.contact__pos.shape == (24, 3)
  # and on trees without such fields it is tree_map
  plain = {"x": jnp.arange(6.0).reshape(2, 3)}
  np.testing.assert_array_equal(run_folder.member(plain, 1)["x"], [3.0, 4.0, 5.0])


_WARP = robot.warp_available()


@pytest.mark.skipif(bool(_WARP), reason=_WARP or "warp-lang present")
def test_warp_env_follows_the_jax_env_through_an_auto_reset():
  """4 envs x 60 RL steps of the forward task at the zero residual through brax's vmap, episode (40 steps) and
  auto-reset wrappers, on MuJoCo Warp and on MJX's JAX implementation from the same keys: the base positions agree
  to 0.08 mm before the reset (CPU, 2026-12-25) and to 0.01 mm after it (the same first state again), the rewards
  to 2.4e-4, the episode ends on the same steps; no iteration warning is printed (put_model turns those off)."""
  from brax.envs.wrappers import training as wrappers

  from mjx_draco import env as env_mod

  n, steps, ep = 4, 60, 40
  out = {}
  for physics in ("warp", "jax"):
    env = env_mod.make("forward", physics=physics, warp_worlds=n, episode_length=ep)
    w = wrappers.wrap(env, episode_length=ep, action_repeat=1)
    st = jax.jit(w.reset)(jax.random.split(jax.random.PRNGKey(0), n))

    def run(st, w=w):
      def body(st, _):
        st = w.step(st, jnp.zeros((n, 3)))
        return st, (st.pipeline_state.qpos[:, :3], st.done, st.reward)
      return jax.lax.scan(body, st, None, length=steps)[1]

    out[physics] = [np.asarray(x) for x in jax.jit(run)(st)]
  (xw, dw, rw), (xj, dj, rj) = out["warp"], out["jax"]
  err = np.abs(xw - xj).max(axis=(1, 2))
  assert err[: ep - 1].max() < 1e-3, err  # 0.08 mm measured
  assert err[ep - 1] < 2e-4, err  # the reset restored the first state in both: 0.01 mm measured
  np.testing.assert_array_equal(dw, dj)
  assert dw[ep - 1].all() and not dw[: ep - 1].any()  # the episode wrapper's truncation, the same step
  assert np.abs(rw - rj).max() < 3e-3
  assert env_mod.make("forward", physics="warp").worlds == env_mod.WARP_WORLDS


@pytest.mark.skipif(bool(_WARP), reason=_WARP or "warp-lang present")
def test_warp_iteration_warnings_are_the_enums():
  from mujoco.mjx.third_party.mujoco_warp._src import types as mjw_types

  flags = mjw_types.OverflowType
  assert robot.WARP_ITERATION_WARNINGS == int(flags.ITERATIONS | flags.LS_ITERATIONS)
  mx = robot.put_model(robot.load_model(), "warp")
  on = int(mx.opt._impl.warn_overflow)
  assert not on & robot.WARP_ITERATION_WARNINGS and on & int(flags.NARROWPHASE) and on & int(flags.NEFC)
