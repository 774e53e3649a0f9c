"""Shared test setup: CPU only, persistent compilation cache, compiled MJX functions shared by tests."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MJX_DRACO_CACHE", os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache"))

import mjx_draco.compat  # noqa: E402,F401  (shims + cache before anything compiles)
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def draco():
  """(mj_model, index, mjx_model) of DRACO 3, loaded once."""
  from mjx_draco import robot

  m = robot.load_model()
  return m, robot.make_index(m), robot.put_model(m)
