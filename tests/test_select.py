"""Checkpoint selection and the statistics the reported numbers rest on: eval.select's choice and its files, the
t interval over seed means, the command-stratified bootstrap, tracking RMS; and the named recipes' records. Pure
NumPy / SciPy, no MJX."""

import json

import numpy as np
import pytest
from scipy import stats

from eval import episode_stats, heldout, select
from train import config as tconfig


def test_t_interval_over_seed_means_matches_scipy_and_reaches_past_the_seeds():
  """seed_t_ci is the 95 % Student-t interval of the seed means (scipy's one-sample t interval), and with three
  seeds it reaches beyond their range, where a bootstrap over three seeds cannot."""
  rng = np.random.default_rng(3)
  d = rng.normal(size=(5, 40)) + np.arange(5)[:, None]  # seeds that differ more than their episodes
  m, lo, hi = episode_stats.seed_t_ci(d)
  ref = stats.ttest_1samp(d.mean(1), 0.0).confidence_interval(0.95)
  np.testing.assert_allclose([m, lo, hi], [d.mean(), ref.low, ref.high], rtol=1e-10)
  three = np.array([[1.0] * 4, [2.0] * 4, [3.0] * 4])
  _, lo, hi = episode_stats.seed_t_ci(three)
  assert lo < 1.0 and hi > 3.0  # t(2) = 4.30: 2 +- 4.30 / sqrt(3) = [-0.48, 4.48], past the seeds 1 .. 3
  np.testing.assert_allclose([lo, hi], [2 - 4.302653 / np.sqrt(3), 2 + 4.302653 / np.sqrt(3)], rtol=1e-6)
  _, b_lo, b_hi = episode_stats.pooled_ci(three, 2000, np.random.default_rng(0))
  assert 1.0 <= b_lo and b_hi <= 3.0
  assert np.isnan(episode_stats.seed_t_ci(three[:1])[1])
  assert episode_stats.bootstrap_ci([3.0], 100, np.random.default_rng(0)) == (3.0, 3.0, 3.0)  # one episode: no spread
  assert all(np.isnan(episode_stats.bootstrap_ci([], 100, np.random.default_rng(0))))


def test_stratified_bootstrap_keeps_every_command():
  """With strata, every resample keeps each command's share of episodes: two commands whose returns differ by 100
  and not within a command give a zero-width interval, where resampling across commands gives a wide one; the
  stratified endpoints match an independent seeded resample done here."""
  d = np.tile(np.r_[np.zeros(8), np.full(8, 100.0)], (3, 1))
  m, lo, hi = episode_stats.pooled_ci(d, 500, np.random.default_rng(1), strata=2)
  assert (m, lo, hi) == pytest.approx((50.0, 50.0, 50.0))
  _, lo_u, hi_u = episode_stats.pooled_ci(d, 500, np.random.default_rng(1))
  assert hi_u - lo_u > 10.0
  rng = np.random.default_rng(7)
  d = rng.normal(size=(4, 12)) + np.repeat([0.0, 5.0, -3.0], 4)
  m, lo, hi = episode_stats.pooled_ci(d, 3000, np.random.default_rng(11), strata=3)
  mine, r = [], np.random.default_rng(123)
  for _ in range(3000):
    seeds = r.integers(0, 4, 4)
    mine.append(np.mean([np.concatenate([d[s, c * 4:(c + 1) * 4][r.integers(0, 4, 4)] for c in range(3)])
                         for s in seeds]))
  np.testing.assert_allclose([lo, hi], np.percentile(mine, [2.5, 97.5]), atol=0.03)  # measured 0.013, 0.018; 90 %: 0.06


def _rec(ly_at_switches, steps=40, every=5, t_on=0.0, fall_at=None, mzh=2.0, lx=None):
  """One episode's records: a switch every `every` steps (dt 0.1 s), L_y (or L_x) there from the given values."""
  t = np.arange(1, steps + 1) * 0.1
  sw = np.zeros(steps, bool)
  sw[every - 1::every] = True
  val = np.zeros(steps)
  val[sw] = np.asarray(ly_at_switches) * mzh
  alive = np.ones(steps, bool) if fall_at is None else np.arange(steps) < fall_at
  rec = dict(alive=alive[None], t=t[None], switch=sw[None], ly=val[None], lx=val[None])
  return rec, dict(t_on=np.array([t_on]))


def test_tracking_rms_sees_oscillation_that_the_bias_does_not():
  """A gait alternating 0.4 / 0.6 m/s at a 0.5 m/s command: bias 0, RMS 0.1. Only switches from 1 s after the onset
  and before a fall count; the lateral command is the mean of each pair of switches; turning has none."""
  cmds = np.array([[0.5, 0.0, 0.0]])
  rec, draws = _rec([0.4, 0.6] * 4, t_on=-0.5)  # switches at 0.5 ... 4.0 s, all in the window
  assert episode_stats.tracking_rms(rec, draws, cmds, 0, 2.0)[0] == pytest.approx(0.1)
  r, _, bias = episode_stats.episode_metrics(dict(rec, r=np.zeros((1, 40)), yaw=np.zeros((1, 40))), draws, cmds, 0, 2.0,
                                       signed=True)
  assert bias[0] == pytest.approx(0.0, abs=1e-12)
  rec, draws = _rec([9.0, 0.5, 0.7, 0.5, 0.7, 0.5, 0.7, 0.5])  # the switch at 0.5 s comes before the window
  assert episode_stats.tracking_rms(rec, draws, cmds, 0, 2.0)[0] == pytest.approx(np.sqrt(0.12 / 7))
  rec, draws = _rec([9.0, 0.5, 0.5, 0.9, 0.5, 0.9, 9.0, 9.0], fall_at=30)  # after the fall: not counted
  assert episode_stats.tracking_rms(rec, draws, cmds, 0, 2.0)[0] == pytest.approx(np.sqrt(0.32 / 5))
  rec, draws = _rec([-0.2, -0.4] * 4, t_on=-0.5)  # lateral: -L_x pairs average to 0.3 m/s, commanded 0.3: RMS 0
  assert episode_stats.tracking_rms(rec, draws, np.array([[0.0, 0.3, 0.0]]), 1, 2.0)[0] == pytest.approx(0.0, abs=1e-12)
  assert np.isnan(episode_stats.tracking_rms(rec, draws, cmds, 2, 2.0)[0])
  rec, draws = _rec([-0.2, -0.4] * 3 + [-9.0, 0.0], t_on=-0.5, fall_at=35)  # 7 switches alive: the odd one is left out
  assert episode_stats.tracking_rms(rec, draws, np.array([[0.0, 0.3, 0.0]]), 1, 2.0)[0] == pytest.approx(0.0, abs=1e-12)
  rec, draws = _rec([0.5] * 8, t_on=3.5)  # no switch left in the window: no value
  assert np.isnan(episode_stats.tracking_rms(rec, draws, cmds, 0, 2.0)[0])


def test_refine_shortlists_by_the_rule_and_scores_per_command():
  """eval.select --refine: shortlist orders by the worst command's survival, then the return (NaN last, ties the
  earlier); score reads per-episode results command-major: the worst command's survival, the return's difference to
  the zero residual on the same episodes."""
  rows = [dict(mean_return=r, worst_survival=w) for r, w in
          [(10.0, 1.0), (12.0, 5 / 6), (np.nan, 1.0), (11.0, 1.0), (11.0, 1.0)]]
  assert select.shortlist(rows, 3, "survival") == [3, 4, 0]
  assert select.shortlist(rows, 2, "return") == [1, 3]
  assert select.shortlist(rows, 9, "survival") == [3, 4, 0, 2, 1]
  # 2 commands x 3 episodes: a falls once at the second command, b never; the zero residual falls twice at the first
  per = {"a": dict(**{"return": np.array([5.0, 6, 7, 8, 9, 10])}, survived=np.array([1, 1, 1, 1, 0, 1], bool)),
         "b": dict(**{"return": np.array([1.0, 1, 1, 1, 1, 1])}, survived=np.ones(6, bool)),
         heldout.ZERO: dict(**{"return": np.array([2.0, 2, 2, 4, 4, 4])}, survived=np.array([0, 0, 1, 1, 1, 1], bool))}
  a, b = select.score(per, ["a", "b"], [0.0, 0.5], 3)
  assert a == dict(mean_return=7.5, diff_vs_zero=pytest.approx(4.5), survival=pytest.approx(5 / 6),
                   worst_survival=pytest.approx(2 / 3))
  assert (b["worst_survival"], b["diff_vs_zero"]) == (1.0, pytest.approx(-2.0))
  assert select.best_index([a["mean_return"], b["mean_return"]], [a["worst_survival"], b["worst_survival"]]) == 1
  assert select.REFINE_SEED not in heldout.SPLITS.values()  # new episodes, and never the report split's


def test_select_keeps_each_seeds_best_snapshot(tmp_path):
  """best_index: the highest score, the earliest of equal ones, NaN never; members sorts seeds numerically; apply
  makes the best snapshot policy.npz (byte for byte) and records the scores beside it."""
  assert select.best_index([1.0, 3.0, 3.0, 2.0]) == 1
  assert select.best_index([np.nan, -5.0, np.nan]) == 1
  # survival first: the return-best snapshot falls at one command more often than two others; of those, the better
  assert select.best_index([5.0, 9.0, 4.0, 3.0], worst_survival=[1.0, 5 / 6, 1.0, 1.0]) == 0
  assert select.best_index([5.0, 9.0, 4.0], worst_survival=[0.5, 0.5, 0.5]) == 1  # all alike: the return decides
  assert select.best_index([5.0, 9.0], worst_survival=[2 / 3, (1 / 3) * 2]) == 1  # equal up to rounding
  run = tmp_path / "run"
  for s in (10, 2):
    snaps = run / f"seed{s}" / "snapshots"
    snaps.mkdir(parents=True)
    for k, steps in enumerate((100, 200, 300)):
      (snaps / f"policy_{steps:09d}.npz").write_bytes(f"seed{s} step{steps}".encode())
    (run / f"seed{s}" / "policy.npz").write_bytes(b"last")
  (run / "seed7").mkdir()  # a folder without snapshots is not a member
  assert [m.name for m in select.members(run)] == ["seed2", "seed10"]
  assert [select.steps_of(p) for p in select.snapshots(run / "seed2")] == [100, 200, 300]
  assert [select.steps_of(p) for p in select.snapshots(run / "seed2", last=2)] == [200, 300]
  res = dict(split="select", seed=heldout.SPLITS["select"], members=[
      dict(folder=str(run / f"seed{s}"), best=b, snapshots=[
          dict(path=str(p), env_steps=select.steps_of(p), mean_return=0.0) for p in select.snapshots(run / f"seed{s}")])
      for s, b in ((2, 1), (10, 2))])
  select.apply(res)
  single = tmp_path / "single"  # one policy: its folder is the run, whose select.json apply leaves alone
  (single / "snapshots").mkdir(parents=True)
  (single / "snapshots" / "policy_000000100.npz").write_bytes(b"only")
  (single / "select.json").write_text("{}")
  assert select.members(single) == [single]
  select.apply(dict(split="select", seed=0, members=[dict(folder=str(single), best=0, snapshots=[
      dict(path=str(single / "snapshots" / "policy_000000100.npz"), env_steps=100, mean_return=0.0)])]))
  assert (single / "policy.npz").read_bytes() == b"only" and (single / "select.json").read_text() == "{}"
  assert (run / "seed2" / "policy.npz").read_bytes() == b"seed2 step200"
  assert (run / "seed10" / "policy.npz").read_bytes() == b"seed10 step300"
  assert json.loads((run / "seed2" / "selected.json").read_text())["best"] == 1
  assert not list(run.glob("seed*/policy.npz.tmp"))
  assert heldout.SPLITS["select"] != heldout.SPLITS["report"]


def test_recipes_are_recorded_in_full_and_refused_where_they_do_not_apply():
  paper = tconfig.get_recipe("paper", "forward").to_dict()
  assert paper["name"] == "paper" and paper["components"] == "x,y,yaw" and paper["residual_law"] is None
  assert json.loads(json.dumps(paper)) == paper  # what config.json stores
  assert tconfig.task_recipe("forward", "tuned")["components"] == "x"
  assert tconfig.get_recipe("paper", "lateral").ctrl == ()  # the authors' controller as it is
  with pytest.raises(ValueError, match="forward-walking"):
    tconfig.get_recipe("tuned", "turning")
  assert "unknown --recipe" in tconfig.recipe_error("fast", "forward")


def test_terms_summary_splits_the_return_by_term_and_by_run():
  """eval.terms' bookkeeping on records whose sums are known: two variants and the MPC alone (last), one command of
  two episodes each; a term's difference is the variant's mean episode sum minus the MPC's, the residual statistics
  cover only the steps before a fall and use the clipped action."""
  from eval import terms

  T = 4
  rec = {"reward/ly": np.zeros((6, T)), "reward/smooth": np.zeros((6, T)), "r": np.zeros((6, T)),
         "alive": np.ones((6, T), bool), "action": np.zeros((6, T, 3))}
  rec["reward/ly"][0:2] = 1.0   # variant a: ly 4 per episode
  rec["reward/ly"][4:6] = 2.0   # MPC alone: 8
  rec["reward/smooth"][2:4] = -0.5  # variant b: -2
  rec["r"] = rec["reward/ly"] + rec["reward/smooth"]
  rec["action"][0:2, :, 2] = 3.0  # clipped to 1
  rec["alive"][1, 2:] = False  # episode 1 of variant a falls after two steps
  rec["action"][1, 2:, 2] = -7.0  # after the fall: not counted
  res = terms.summarize(rec, np.zeros(6), [0.0], ["a", "b"])
  row = res["rows"][0]["runs"]
  assert row["a"]["diff"]["ly"] == pytest.approx(-4.0) and row["b"]["diff"]["smooth"] == pytest.approx(-2.0)
  assert row["a"]["diff_return"] == pytest.approx(-4.0) and row["b"]["diff_return"] == pytest.approx(-10.0)
  assert row["a"]["survival"] == 0.5 and row[heldout.ZERO]["survival"] == 1.0
  assert row["a"]["residual_mean"] == pytest.approx([0.0, 0.0, 1.0])
  assert list(terms.variants(("x", "y", "yaw"))) == ["policy", "x only", "y only", "yaw only"]
  assert list(terms.variants(("x",))) == ["policy"]
  held = terms.variants(("x", "y"), held=True, alpha=0.5)
  assert list(held) == ["policy", "x only", "y only", terms.HELD, "filtered 0.5"]
  assert held[terms.HELD][1] and not held["policy"][1] and held["filtered 0.5"][2] == 0.5 and held["policy"][2] == 1.0
  np.testing.assert_array_equal(held[terms.HELD][0], [1.0, 1.0, 0.0])


def test_held_action_changes_once_per_footstep():
  """eval.heldout.held_action, scanned over a stance trace of two footsteps (right, right, right, left, left) with a
  new action every step: held, the applied action is the first step's of each footstep; not held, every new one."""
  import jax
  import jax.numpy as jnp

  stance = jnp.array([1.0, 1.0, 1.0, -1.0, -1.0])
  new = jnp.arange(5.0)[:, None] * jnp.ones(3)

  def applied(on):
    def body(c, x):
      a = heldout.held_action(x[0], c[0], x[1], c[1], jnp.asarray(on))
      return (a, x[1]), a
    return np.asarray(jax.lax.scan(body, (jnp.zeros(3), jnp.float32(0.0)), (new, stance))[1][:, 0])

  np.testing.assert_array_equal(applied(True), [0.0, 0.0, 0.0, 3.0, 3.0])
  np.testing.assert_array_equal(applied(False), [0.0, 1.0, 2.0, 3.0, 4.0])
  # the env's low-pass filter (eval.terms --filter runs it): from 5 towards a new action of 1, the gap shrinking by
  # 1 - alpha each step; an action past the bound enters as the bound; alpha 1 ignores the memory
  from mjx_draco.env import DracoEnv

  a, prev = [], jnp.full(3, 5.0)
  for x in [1.0, 1.0, 7.0]:
    prev = DracoEnv.filtered(jnp.full(3, x), prev, jnp.float32(0.25))
    a.append(float(prev[0]))
  np.testing.assert_allclose(a, [4.0, 3.25, 2.6875])
  np.testing.assert_array_equal(DracoEnv.filtered(jnp.full(3, 0.5), jnp.full(3, 5.0), jnp.float32(1.0)), 0.5)


def test_efficiency_curve_averages_seeds_at_shared_points_and_finds_the_crossing():
  """eval.efficiency: the seeds' mean at the snapshots every seed reached, its t interval (scipy's), the wall time as
  the sum of epoch times up to that env step, and the first point at or above the MPC alone's return."""
  from eval import efficiency

  select_json = dict(zero_residual=dict(mean_return=10.0), members=[
      dict(snapshots=[dict(env_steps=100, mean_return=8.0), dict(env_steps=200, mean_return=11.0),
                      dict(env_steps=300, mean_return=13.0)]),
      dict(snapshots=[dict(env_steps=100, mean_return=6.0), dict(env_steps=200, mean_return=10.0)])])
  metrics = [dict(env_steps=50, wall_s=30.0), dict(env_steps=100, wall_s=5.0), dict(env_steps=200, wall_s=5.0)]
  c = efficiency.curve(select_json, metrics)
  assert [p["env_steps"] for p in c["points"]] == [100, 200]  # 300: one seed only
  assert c["points"][1]["mean_return"] == pytest.approx(10.5) and c["points"][0]["wall_s"] == pytest.approx(35.0)
  ref = stats.ttest_1samp([11.0, 10.0], 0.0).confidence_interval(0.95)
  np.testing.assert_allclose(c["points"][1]["ci"], [ref.low, ref.high])
  assert (c["reach_env_steps"], c["reach_wall_s"]) == (200, pytest.approx(40.0))
  assert np.isnan(efficiency.wall_at(metrics, 10_000))
  res = dict(curves={"a": c})
  row = efficiency.markdown(res).splitlines()[2]  # last point 10.5 at 200 steps, 0.5 over the MPC alone's 10.0
  assert "| +0.5 | 0.00 M env steps, 40 s |" in row and "10.5 [" in row
  assert efficiency.headline(res) == "a +0.5 at 0.00 M (reaches the MPC alone at 0.00 M)"
  select_json["zero_residual"]["mean_return"] = 50.0
  c2 = efficiency.curve(select_json, metrics)
  assert c2["reach_env_steps"] is None
  assert efficiency.headline(dict(curves={"b": c2})) == "b -39.5 at 0.00 M (does not reach the MPC alone)"
  low = dict(curves={"lf": dict(c, mode="low")})  # a low-frequency run counts footsteps
  assert "0.00 M footsteps, 40 s |" in efficiency.markdown(low).splitlines()[2]
  assert efficiency.headline(low) == "lf +0.5 at 0.00 M footsteps (reaches the MPC alone at 0.00 M footsteps)"


def test_select_commands_lie_in_each_tasks_range_and_reach_its_ends():
  """eval.select's default commands, per task: inside the range the task trains on (a select split outside it would
  rate snapshots on commands never trained), including the range's fast end; the forward-wide task (+-1.2 m/s) is
  rated past the forward task's 0.925 m/s. Without --commands the run's task chooses."""
  from eval import heldout, select
  from mjx_draco import tasks

  assert heldout.COMPONENT["lateral-wide"] == heldout.COMPONENT["lateral"] == 1
  for name, task in tasks.TASKS.items():
    k = heldout.COMPONENT.get(name, 0)
    lo, hi = (task.vx, task.vy, task.yaw_rate)[k]
    vals = select.COMMANDS[name]
    assert min(vals) >= lo - 1e-9 and max(vals) <= hi + 1e-9, name
    assert max(vals) >= hi - 0.03 - 1e-9, name
  assert max(select.COMMANDS["forward-wide"]) == 1.2 > max(select.COMMANDS["forward"])
  assert select.parse_args(["--run", "r"]).values is None
  assert select.parse_args(["--run", "r", "--commands", "-0.3,0.3"]).values == [-0.3, 0.3]
