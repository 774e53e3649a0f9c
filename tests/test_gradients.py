"""End-to-end differentiability of the RL env: the gradient of a few high-frequency steps' rewards
with respect to the residuals against central finite differences, and rot_log's gradient at the
identity. Apart from tests/test_env.py because the reverse-mode compile is the suite's longest."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_draco import env as env_mod
from mjx_draco import tasks


@pytest.mark.slow
def test_gradient_matches_finite_differences():
  """d(sum of rewards of 3 HF steps)/d(residuals) through MPC, swing, WBC (unrolled ADMM) and MJX physics
  is finite and agrees with central finite differences."""
  env = env_mod.make("forward", vx=(0.3, 0.3), cmd_change=None, stance="right", differentiable=True,
                     **tasks.NO_PERTURB)
  step = jax.jit(env.step)
  st = env.reset(jax.random.PRNGKey(0))
  for _ in range(16):
    st = step(st, jnp.zeros(3))
  assert bool(st.info["ctrl"].planned)  # in single support: the residual acts
  n = 3

  def total(a):  # a scan: the step is compiled (and differentiated) once for any n
    def body(s, ai):
      s = env.step(s, ai)
      return s, s.reward
    return jnp.sum(jax.lax.scan(body, st, a)[1])

  a0 = jnp.full((n, 3), 0.1)
  # Compiled without a persistent-cache entry: on the 2-core CPU, XLA's executable.serialize() of this
  # program has crashed the pytest worker (a segmentation fault) in every cold-cache run of the suite
  # (docs/PERF.md, "A known CPU problem"); JAX skips the write for programs that compile faster than this.
  limit = jax.config.jax_persistent_cache_min_compile_time_secs
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
  try:
    g = np.asarray(jax.jit(jax.grad(total))(a0))
  finally:
    jax.config.update("jax_persistent_cache_min_compile_time_secs", limit)
  assert np.isfinite(g).all() and np.abs(g).max() > 0

  def f(a):  # the same sum with the compiled forward step
    s, tot = st, 0.0
    for i in range(n):
      s = step(s, a[i])
      tot += float(s.reward)
    return tot

  eps = 1e-3  # 0.05 mm of target: well inside the smoothness kernel's 17.5 mm width
  fd = np.zeros_like(g)
  for i in range(n):
    for j in range(3):
      e = jnp.zeros((n, 3)).at[i, j].set(eps)
      fd[i, j] = (f(a0 + e) - f(a0 - e)) / (2 * eps)
  err = np.linalg.norm(g - fd) / np.linalg.norm(fd)
  print("gradient", g.tolist(), "finite differences", fd.tolist(), "relative error", err)
  assert err < 0.02


def test_rot_log_gradient_at_identity():
  """geometry.rot_log has a finite gradient at (and near) the identity, equal to finite differences."""
  from mjx_draco import geometry

  axis = jnp.array([0.3, -0.5, 0.8])
  f = lambda t: jnp.sum(geometry.rot_log(jax.scipy.linalg.expm(t * geometry.skew(axis))) * jnp.array([1.0, 2.0, 3.0]))  # noqa: E731
  for t0 in (0.0, 1e-6, 1e-3, 0.5):
    g = float(jax.grad(f)(jnp.float32(t0)))
    assert np.isfinite(g)
    np.testing.assert_allclose(g, float(axis @ jnp.array([1.0, 2.0, 3.0])), rtol=2e-3)
