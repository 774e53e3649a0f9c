"""eval.steps' rise, settle and overshoot on synthetic footstep series whose answers are known in closed form."""

import numpy as np
import pytest

from eval import steps


def _first_order(c0, c1, t_step, tau, t):
  return np.where(t > t_step, c1 + (c0 - c1) * np.exp(-(t - t_step) / tau), c0)


def test_first_order_step_rises_and_settles_when_theory_says():
  """v = c1 + (c0 - c1) exp(-(t - T) / tau), sampled every 0.28 s: 90 % of the step at T + tau ln 10, inside the
  0.05 band from T + tau ln(|c1 - c0| / 0.05), each at the first footstep after."""
  dt, tau, hold = 0.28, 0.5, 4.0
  t = np.arange(1, 40) * dt
  v = np.where(t <= hold, 0.0, _first_order(0.0, 0.6, hold, tau, t))
  v = np.where(t > 2 * hold, _first_order(0.6, -0.3, 2 * hold, tau, t), v)
  out = steps.step_response(t, v, np.ones_like(t, bool), [0.0, 0.6, -0.3], hold)
  seg1 = t[(t > hold) & (t <= 2 * hold)]
  want_rise = seg1[np.argmax(seg1 - hold >= tau * np.log(10))] - hold
  want_settle = seg1[np.argmax(seg1 - hold >= tau * np.log(0.6 / 0.05))] - hold
  assert out[0]["rise"] == pytest.approx(want_rise) and out[0]["settle"] == pytest.approx(want_settle)
  assert out[0]["overshoot"] == pytest.approx(0.0) and not out[0]["fell"]
  seg2 = t[t > 2 * hold]
  assert out[1]["rise"] == pytest.approx(seg2[np.argmax(seg2 - 2 * hold >= tau * np.log(10))] - 2 * hold)
  assert out[1]["settle"] == pytest.approx(seg2[np.argmax(seg2 - 2 * hold >= tau * np.log(0.9 / 0.05))] - 2 * hold)


def test_overshoot_unsettled_and_fallen_steps():
  t = np.arange(1, 21) * 0.25
  v = np.where(t <= 1.0, 0.0, 0.5)
  v[(t > 1.0) & (t <= 1.5)] = 0.7  # overshoots by 0.2, then sits at the command
  out = steps.step_response(t, v, np.ones_like(t, bool), [0.0, 0.5], 1.0)[0]
  assert out["overshoot"] == pytest.approx(0.2) and out["rise"] == pytest.approx(0.25)
  assert out["settle"] == pytest.approx(0.75)  # the first sample of the run that stays in the band
  off = steps.step_response(t, np.where(t <= 1.0, 0.0, 0.42), np.ones_like(t, bool), [0.0, 0.5], 1.0)[0]
  assert np.isnan(off["rise"]) and np.isnan(off["settle"])  # 84 % of the step, 0.08 off: neither reached
  near = steps.step_response(t, np.where(t <= 1.0, 0.0, 0.46), np.ones_like(t, bool), [0.0, 0.5], 1.0)[0]
  assert near["rise"] == pytest.approx(0.25) and near["settle"] == pytest.approx(0.25)
  alive = t < 3.0
  fell = steps.step_response(t, v, alive, [0.0, 0.5], 1.0)[0]
  assert fell["fell"] and np.isnan(fell["rise"]) and np.isnan(fell["settle"])
  res = steps.summarize({"a": [dict(steps=[out], survived=True, ret=1.0), dict(steps=[fell], survived=False, ret=0.0)]},
                        2)
  row = res["a"]["steps"][0]
  assert row["rise"] == pytest.approx(0.25) and row["rise_reached"] == 0.5 and row["settle_reached"] == 0.5


def test_a_footstep_on_a_step_boundary_belongs_to_the_segment_before():
  """A switch exactly at a command step's time is the previous command's last sample, not the new one's first."""
  t = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
  v = np.array([0.0, 0.5, 0.5, 0.3, 0.0, 0.0])
  seg1, seg2 = steps.step_response(t, v, np.ones(6, bool), [0.0, 0.5, 0.0], 1.0)
  assert seg1["rise"] == pytest.approx(0.5)  # the 0.5 at t = 1.0 is before the step
  assert np.isnan(seg1["settle"])  # its last sample (t = 2.0, 0.3) is out of the band
  assert seg2["rise"] == pytest.approx(0.5) and seg2["settle"] == pytest.approx(0.5)
