"""The statistics every reported comparison goes through (eval.compare, eval.recipes), against references written
here: the bootstrap intervals' endpoints against the 2.5 / 97.5 percentiles of a resample drawn in the test (another
generator: the endpoints agree within the resampling noise, far closer than a 90 % interval's would), the episode
metrics of the lateral and turning commands, the per-stance survival and the survival frontier. NumPy only."""

import numpy as np
import pytest

from eval import compare, episode_stats, recipes

N_BOOT = 20_000


def _percentiles(means):
  return np.percentile(means, 2.5), np.percentile(means, 97.5)


def _close(got, want, sd, what):
  """Endpoints within 0.1 sd of the resampled means (about 4 resampling standard errors; a 90 % interval's
  endpoints are 0.32 sd inside a 95 % one's)."""
  assert abs(got - want) < 0.1 * sd, (what, got, want, sd)


def test_bootstrap_ci_is_the_95_percent_percentile_interval():
  x = np.random.default_rng(0).exponential(2.0, 60)  # skewed: the percentile interval is not symmetric
  m, lo, hi = episode_stats.bootstrap_ci(x, N_BOOT, np.random.default_rng(1))
  ref = np.random.default_rng(99)
  means = np.array([ref.choice(x, len(x), replace=True).mean() for _ in range(N_BOOT)])
  sd = means.std()
  assert m == pytest.approx(x.mean(), rel=1e-12)
  _close(lo, _percentiles(means)[0], sd, "lo")
  _close(hi, _percentiles(means)[1], sd, "hi")
  assert hi - m > m - lo  # the right-skewed mean: a longer upper arm
  assert all(np.isnan(episode_stats.bootstrap_ci([], 100, np.random.default_rng(0))))
  m1, lo1, hi1 = episode_stats.bootstrap_ci([4.0], 100, np.random.default_rng(0))
  assert m1 == lo1 == hi1 == 4.0


def test_pooled_ci_resamples_seeds_then_episodes():
  rng = np.random.default_rng(2)
  k, n = 4, 30
  diffs = np.array([-3.0, 0.0, 1.0, 5.0])[:, None] + rng.normal(0.0, 1.0, (k, n))  # seeds far apart
  m, lo, hi = episode_stats.pooled_ci(diffs, N_BOOT, np.random.default_rng(3))
  ref = np.random.default_rng(77)
  means = np.empty(N_BOOT)
  for b in range(N_BOOT):
    seeds = ref.choice(k, k, replace=True)
    means[b] = np.mean([ref.choice(diffs[s], n, replace=True).mean() for s in seeds])
  sd = means.std()
  assert m == pytest.approx(diffs.mean(), rel=1e-12)
  _close(lo, _percentiles(means)[0], sd, "lo")
  _close(hi, _percentiles(means)[1], sd, "hi")
  # the seeds' spread dominates: resampling episodes alone would give an interval several times narrower
  assert hi - lo > 3.0 * 2 * 1.96 / np.sqrt(k * n)


def test_recipe_ci_against_a_resample_of_its_own():
  rng = np.random.default_rng(4)
  n = 40
  shared = rng.normal(0.0, 5.0, n)  # each episode's own difficulty, the same for both recipes
  a = shared + np.array([1.0, 3.0, 2.0])[:, None] + rng.normal(0.0, 0.5, (3, n))
  b = shared + np.array([0.0, -1.0])[:, None] + rng.normal(0.0, 0.5, (2, n))
  m, lo, hi = recipes.recipe_ci(a, b, N_BOOT, np.random.default_rng(5))
  ref = np.random.default_rng(55)
  means = np.empty(N_BOOT)
  for i in range(N_BOOT):
    sa, sb, e = ref.choice(3, 3), ref.choice(2, 2), ref.choice(n, n)
    means[i] = a[sa][:, e].mean() - b[sb][:, e].mean()
  sd = means.std()
  assert m == pytest.approx(a.mean() - b.mean(), rel=1e-12)
  _close(lo, _percentiles(means)[0], sd, "lo")
  _close(hi, _percentiles(means)[1], sd, "hi")


def _records(n_ep, n_t):
  return dict(r=np.zeros((n_ep, n_t)), alive=np.ones((n_ep, n_t), bool), switch=np.zeros((n_ep, n_t), bool),
              lx=np.zeros((n_ep, n_t)), ly=np.zeros((n_ep, n_t)), yaw=np.zeros((n_ep, n_t)),
              t=np.tile(np.arange(n_t, dtype=float), (n_ep, 1)))


def test_lateral_and_turning_tracking():
  """Lateral: -mean(L_x) / (m z_H) over an even number of switches (L_x alternates +-main about the offset);
  turning: the heading's mean rate over the time after onset + settle; the return sums the live steps' rewards."""
  rec = _records(2, 8)
  rec["r"][:] = np.arange(8)  # the per-step records of a runner are 0 after a fall already
  rec["switch"][:, [1, 2, 3, 4, 5]] = True
  main, off, mzh = 6.0, -4.0, 20.0  # -off / mzh = 0.2 m/s
  rec["lx"][:, 1:6] = off + main * np.array([1, -1, 1, -1, 1])
  rec["lx"][1, 1] = 99.0  # episode 1: before its onset + settle, not counted
  draws = dict(t_on=np.array([0.0, 1.0]))
  cmds = np.array([[0, 0.3, 0], [0, 0.1, 0]], np.float32)
  r, surv, err = episode_stats.episode_metrics(rec, draws, cmds, 1, mzh=mzh, signed=True)
  np.testing.assert_allclose(r, [28.0, 28.0])
  # episode 0: switches at t = 1..5 after t >= 1, the first 4 (even): mean L_x = off; episode 1: t >= 2, 4 of them
  np.testing.assert_allclose(err, [0.2 - 0.3, 0.2 - 0.1], atol=1e-6)  # float32 commands
  assert surv.all()
  rec["yaw"][:] = 0.5 * rec["t"]  # 0.5 rad/s
  rec["yaw"][0, 0] = 7.0  # before onset + settle: not counted
  rec["alive"][1, 6:] = False  # episode 1 falls: the rate over its live steps only
  rec["yaw"][1, 6:] = 50.0
  cmds = np.array([[0, 0, 0.6], [0, 0, 0.4]], np.float32)
  _, surv, err = episode_stats.episode_metrics(rec, draws, cmds, 2, mzh=mzh)
  np.testing.assert_allclose(err, [0.1, 0.1], atol=1e-6)
  np.testing.assert_array_equal(surv, [True, False])
  rec["alive"][1, 3:] = False  # one live step after onset + settle: no rate
  assert np.isnan(episode_stats.episode_metrics(rec, draws, cmds, 2, mzh=mzh)[2][1])


def test_summary_splits_survival_by_stance():
  r = np.array([1.0, 2.0, 3.0, 6.0])
  surv = np.array([True, False, True, True])
  err = np.array([0.1, np.nan, 0.3, 0.2])
  stance = np.array([1.0, 1.0, -1.0, -1.0])
  s = episode_stats.summary(r, surv, err, stance, 200, np.random.default_rng(0),
                            bias=np.array([0.1, np.nan, -0.3, 0.2]))
  assert s["mean_return"] == 3.0 and s["episodes"] == 4 and s["survival"] == 0.75
  assert s["tracking_error"] == pytest.approx(0.2) and s["tracking_bias"] == pytest.approx(0.0, abs=1e-12)
  assert s["survival_right_stance"] == 0.5 and s["survival_left_stance"] == 1.0
  assert s["return_ci"][0] >= 1.0 and s["return_ci"][1] <= 6.0 and s["return_ci"][0] < 3.0 < s["return_ci"][1]
  none = episode_stats.summary(r, surv, np.full(4, np.nan), np.ones(4), 200, np.random.default_rng(0))
  assert none["tracking_error"] is None and "survival_left_stance" not in none


def test_frontier_edges():
  ok, bad = episode_stats.SURVIVAL_OK, episode_stats.SURVIVAL_OK - 1e-9
  f = episode_stats.frontier
  assert f([-0.3, -0.2, -0.1, 0.0, 0.1, 0.2], [bad, ok, 1.0, 1.0, ok, 1.0]) == dict(forward=0.2, backward=0.2)
  assert f([-0.1, 0.0, 0.1, 0.2], [1.0, 1.0, bad, 1.0]) == dict(forward=None, backward=0.1)
  assert f([0.3, 0.6], [1.0, 1.0]) == dict(forward=0.6, backward=None)  # no 0 in the grid: not required
  assert f([0.6, 0.3, 0.0], [1.0, 1.0, 1.0]) == dict(forward=0.6, backward=None)  # any order


def _evaluation(names, returns, survived, seed=10_000, values=(0.0, 0.3)):
  """An eval.compare result (compare.json, episodes.npz's arrays) of the given per-episode returns per run."""
  n = len(next(iter(returns.values()))) // len(values)
  res = dict(names=list(names), task="forward", mode="high", seed=seed, episodes_per_command=n, episode_length=10,
             pushes=False, component="vx", unit="m/s", rows=[dict(command=v) for v in values], overall={})
  per = {k: dict(**{"return": np.asarray(v, float)}, survived=np.asarray(survived[k])) for k, v in returns.items()}
  per["command"] = np.repeat(values, n)
  return res, per


def test_recipes_combine_pairs_the_recipes():
  zero = [0.0, 0.0, 1.0, 1.0]
  res_a, per_a = _evaluation(["s0", "s1"], {"zero_residual": zero, "s0": [2.0, 4.0, 3.0, 5.0],
                                            "s1": [4.0, 6.0, 5.0, 7.0]},
                             {"zero_residual": [1, 1, 1, 1], "s0": [1, 1, 1, 0], "s1": [1, 0, 1, 1]})
  res_b, per_b = _evaluation(["p"], {"zero_residual": zero, "p": [1.0, 1.0, 1.0, 1.0]},
                             {"zero_residual": [1, 1, 1, 1], "p": [1, 1, 0, 0]})
  out = recipes.combine(res_a, per_a, res_b, per_b, n_boot=500, names=("a", "b"))
  r0, r1 = out["rows"]
  assert r0["diff"]["mean"] == pytest.approx(4.0 - 1.0) and r1["diff"]["mean"] == pytest.approx(5.0 - 1.0)
  assert r0["a"]["survival"] == 0.75 and r0["a"]["survival_min_seed"] == 0.5 and r0["b"]["survival"] == 1.0
  assert r1["b"]["survival"] == 0.0 and r1["mpc_return"] == 1.0
  assert out["overall"]["diff"]["mean"] == pytest.approx(3.5) and out["overall"]["mpc"]["max_return_gap"] == 0.0
  assert out["overall"]["b"]["frontier"] == dict(forward=None, backward=None)
  assert out["overall"]["a"]["frontier"] == dict(forward=None, backward=None)  # 0.75 at 0: below 95 %
  lo, hi = out["overall"]["diff"]["ci"]
  assert lo < 3.5 < hi
  assert out["seeds"] == dict(a=["s0", "s1"], b=["p"]) and out["law_alone"] == dict(a=False, b=False)
  assert out["overall"]["mpc"]["episodes_apart"] == 0 and out["bootstrap"] == 500
  # the MPC's returns differ between the two evaluations in one episode (a diagnostic); b survives everywhere
  res_c, per_c = _evaluation(["p"], {"zero_residual": [0.0, 0.5, 1.0, 1.0], "p": [1.0] * 4},
                             {"zero_residual": [1] * 4, "p": [1] * 4})
  res_c["residual_law"] = [0.0, 0.05]
  out = recipes.combine(res_a, per_a, res_c, per_c, n_boot=500, names=("a", "c"))
  assert out["overall"]["mpc"] == dict(mean_return=0.5, max_return_gap=0.5, episodes_apart=1)
  assert out["overall"]["c"]["frontier"] == dict(forward=0.3, backward=None)
  assert out["overall"]["a"]["frontier_min_seed"] == dict(forward=None, backward=None)
  assert out["residual_law"] == dict(a=None, c=[0.0, 0.05])
  other, per_o = _evaluation(["p"], {"zero_residual": zero, "p": zero}, {"zero_residual": [1] * 4, "p": [1] * 4},
                             seed=1)
  with pytest.raises(SystemExit, match="differ in seed"):
    recipes.combine(res_a, per_a, other, per_o)
  moved, per_m = _evaluation(["p"], {"zero_residual": zero, "p": zero}, {"zero_residual": [1] * 4, "p": [1] * 4},
                             values=(0.0, 0.6))
  with pytest.raises(SystemExit, match="ran other commands"):
    recipes.combine(res_a, per_a, moved, per_m)


def test_cross_task_error_allows_only_the_same_command():
  ok = compare.cross_task_error
  assert ok("forward-changing", "forward") is None and ok("forward", "forward-changing") is None
  assert ok("forward", "forward") is None and ok("push", "slope") is None  # vx, with the MPC prior
  for trained, task in (("forward", "lateral"), ("lateral", "turning"), ("turning", "forward"), ("forward", "no-mpc"),
                        ("no-mpc", "forward")):
    assert "task mismatch" in ok(trained, task), (trained, task)
  assert "unknown task" in ok("forward", "flying")


def test_policy_paths_expand_folders_and_lists(tmp_path):
  for seed in (10, 2, 3):
    (tmp_path / "pop" / f"seed{seed}").mkdir(parents=True)
    (tmp_path / "pop" / f"seed{seed}" / "policy.npz").write_bytes(b"")
  (tmp_path / "one").mkdir()
  (tmp_path / "one" / "policy.npz").write_bytes(b"")
  (tmp_path / "empty").mkdir()
  got = compare.policy_paths([str(tmp_path / "pop"), f"{tmp_path / 'one'},{tmp_path / 'x.npz'},"])
  assert [str(p.relative_to(tmp_path)) for p in got] == ["pop/seed10/policy.npz", "pop/seed2/policy.npz",
                                                          "pop/seed3/policy.npz", "one/policy.npz", "x.npz"]
  with pytest.raises(SystemExit, match="holds no policy.npz"):
    compare.policy_paths([str(tmp_path / "empty")])
  assert compare.parse_commands("-0.3,0,0.6") == [-0.3, 0.0, 0.6]
  with pytest.raises(ValueError, match="--commands expects"):
    compare.parse_commands("0.3;0.6")
