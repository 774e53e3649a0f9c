"""The residual's pieces outside the env class: which components a policy acts on (`component_mask`) and the scripted
forward-footstep law it may be trained on top of (`law_params`, `parse_law`, `law_action`; EnvConfig.residual_law).
mjx_draco.env re-exports every name here.
"""

import jax.numpy as jnp
import numpy as np

COMPONENTS = ("x", "y", "yaw")  # the residual's components: forward and lateral footstep [m], heading [rad]


def component_mask(components) -> np.ndarray:
  """(3,) float32 mask of the residual components named in `components` (a subset of COMPONENTS); ValueError
  naming the valid ones on an empty, repeated or unknown name."""
  comps = tuple(components)
  bad = sorted(set(comps) - set(COMPONENTS))
  if bad or not comps or len(set(comps)) != len(comps):
    raise ValueError(f"action components must be distinct names from {','.join(COMPONENTS)}, got "
                     f"'{','.join(map(str, comps))}'")
  return np.array([c in comps for c in COMPONENTS], np.float32)


def law_params(law) -> np.ndarray:
  """(K, B[, A[, V]]) -> float32 [K, B, A, V] (A 0, V -inf when left out; () is the zero law). ValueError on a
  length other than 0, 2, 3, 4 or a non-finite K, B, A or NaN V."""
  law = tuple(float(x) for x in law)
  if len(law) not in (0, 2, 3, 4):
    raise ValueError(f"residual_law takes K,B[,A[,V]] (2 to 4 numbers), got {len(law)}: {law}")
  full = np.array((law + (0.0, 0.0, 0.0, -np.inf)[len(law):]) if law else (0.0, 0.0, 0.0, -np.inf), np.float32)
  if not np.isfinite(full[:3]).all() or np.isnan(full[3]):
    raise ValueError(f"residual_law needs finite K, B, A and a V that is a number, got {law}")
  return full


def parse_law(text: str) -> list[float]:
  """'K,B[,A[,V]]' (a command-line law) -> [K, B(, A(, V))] as given; ValueError naming the expected form."""
  try:
    law = [float(x) for x in text.split(",")]
    law_params(law)
  except ValueError:
    raise ValueError(f"expected K,B[,A[,V]] (finite gains in s, bias in m, gate in m/s), got '{text}'") from None
  return law


def law_action(obs, law, i_ly: int, i_des: int, mzh: float, scale: float):
  """The scripted residual of `law_params` [K, B, A, V] at observation `obs`, in action units (3,) clipped to
  [-1, 1]: dx = B + A v_cmd [v_cmd >= V] + K (v - v_cmd), v = L_y / (m z_H), v_cmd = L_y^des / (m z_H); dy = dyaw
  = 0. The zero law gives exactly 0."""
  k, b, a, v = law[0], law[1], law[2], law[3]
  ff = jnp.where(obs[i_des] / mzh >= v, a * obs[i_des], 0.0)
  dx = b + (ff + k * (obs[i_ly] - obs[i_des])) / mzh
  return jnp.stack([jnp.clip(dx / scale, -1.0, 1.0), 0.0, 0.0])
