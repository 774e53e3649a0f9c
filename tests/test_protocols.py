"""The Section V experiments' metrics (eval.lateral, eval.turning, eval.pushes, eval.slopes) on small synthetic rollouts
whose answers are known by construction, and their command lines' one-line errors. No MJX program is compiled."""

import pathlib
import sys
import types

import numpy as np
import pytest

from eval import lateral, pushes, slopes, turning


def _wrap(a):
  return (a + np.pi) % (2 * np.pi) - np.pi


def test_two_and_a_half_turns_are_two_full_turns():
  """A heading turning at 1.27 rad/s for 2.5 turns' time, sampled every 8.75 ms and wrapped to [-pi, pi) as the
  torso heading is: 2.5 turns, 2 full ones; clockwise likewise; a fall at 1.2 turns' time: 1 full turn."""
  rate, dt = 1.27, 0.00875
  t_end = 2.5 * 2 * np.pi / rate
  t = np.arange(0.0, t_end + dt / 2, dt)
  t = t[t <= t_end]
  n, full = turning.turns(t, _wrap(0.3 + rate * t), np.ones_like(t, bool), 1.0)
  assert full == 2 and n == pytest.approx(2.5, abs=rate * dt / (2 * np.pi))
  n, full = turning.turns(t, _wrap(-rate * t), np.ones_like(t, bool), -1.0)
  assert full == 2 and n == pytest.approx(2.5, abs=0.01)
  alive = t < 1.2 * 2 * np.pi / rate  # fell 1.2 turns in
  n, full = turning.turns(t, _wrap(rate * t), alive, 1.0)
  assert full == 1 and n == pytest.approx(1.2, abs=0.01)
  n, full = turning.turns(t, _wrap(-rate * t), np.ones_like(t, bool), 1.0)  # turned the wrong way
  assert full == 0 and n == pytest.approx(-2.5, abs=0.01)
  n, full = turning.turns(t, _wrap(rate * t), np.ones_like(t, bool), 1.0, t_end=t_end / 2.5 * 0.5)  # cut at 0.5
  assert full == 0 and n == pytest.approx(0.5, abs=0.01)


def test_highest_yaw_rate_tracked_stops_at_the_first_failure_each_way():
  rates = [0.6, 1.27, 1.9, 2.5, -0.6, -1.27, -1.9]
  surv = [1.0, 1.0, 1.0, 0.5, 1.0, 1.0, 1.0]
  bias = [0.02, -0.1, 0.15, 0.0, 0.0, 0.2, 0.0]  # -1.27: 0.2 > 0.127 breaks cw at 0.6; ccw 1.9 within 0.19
  assert turning.rate_frontier(rates, surv, bias, tol=0.1) == dict(ccw=1.9, cw=0.6)
  assert turning.rate_frontier(rates, surv, [None] + bias[1:], tol=0.1)["ccw"] is None


def test_lateral_frontier_of_a_saturating_speed():
  """The measured speed saturates at 0.45 m/s to the left (bias = 0.45 - v beyond it) and survival drops at -0.3
  to the right: tracked (|bias|, RMS <= 0.1) to 0.5 left, to 0.2 right."""
  grid = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, -0.1, -0.2, -0.3, -0.4]
  bias = [min(v, 0.45) - v if v > 0 else 0.0 for v in grid]
  surv = [1.0] * 7 + [1.0, 1.0, 0.9, 1.0]
  rms = [abs(b) + 0.02 for b in bias]
  assert lateral.lateral_frontier(grid, surv, bias, rms) == dict(left=0.5, right=0.2)
  rms[1] = 0.12  # a noisy 0.2 m/s breaks the left frontier there
  assert lateral.lateral_frontier(grid, surv, bias, rms)["left"] == 0.1
  assert lateral.lateral_frontier(grid, [0.5] + surv[1:], bias, rms)["left"] is None


def test_lateral_summary_pools_episodes_and_bootstraps_the_frontier():
  """Two commands each way; every episode of a command alike, so the frontier's bootstrap interval is the point."""
  vals = [0.3, 0.6, -0.3, -0.6]
  ep = np.zeros((4, 5, 3))
  ep[:, :, 0] = 1.0
  ep[1, :, 1] = -0.2  # +0.6 runs 0.2 slow
  ep[:, :, 2] = np.array([0.05, 0.25, 0.05, 0.08])[:, None]
  ep[3, 0, 0] = 0.0  # one of five falls at -0.6: survival 0.8
  out = lateral.summarize(vals, {"zero_residual": ep}, 0.1, 200, np.random.default_rng(0))["zero_residual"]
  assert out["frontier"] == dict(left=0.3, right=0.3)
  assert out["rows"][3]["survival"] == pytest.approx(0.8) and out["rows"][1]["bias"] == pytest.approx(-0.2)
  assert out["rows"][1]["rms"] == pytest.approx(0.25) and out["frontier_ci"]["left"] == [0.3, 0.3]
  rms = ep[:, :, 2].copy()
  rms[0, :2] = 0.2  # per-episode RMS 0.2, 0.2, 0.05 x 3: pooled sqrt(mean of squares)
  ep[:, :, 2] = rms
  row = lateral.summarize(vals, {"z": ep}, 0.1, 200, np.random.default_rng(0))["z"]["rows"][0]
  assert row["rms"] == pytest.approx(np.sqrt((2 * 0.04 + 3 * 0.0025) / 5)) and not row["tracked"]


def test_topple_force_of_an_incremental_push_series():
  """Pushes of 100, 150, 200, 250 N start at steps 100, 300, 500, 700; the fall at step 560 follows the 200 N push."""
  levels = [100.0, 150.0, 200.0, 250.0]
  steps = np.arange(900)
  started = np.searchsorted([100, 300, 500, 700], steps, side="right")
  alive = steps < 560
  assert pushes.topple_force(started, alive, levels) == (200.0, False)
  assert pushes.topple_force(started, np.ones(900, bool), levels) == (250.0, True)  # outlasted: censored
  early = pushes.topple_force(started, steps < 50, levels)  # fell before the first push
  assert np.isnan(early[0]) and not early[1]
  assert pushes.topple_force(np.zeros(900, int), np.ones(900, bool), levels) == (None, True)
  assert pushes.topple_force(started, steps < 300, levels) == (150.0, False)  # the step a push starts in counts


def test_fresh_start_force_survived_and_the_grid():
  assert list(pushes.forces(150.0, 100.0, 4)) == [150.0, 250.0, 350.0, 450.0]
  assert pushes.survived_force([150, 250, 350, 450], [1.0, 1.0, 0.75, 1.0]) == 250
  assert pushes.survived_force([150, 250], [0.5, 1.0]) is None


def test_ratios_against_the_mpc_alone():
  cell = lambda f: {"topple": {"mean": f}, "censored": 0.0}  # noqa: E731
  res = dict(names=["seed0"], results=dict(
      incremental=dict(runs=dict(zero_residual={"long": {"0": cell(20.0)}}, seed0={"long": {"0": cell(50.0)}})),
      fresh=dict(runs=dict(zero_residual={"long": {"0": {"survived": None}}},
                           seed0={"long": {"0": {"survived": 40}}}))))
  r = pushes.ratios(res)
  assert r["incremental"]["seed0"]["long"]["0"] == pytest.approx(2.5) and r["fresh"]["seed0"]["long"]["0"] is None
  # the MPC alone beyond the grid (every incremental episode censored; every fresh level survived): not resolved
  res["grid"] = {"long": [10.0, 20.0, 30.0]}
  res["results"]["incremental"]["runs"]["zero_residual"]["long"]["0"]["censored"] = 1.0
  res["results"]["fresh"]["runs"]["zero_residual"]["long"]["0"]["survived"] = 30.0
  r = pushes.ratios(res)
  assert r["incremental"]["seed0"]["long"]["0"] is None and r["fresh"]["seed0"]["long"]["0"] is None
  res["results"]["fresh"]["runs"]["zero_residual"]["long"]["0"]["survived"] = 20.0
  assert pushes.ratios(res)["fresh"]["seed0"]["long"]["0"] == pytest.approx(2.0)


def test_steepest_slope_of_a_known_sweep():
  """Survived to 20 deg but not at 15: the steepest survived is 10; a 0.15 m/s bias at 10 deg: tracked to 5."""
  angles = [0, 5, 10, 15, 20, 25]
  surv = [1.0, 1.0, 1.0, 0.9, 1.0, 0.0]
  assert slopes.steepest(angles, surv) == 10
  assert slopes.steepest(angles, surv, [0.0, -0.05, -0.15, 0.0, 0.0, None]) == 5
  assert slopes.steepest(angles, [1.0] * 5 + [0.96]) == 25
  assert slopes.steepest(angles, [0.0] + [1.0] * 5) is None
  assert slopes.steepest(angles, [1.0, 0.5] + [1.0] * 4) == 0  # the flat floor only


@pytest.mark.parametrize("mod, argv, msg", [
    (lateral, ["--commands", "0.3,x"], "--commands expects comma-separated numbers"),
    (lateral, ["--tol", "0"], "--tol must be > 0"),
    (lateral, ["--episodes", "0"], "--episodes must be >= 1"),
    (turning, ["--sweep", "1.0,-2"], "--sweep expects positive"),
    (turning, ["--seconds", "nan"], "--seconds must be a number > 0"),
    (pushes, ["--types", "short,huge"], "--types takes names"),
    (pushes, ["--grid", "long=10"], "--grid expects TYPE=F0:DF"),
    (pushes, ["--directions", "0,a"], "--directions expects"),
    (slopes, ["--angles", "0,40"], "--angles must lie in [0, 30]"),
    (slopes, ["--ways", "sideways"], "--ways takes names"),
])
def test_bad_input_is_a_one_line_error(tmp_path, mod, argv, msg):
  with pytest.raises(SystemExit) as e:
    mod.parse_args(["--mpc-only", "--out", str(tmp_path / "o")] + argv)
  assert msg in str(e.value) and "\n" not in str(e.value)


def test_out_is_checked_first_and_one_source_is_needed(tmp_path):
  blocker = tmp_path / "file"
  blocker.write_text("")
  with pytest.raises(SystemExit, match="cannot write --out"):
    slopes.parse_args(["--mpc-only", "--angles", "0,40", "--out", str(blocker / "sub")])  # --out before --angles
  with pytest.raises(SystemExit, match="either --policy"):
    turning.parse_args(["--out", str(tmp_path / "o")])
  with pytest.raises(SystemExit, match="either --policy"):
    turning.parse_args(["--mpc-only", "--policy", "p.npz", "--out", str(tmp_path / "o")])


def _lateral_res(names, fronts):
  runs = {n: dict(frontier=dict(left=f, right=f), frontier_ci=dict(left=[f - 0.1, f], right=[f - 0.1, f]))
          for n, f in zip(["zero_residual"] + names, fronts)}
  return dict(names=names, policies=[f"p{i}.npz" for i in range(len(names))], runs=runs)


def test_paper_rows_put_the_mpc_alone_beside_the_seeds():
  """Three seeds' frontiers 0.8, 0.9, 1.0: mean 0.9, t interval 0.9 +- 4.303 x 0.1 / sqrt(3) (t(0.975, 2) = 4.303)."""
  from eval import paper

  rows = paper.rows_of("lateral", "high", _lateral_res(["seed0", "seed1", "seed2"], [0.4, 0.8, 0.9, 1.0]), "f.json")
  left = rows[0]
  assert left["paper_rl"] == "0.83" and left["mpc"] == dict(value=0.4, ci=[pytest.approx(0.3), 0.4], seeds=None)
  half = 4.302653 * 0.1 / np.sqrt(3)
  assert left["rl"]["value"] == pytest.approx(0.9) and left["rl"]["seeds"] == 3
  assert left["rl"]["ci"] == pytest.approx([0.9 - half, 0.9 + half], abs=1e-5)
  alone = paper.rows_of("lateral", "high", _lateral_res([], [0.4]), "f.json")[0]
  assert alone["rl"] is None and "not measured" in paper.markdown(dict(reduced=True, split="report", rows=[alone]))


def test_paper_gather_writes_paper_json_from_the_results_already_there(tmp_path):
  """eval.paper --gather runs nothing: paper.json gets the rows and commands of each experiment JSON under --out
  (here a lateral result on the CPU and one on a GPU), and refuses a result of another split or an empty folder."""
  import json

  from eval import paper

  def put(exp, mode, res):
    (tmp_path / f"{exp}_{mode}").mkdir(exist_ok=True)
    (tmp_path / f"{exp}_{mode}" / f"{exp}.json").write_text(json.dumps(res))

  put("lateral", "high", dict(_lateral_res(["seed0"], [0.4, 0.7]), split="report", card="cpu", date="2026-12-23",
                              command="python -m eval.lateral --policy a"))
  put("lateral", "low", dict(_lateral_res([], [0.3]), split="report", card="NVIDIA H100", date="2026-12-24",
                             command="python -m eval.lateral --mpc-only --mode low"))
  assert paper.main(["--gather", "--reduced", "--out", str(tmp_path)]) == 0
  out = json.loads((tmp_path / "paper.json").read_text())
  assert [(r["experiment"], r["mode"], r["file"]) for r in out["rows"]] == [
      ("lateral", "high", "lateral_high/lateral.json")] * 2 + [("lateral", "low", "lateral_low/lateral.json")] * 2
  assert out["rows"][0]["rl"]["value"] == pytest.approx(0.7) and out["rows"][2]["rl"] is None
  assert out["commands"][1:] == ["python -m eval.lateral --policy a", "python -m eval.lateral --mpc-only --mode low"]
  assert (out["card"], out["date"], out["reduced"]) == ("NVIDIA H100, cpu", "2026-12-24", True)
  put("slopes", "high", dict(split="select", card="cpu", date="d", command="c"))
  with pytest.raises(SystemExit, match="evaluated on the select split"):
    paper.main(["--gather", "--out", str(tmp_path)])
  (tmp_path / "empty").mkdir()
  with pytest.raises(SystemExit, match="no <experiment>_<mode>/<experiment>.json"):
    paper.main(["--gather", "--out", str(tmp_path / "empty")])


def test_results_renders_a_paper_entry(tmp_path):
  """A manifest entry of kind "paper" becomes a section with the paper table, and its README cell a headline."""
  import json

  from eval import paper, results

  rows = paper.rows_of("lateral", "high", _lateral_res([], [0.4]), "lateral_high/lateral.json")
  (tmp_path / "paper").mkdir()
  (tmp_path / "paper" / "paper.json").write_text(json.dumps(dict(date="d", card="CPU", reduced=True, split="report",
                                                                 commands=[], rows=rows)))
  man = dict(summary=[dict(label="Section V", entry="paper_v")],
             entries=[dict(name="paper_v", kind="paper", file="paper/paper.json", title="Section V", card="CPU",
                           date="2026-12-24", commands=["python -m eval.paper --reduced"])])
  (tmp_path / "manifest.json").write_text(json.dumps(man))
  doc, table = results.render(results.load_manifest(tmp_path / "manifest.json"), tmp_path)
  assert "| lateral | lateral frontier, left [m/s] | high | 0.6 | 0.83 | 0.4 [0.3, 0.4] | not measured | – |" in doc
  assert "MPC+RL measured on 0 of 2 rows (reduced set)" in table


def test_incremental_push_schedule_ramps_the_force_and_stops_after_the_last():
  """eval.pushes' hooks on stand-in states (no MJX): the first push is scheduled at --first, each later one --gap s
  after the env clears the previous one (push_t0 back to inf), one step stronger, along the torso heading at that
  time plus the direction; after the last one, none."""
  import types

  import jax
  import jax.numpy as jnp
  from brax.envs import base

  def state(t, yaw, **info):
    c, s = np.cos(yaw), np.sin(yaw)
    xmat = jnp.asarray([[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]], jnp.float32)
    return base.State(pipeline_state=types.SimpleNamespace(site_xmat=xmat, time=jnp.float32(t)), obs=jnp.zeros(1),
                      reward=jnp.float32(0), done=jnp.float32(0), metrics={}, info=info)

  prepare, after = pushes._hooks(types.SimpleNamespace(idx=types.SimpleNamespace(torso_site=0)))
  knob = jnp.asarray([100.0, 50.0, 0.1, np.pi / 2, 2.0, 3, 3.0], jnp.float32)  # f0, df, dur, 90 deg, gap, 3, first
  s = prepare(state(0.0, 0.0, spec=dict(push=jnp.float32(1.0)), push_t0=jnp.float32(np.inf)), jax.random.PRNGKey(0),
              knob)
  assert float(s.info["spec"]["push"]) == 0.0 and float(s.info["push_t0"]) == 3.0
  assert np.allclose(s.info["push_f"], [0.0, 100.0, 0.0], atol=1e-4) and float(s.info["push_dur"]) == pytest.approx(0.1)
  going = s.replace(info=dict(s.info, push_go=jnp.float32(3.1)))  # the env armed it
  s2, rec = after(s, going, knob)
  assert int(rec["pushes"]) == 1 and float(s2.info["push_t0"]) == 3.0  # in progress: nothing rescheduled
  cleared = dict(push_t0=jnp.float32(np.inf), push_go=jnp.float32(np.inf), push_f=jnp.zeros(3), push_dur=0.0)
  s3, rec = after(s2, state(3.2, np.radians(30.0), **dict(s2.info, **cleared)), knob)  # over; heading now 30 deg
  assert int(rec["pushes"]) == 1 and int(s3.info["n_push"]) == 1 and float(s3.info["push_t0"]) == pytest.approx(5.2)
  want = 150.0 * np.array([np.cos(np.radians(120.0)), np.sin(np.radians(120.0)), 0.0])
  assert np.allclose(s3.info["push_f"], want, atol=1e-3)
  s4, _ = after(s3, state(5.5, 0.0, **dict(s3.info, **cleared)), knob)  # the second is over: the third, 200 N
  assert np.linalg.norm(s4.info["push_f"]) == pytest.approx(200.0, rel=1e-5)
  s5, rec = after(s4, state(7.9, 0.0, **dict(s4.info, **cleared)), knob)  # the third is over: the last
  assert int(s5.info["n_push"]) == 3 and np.isinf(float(s5.info["push_t0"])) and int(rec["pushes"]) == 3


@pytest.mark.parametrize("argv, msg", [(["--only", "lateral,dance"], "--only takes names"),
                                       (["--modes", "medium"], "--modes takes high and/or low"),
                                       (["--policies", "/nonexistent"], "is not a folder"),
                                       (["--policy", "dance=policies"], "--policy takes EXPERIMENT=PATH"),
                                       (["--policy", "lateral"], "--policy takes EXPERIMENT=PATH"),
                                       (["--policy", "lateral=/nonexistent"], "does not exist"),
                                       (["--jobs", "0"], "--jobs must be >= 1")])
def test_paper_bad_input_is_a_one_line_error(tmp_path, argv, msg):
  from eval import paper

  with pytest.raises(SystemExit) as e:
    paper.parse_args(["--out", str(tmp_path / "o")] + argv)
  assert msg in str(e.value) and "\n" not in str(e.value)


def test_paper_finds_a_file_a_folder_of_seeds_or_the_given_run(tmp_path):
  """Per experiment and frequency: --policy's run first, then <task>_<hf|lf>.npz, then the folder <task>_<hf|lf>/."""
  import shutil

  from eval import paper

  pols = tmp_path / "policies"
  (pols / "turning_hf" / "seed0").mkdir(parents=True)
  src = pathlib.Path(__file__).parent / "data" / "forward_hf_h100_e1024.npz"
  (pols / "lateral_hf" / "seed0").mkdir(parents=True)
  shutil.copy(src, pols / "lateral_hf.npz")
  shutil.copy(src, pols / "lateral_hf" / "seed0" / "policy.npz")  # beside the file: the file wins
  shutil.copy(src, pols / "turning_hf" / "seed0" / "policy.npz")
  args = paper.parse_args(["--out", str(tmp_path / "o"), "--policies", str(pols)])
  assert paper.policy_for(args, "lateral", "high") == pols / "lateral_hf.npz"
  assert paper.policy_for(args, "turning", "high") == pols / "turning_hf"
  assert paper.policy_for(args, "pushes", "high") is None and paper.policy_for(args, "lateral", "low") is None
  args = paper.parse_args(["--out", str(tmp_path / "o"), "--policies", str(pols),
                           "--policy", f"pushes={pols / 'turning_hf'}"])
  assert paper.policy_for(args, "pushes", "high") == pols / "turning_hf"  # a high-frequency run: its mode
  assert paper.policy_for(args, "pushes", "low") is None


def test_paper_jobs_a_failed_experiment_stops_with_its_log(tmp_path):
  """--jobs runs each experiment as its own process; one that fails (here on its own bad input) is one line naming
  it and the log that holds its error."""
  from eval import paper

  sub = tmp_path / "lateral_high"  # not there yet: made before the process starts, for its log
  with pytest.raises(SystemExit) as e:
    paper.run_parallel(2, [("lateral", ["--mpc-only", "--episodes", "0", "--out", str(sub)], sub)])
  assert "eval.lateral failed" in str(e.value) and "\n" not in str(e.value)
  assert "--episodes must be >= 1" in (sub / "lateral.log").read_text()


def test_paper_rows_of_turning_pushes_and_slopes():
  """The headline of each experiment from a stand-in result: pushes' weakest direction (MPC alone 20 N at 0 deg,
  30 at 90; the policy 50 and 45: weakest 45, ratio min(50/20, 45/30) = 1.5)."""
  from eval import paper

  z = "zero_residual"
  turn = dict(names=[], policies=[], rate=1.27, seconds=15.0, target_turns=2.7, runs={z: dict(
      at_rate=dict(turns=dict(mean=0.8, ci=[0.7, 0.9]), share_target=0.0), frontier=dict(ccw=1.9, cw=None))})
  rows = paper.rows_of("turning", "low", turn, "t.json")
  assert rows[0]["mpc"]["value"] == 0.8 and rows[2]["mpc"]["value"] == 1.9 and rows[3]["mpc"] is None
  cell = lambda f: {"topple": {"mean": f}, "censored": 0.0}  # noqa: E731
  push = dict(names=["seed0"], policies=["p.npz"], types={"long": 1.0}, results=dict(incremental=dict(runs={
      z: {"long": {"0": cell(20.0), "90": cell(30.0)}}, "seed0": {"long": {"0": cell(50.0), "90": cell(45.0)}}})))
  push["ratios"] = pushes.ratios(push)
  rows = paper.rows_of("pushes", "high", push, "p.json")
  assert rows[0]["mpc"]["value"] == 20.0 and rows[0]["rl"]["value"] == 45.0
  assert rows[1]["mpc"] is None and rows[1]["rl"]["value"] == pytest.approx(1.5)
  slope = dict(names=[], policies=[], ways=["uphill"], tol=0.1,
               runs={z: {"uphill": dict(steepest_survived=15.0, steepest_tracked=12.5)}})
  rows = paper.rows_of("slopes", "high", slope, "s.json")
  assert [r["mpc"]["value"] for r in rows] == [15.0, 12.5] and all(r["rl"] is None for r in rows)


def test_an_experiment_records_the_arguments_it_parsed_not_its_callers(tmp_path, monkeypatch):
  """eval.paper runs an experiment in-process: the command its result records is the experiment's own argv, not the
  eval.paper command line in sys.argv."""
  from eval import protocols, pushes

  monkeypatch.setattr(sys, "argv", ["eval.paper", "--reduced", "--only", "pushes"])
  argv = ["--mpc-only", "--episodes", "1", "--out", str(tmp_path / "p")]
  args = pushes.parse_args(argv)
  assert args.argv == argv
  runs = types.SimpleNamespace(names=[], paths=[], env=types.SimpleNamespace(
      cfg=types.SimpleNamespace(mode="high"), task=types.SimpleNamespace(name="push"), episode_length=1120))
  assert protocols.meta(args, runs, "pushes")["command"] == "python -m eval.pushes " + " ".join(argv)
