"""Closed-loop integration on CPU: the MPC+WBC baseline steps in place and walks forward in MJX."""

import numpy as np
import pytest

from eval import rollout

SECONDS = 5.5
T_S, DS, T_LATE, DT = 0.275, 3 * 0.00175, 0.05, 0.00175


@pytest.fixture(scope="module")
def walk():
  """One compiled rollout, two envs: in place (0 m/s) and forward (0.3 m/s)."""
  args = rollout.parse_args(["--envs", "2", "--seconds", str(SECONDS), "--stance", "right", "--trace-envs", "2"])
  n = int(np.ceil(SECONDS / (5 * DT)))
  cmds = np.zeros((2, n, 3), np.float32)
  cmds[1, :, 0] = 0.3
  res, _, _ = rollout.rollout(args, cmds)
  return res


@pytest.mark.slow
def test_walks_without_falling(walk):
  assert walk["fell"] == [False, False]
  assert min(walk["time_alive_s"]) >= 5.0
  in_place, forward = walk["mean_vx"]
  print(f"\nmean vx: in place {in_place:.3f} m/s, forward {forward:.3f} m/s (cmd 0.3)")
  assert abs(in_place) < 0.06
  assert 0.225 <= forward <= 0.375  # within 25 % of the command
  assert abs(walk["mean_vy"][1]) < 0.05
  assert max(walk["qp_fallbacks"]) <= 5
  assert max(walk["max_abs_tau"]) <= 163.4 + 1e-3  # never above the largest motor limit


@pytest.mark.slow
def test_fsm_alternates_and_times_steps(walk):
  for e, steps in enumerate(walk["footsteps"]):
    assert len(steps) >= int(SECONDS / (T_S + T_LATE + DS)) - 1, f"env {e}: only {len(steps)} steps"
    sides = [s[4] for s in steps]
    assert all(a != b for a, b in zip(sides, sides[1:])), f"env {e}: stance did not alternate: {sides}"
    t = np.array([s[0] for s in steps])
    dt = np.diff(t)
    # Touchdown is accepted after half the swing and forced at T_s + t_late; DS adds its ticks.
    assert dt.min() >= 0.5 * T_S + DS - 2 * DT, dt.min()
    assert dt.max() <= T_S + T_LATE + DS + 2 * DT, dt.max()
    # Lateral placement: a left foot lands left of the previous right foot and vice versa.
    y = np.array([s[2] for s in steps])
    for k in range(1, len(steps)):
      gap = y[k] - y[k - 1]
      assert (gap > 0.05) if sides[k] == "left" else (gap < -0.05), (k, sides[k], gap)
  x = np.array([s[1] for s in walk["footsteps"][1]])
  assert x[-1] - x[0] > 1.0, "forward walking should cover more than a metre"


@pytest.mark.slow
def test_balance_survives_push():
  """Stage 1: double-support balance for 3 s with a 20 N x 0.2 s forward push on the torso."""
  args = rollout.parse_args(["--stand", "--envs", "1", "--seconds", "3", "--push", "20,0.2,0,1.0"])
  res, _, _ = rollout.rollout(args)
  assert res["fell"] == [False] and res["steps"] == [0] and res["qp_fallbacks"] == [0]
  com = np.array(res["traces"]["com"][0])
  assert com[:, 2].min() > 0.66
  assert np.abs(com[-1, :2] - com[0, :2]).max() < 0.03, "the CoM should return over the feet"
  vel = np.array(res["traces"]["com_vel"][0])
  t = np.array(res["traces"]["t"])
  assert vel[(t > 1.0) & (t < 1.3), 0].max() > 0.01, "the push should be felt"
