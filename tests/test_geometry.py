"""geometry: rotations vs scipy.spatial.transform.Rotation at generic angles (not only at zero roll/pitch)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjx_draco import geometry


def _generic_angles(n=40, seed=0):
  """(roll, pitch, yaw) away from the degenerate points: |pitch| < 1.4, all three generic."""
  rng = np.random.default_rng(seed)
  return np.stack([rng.uniform(-3.0, 3.0, n), rng.uniform(-1.4, 1.4, n),
                   rng.uniform(-3.1, 3.1, n)], 1)


def test_rot_z_matches_scipy():
  for yaw in (-2.5, -0.3, 0.7, 3.0):
    np.testing.assert_allclose(np.asarray(geometry.rot_z(jnp.float32(yaw))),
                               Rotation.from_euler("z", yaw).as_matrix(), atol=1e-6)


def test_euler_zyx_matches_scipy():
  """R = Rz(yaw) Ry(pitch) Rx(roll) (scipy intrinsic 'ZYX'): returns (roll, pitch, yaw)."""
  ang = _generic_angles()
  mats = Rotation.from_euler("ZYX", ang[:, ::-1]).as_matrix()
  got = np.asarray(jax.vmap(geometry.euler_zyx)(jnp.asarray(mats, jnp.float32)))
  np.testing.assert_allclose(got, ang, atol=1e-6)  # measured 1.9e-7
  # And on arbitrary rotations, scipy's own decomposition of the same matrix.
  rots = Rotation.random(40, random_state=1)
  got = np.asarray(jax.vmap(geometry.euler_zyx)(jnp.asarray(rots.as_matrix(), jnp.float32)))
  np.testing.assert_allclose(got, rots.as_euler("ZYX")[:, ::-1], atol=1e-6)  # 1.8e-7


def test_heading_is_scipy_zyx_yaw():
  """Heading = yaw of the ZYX decomposition, whatever the roll and pitch."""
  ang = _generic_angles(seed=2)
  mats = Rotation.from_euler("ZYX", ang[:, ::-1]).as_matrix()
  got = np.asarray(jax.vmap(geometry.heading)(jnp.asarray(mats, jnp.float32)))
  np.testing.assert_allclose(got, ang[:, 2], atol=1e-6)  # measured 1.6e-7


@pytest.mark.parametrize("angle", [1e-7, 1e-3, 0.4, 1.5, 2.5, 3.1])
def test_rot_log_matches_scipy(angle):
  rng = np.random.default_rng(3)
  axes = rng.normal(size=(8, 3))
  axes /= np.linalg.norm(axes, axis=1, keepdims=True)
  rotvec = axes * angle
  mats = Rotation.from_rotvec(rotvec).as_matrix()
  with jax.enable_x64(True):
    got64 = np.asarray(jax.vmap(geometry.rot_log)(jnp.asarray(mats, jnp.float64)))
  got32 = np.asarray(jax.vmap(geometry.rot_log)(jnp.asarray(mats, jnp.float32)))
  # Errors relative to the angle; measured max 6.5e-14 (float64), 1.4e-7 (float32, < 3 rad)
  # and 8.1e-6 (float32 at 3.1 rad, where arccos loses digits).
  assert np.abs(got64 - rotvec).max() / angle < 1e-12
  assert np.abs(got32 - rotvec).max() / angle < (1e-6 if angle < 3.0 else 4e-5)


def test_wrap_angle():
  a = np.array([-7.0, -np.pi - 0.1, -np.pi, -1.0, 0.0, 2.0, np.pi - 1e-3, np.pi + 0.2, 10.0, 100.0])
  with jax.enable_x64(True):
    w = np.asarray(geometry.wrap_angle(jnp.asarray(a, jnp.float64)))
  assert np.all(w >= -np.pi) and np.all(w < np.pi)
  # Same direction: compare the unit vectors.
  np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
  np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
  np.testing.assert_allclose(w[[3, 4, 5]], a[[3, 4, 5]], atol=1e-15)  # already in range: unchanged
  assert w[2] == pytest.approx(-np.pi) and w[7] == pytest.approx(-np.pi + 0.2)


def test_skew_is_cross_product():
  rng = np.random.default_rng(4)
  v, x = rng.normal(size=3), rng.normal(size=3)
  np.testing.assert_allclose(np.asarray(geometry.skew(jnp.asarray(v, jnp.float32))) @ x,
                             np.cross(v, x), atol=1e-6)
