"""Command-line input checks of eval.rollout and the model loader: clear errors, no compile needed."""

import dataclasses
import json
import os
import pathlib

import numpy as np
import pytest

from eval import compare, rollout
from mjx_draco import controller, robot


@pytest.mark.parametrize("argv, message", [
    (["--envs", "0"], "--envs must be >= 1"),
    (["--seconds", "-1"], "--seconds must be > 0"),
    (["--leg-torque-limit", "0"], "--leg-torque-limit must be > 0"),
    (["--mjx-iterations", "0"], "--mjx-iterations must be >= 1"),
    (["--ctrl", "plan_midstep=maybe"], "--ctrl plan_midstep: 'maybe' is not a bool"),
    (["--ctrl", "no_such_field=1"], "--ctrl expects NAME=VALUE"),
    (["--ctrl", "wbc_cfg.no_such_field=1"], "--ctrl expects NAME=VALUE"),
    (["--ctrl", "wbc_cfg=1"], "--ctrl expects NAME=VALUE"),
    (["--ctrl", "wbc_cfg.rho_segments=two"], "--ctrl wbc_cfg.rho_segments: 'two' is not a int"),
    (["--ctrl", "wbc_cfg.rho_range=1"], "--ctrl wbc_cfg.rho_range: expected 2 comma-separated numbers, got '1'"),
    (["--ctrl", "residual_box=wide"], "residual_box must be one of"),
    (["--trace-envs", "-1"], "--trace-envs must be >= 0"),
    (["--profile", "nope"], "unknown --profile 'nope'; choose from"),
    (["--push", "35,0,90,1"], "--push duration must be > 0"),
])
def test_rollout_rejects_bad_sizes(argv, message):
  with pytest.raises(SystemExit, match=message):
    rollout.parse_args(argv)


def test_ctrl_overrides_reach_nested_configs():
  """--ctrl is parsed by controller.parse_overrides (any depth) and applied by controller.config_with."""
  over = rollout.parse_args(["--ctrl", "wbc_cfg.rho_segments=1", "--ctrl", "plan_midstep=false",
                             "--ctrl", "wbc_cfg.iters=40", "--ctrl", "mpc_cfg.iters=7",
                             "--ctrl", "mpc_cfg.alip.z_h=0.7"]).ctrl_over
  assert json.loads(json.dumps(over)) == over  # recorded in the run's JSON as it is
  assert over == controller.parse_overrides(["wbc_cfg.rho_segments=1", "plan_midstep=false", "wbc_cfg.iters=40",
                                             "mpc_cfg.iters=7", "mpc_cfg.alip.z_h=0.7"])
  cfg = controller.config_with(over)
  assert cfg.plan_midstep is False and cfg.z_h == 0.7
  assert (cfg.wbc_cfg.rho_segments, cfg.wbc_cfg.iters, cfg.mpc_cfg.iters) == (1, 40, 7)
  # the other fields keep their defaults
  default = controller.ControllerConfig()
  assert cfg.wbc_cfg.rho == default.wbc_cfg.rho and cfg.swing_cfg == default.swing_cfg


def test_rollout_falls_by_the_env_rule(tmp_path):
  """eval.rollout's fall bounds are the env's (env.fallen), or those a --policy was trained under."""
  from mjx_draco import env as env_mod

  assert rollout.fall_bounds(rollout.parse_args([])) == (env_mod.Z_MIN, env_mod.Z_MAX) == (0.45, 1.0)
  path = _fake_policy(tmp_path / "p.npz", env_config={"env": {"z_min": 0.5}})
  assert rollout.fall_bounds(rollout.parse_args(["--policy", path])) == (0.5, 1.0)


def test_rollout_push_and_profile_errors():
  with pytest.raises(SystemExit, match="force,duration,direction_deg,time"):
    rollout.parse_push("35,1.0")
  with pytest.raises(SystemExit, match="duration must be > 0"):
    rollout.parse_push("35,0,90,1")
  assert rollout.parse_push("35,1.0,90,3") == (35.0, 1.0, 90.0, 3.0)
  args = rollout.parse_args([])
  args.profile = "nope"  # parse_args refuses it first; command_schedule still names it
  with pytest.raises(SystemExit, match="unknown --profile 'nope'"):
    rollout.command_schedule(args, 10, 0.00875)


def _fake_policy(path, task="forward", mode="high", layout=None, env_config=None):
  """A policy file of export_npz's format written with NumPy (random weights), for the argument checks."""
  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol

  layout = list(layout or (env_mod.HIGH_OBS if mode == "high" else env_mod.LOW_OBS))
  rng = np.random.default_rng(0)
  n = len(layout)
  meta = dict(format=pol.FORMAT, obs_layout=layout, task=task, mode=mode, env_config=env_config or {}, extra={})
  np.savez(path, **{"policy/params/MLP_0/hidden_0/kernel": rng.normal(size=(n, 4)).astype(np.float32),
                    "policy/params/MLP_0/hidden_0/bias": np.zeros(4, np.float32),
                    "policy/params/Dense_0/kernel": rng.normal(size=(4, 6)).astype(np.float32),
                    "policy/params/Dense_0/bias": np.zeros(6, np.float32),
                    "obs_mean": np.zeros(n, np.float32), "obs_std": np.ones(n, np.float32),
                    "clip_obs": np.float32(5), "action_scale": np.ones(3, np.float32),
                    "meta_json": np.array(json.dumps(meta))})
  return str(path)


def test_rollout_rejects_bad_files_and_policies(tmp_path):
  """Outputs that cannot be written and policies that do not fit the rollout are refused before any work."""
  (tmp_path / "file").write_text("")
  (tmp_path / "run").mkdir()
  _fake_policy(tmp_path / "run" / "policy.npz")
  under = str(tmp_path / "file" / "deeper" / "r.json")
  for argv, msg in ((["--out", under], "cannot write --out .*file is not a folder"),
                    (["--plot", str(tmp_path / "file" / "p.png")], "cannot write --plot"),
                    (["--video", str(tmp_path / "file" / "v.mp4")], "cannot write --video"),
                    (["--frames", str(tmp_path / "file" / "f.png")], "cannot write --frames"),
                    (["--out", str(tmp_path)], "cannot write --out .*: it is a folder"),
                    (["--policy", str(tmp_path / "missing.npz")], "--policy: policy file not found"),
                    (["--policy", str(tmp_path / "run")], "is a folder, not a policy file; pass .*run/policy.npz"),
                    (["--policy", str(tmp_path / "file")], "--policy: cannot read policy file"),
                    (["--policy", _fake_policy(tmp_path / "old.npz", layout=["sigma", "T_r"])],
                     "observation layout mismatch"),
                    (["--policy", _fake_policy(tmp_path / "low.npz", mode="low")], "pass --once-per-step"),
                    (["--policy", str(tmp_path / "run" / "policy.npz"), "--once-per-step"], "drop --once-per-step"),
                    (["--policy", _fake_policy(tmp_path / "fly.npz", task="flying")], "task 'flying', unknown here")):
    with pytest.raises(SystemExit, match=msg):
      rollout.parse_args(argv)
  good = ["--policy", str(tmp_path / "run" / "policy.npz"), "--out", str(tmp_path / "new" / "r.json")]
  assert rollout.parse_args(good).policy == good[1]
  assert not (tmp_path / "new").exists()  # checked, not created


def test_baseline_rejects_bad_arguments(tmp_path, capsys):
  from eval import baseline

  (tmp_path / "file").write_text("")
  for argv, msg in ((["--seconds", "0"], "--seconds must be > 0"),
                    (["--ramp-seconds", "-1"], "--ramp-seconds must be > 0"),
                    (["--out", str(tmp_path / "file" / "b")], "cannot write --out .*file is not a folder"),
                    (["--out", str(tmp_path / "file")], "cannot write --out .*: it is a file"),
                    (["--mjx-iterations", "0"], "--mjx-iterations must be >= 1"),
                    (["--ctrl", "nope=1"], "--ctrl expects NAME=VALUE")):
    with pytest.raises(SystemExit, match=msg):
      baseline.main(argv)
  with pytest.raises(SystemExit):
    baseline.main(["--suite", "nope"])
  assert "invalid choice: 'nope'" in capsys.readouterr().err


def test_bench_rejects_bad_arguments(tmp_path):
  from eval import bench

  (tmp_path / "file").write_text("")
  for argv, msg in ((["--batches", "1,0"], "every batch size must be >= 1"), (["--batches", "a"], "--batches expects"),
                    (["--ticks", "0"], "--ticks must be >= 1"), (["--ticks", "7"], "multiple of 5"),
                    (["--repeats", "0"], "--repeats must be >= 1"), (["--warmup", "0"], "--warmup must be >= 1"),
                    (["--stages", "physics,nope"], r"--stages: unknown stage\(s\) \['nope'\]"),
                    (["--variants", "default,turbo"], "--variants: unknown token 'turbo'"),
                    (["--variants", "seg1+wbc_cfg.nope=2"], "--variants expects NAME=VALUE .*'wbc_cfg.nope=2'"),
                    (["--mjx-iterations", "0"], "--mjx-iterations must be >= 1"),
                    (["--ppo-devices", "0"], "--ppo-devices: device counts must be between 1"),
                    (["--accuracy", str(tmp_path / "missing.npz")], "--accuracy: no such file"),
                    (["--check-closed-loop", str(tmp_path / "none*.npz")], "--check-closed-loop: no file matches"),
                    (["--out", str(tmp_path / "file" / "b.json")], "cannot write --out"),
                    (["--dump-problems", str(tmp_path / "file" / "p.npz")], "cannot write --dump-problems"),
                    (["--profile", str(tmp_path / "file")], "cannot write --profile .*: it is a file")):
    with pytest.raises(SystemExit, match=msg):
      bench.parse_args(argv)


def test_bench_variants_are_controller_overrides():
  """A --variants token is a ControllerConfig override in --ctrl's syntax: the short tokens build the same controller
  config as their dotted NAME=VALUE forms through controller.parse_overrides, later tokens win, and a dotted
  override reaches any field."""
  from eval.bench import variants
  from mjx_draco import controller

  short = variants.controller_config("seg1+it8+dot+plan0+it12")
  dotted = controller.config_with(controller.parse_overrides(
      ["wbc_cfg.rho_segments=1", "wbc_cfg.matvec=dot", "plan_midstep=false", "wbc_cfg.iters=12"]))
  assert short == dotted and short != controller.ControllerConfig()
  assert (short.wbc_cfg.rho_segments, short.wbc_cfg.iters, short.wbc_cfg.matvec, short.plan_midstep) == (1, 12, "dot",
                                                                                                         False)
  assert variants.controller_config("mpc_cfg.u_x_max=0.3").mpc_cfg.u_x_max == 0.3
  assert variants.controller_config("default") == controller.ControllerConfig()


def test_budget_rejects_bad_arguments_and_projects_a_run(tmp_path):
  """eval.bench.budget: one-line errors; the projected wall time of P policies x S env steps is the first epoch, the
  remaining whole epochs at the median epoch, and one checkpoint per snapshot (numbers worked by hand)."""
  from eval.bench import budget

  (tmp_path / "file").write_text("")
  for argv, msg in ((["--pops", "1,a"], "--pops expects"), (["--pops", "0,3"], "must be >= 1"),
                    (["--envs", "0"], "--envs must be >= 1"), (["--ticks", "7"], "multiple of 5"),
                    (["--steps", "0"], "--steps must be > 0"), (["--out", str(tmp_path / "file" / "b.json")],
                                                                 "cannot write --out")):
    with pytest.raises(SystemExit, match=msg):
      budget.parse_args(argv)
  assert budget.parse_args(["--pops", "5,1,3,3"]).pop_list == [1, 3, 5]
  # 16e6 / 131072 = 122.07 -> 123 epochs: 100 s + 122 x 2 s = 344 s of epochs, 12 x 1.5 s = 18 s of checkpoints
  pr = budget.projection(100.0, 2.0, 131072, 16e6, 5, 12, 1.5)
  assert (pr["epochs"], pr["steps_per_policy"]) == (123, 123 * 131072)
  assert pr["epochs_s"] == pytest.approx(344.0) and pr["total_s"] == pytest.approx(362.0)
  assert pr["env_steps_per_s"] == pytest.approx(5 * 123 * 131072 / 362.0)
  assert budget.projection(100.0, 2.0, 131072, 1000, 1, 12, None)["total_s"] == pytest.approx(100.0)


def _budget_json(**over):
  meta = dict(device_kind="NVIDIA H100 80GB HBM3", backend="gpu", jax_version="0.11.2", date="2026-12-24",
              time_utc="2026-12-24T22:38:49Z",
              args=dict(envs=4096, pops=[1, 3, 5], repeats=3, ticks=50, steps=16e6, snapshots=12))
  phys = dict(status="ok", rl_steps_per_s=218948.6, compile_s=21.2, measured_utc="t0")
  env = dict(status="ok", rl_steps_per_s=85078.6, of_physics=85078.6 / 218948.6, compile_s=38.8)
  ppo1 = dict(status="ok", pop=1, envs=4096, first_epoch_s=50.1, median_s=1.965, steps_per_epoch=131072,
              env_steps_per_s=66706.8, env_steps_per_s_per_policy=66706.8)
  return dict(dict(meta=meta, results=dict(physics=phys, env_high=env), ppo={"1": ppo1}, projection={}), **over)


def test_budget_continues_a_call_cut_short_on_the_same_card_only():
  """eval.bench.budget keeps an earlier call's finished records only from the same card, backend, envs, ticks and
  repeats (steps and snapshots only change the projection); a failed record is measured again."""
  from eval.bench import budget

  prev = _budget_json()
  meta = dict(prev["meta"], time_utc="later", args=dict(prev["meta"]["args"], steps=32e6, pops=[1, 5]))
  k = budget.kept(prev, meta)
  assert set(k["results"]) == {"physics", "env_high"} and set(k["ppo"]) == {"1"}
  # a JSON written before --physics holds the JAX implementation's records: kept for jax, not for warp
  assert budget.kept(prev, dict(meta, args=dict(meta["args"], physics="jax"))) == k
  for change in (dict(device_kind="NVIDIA H200"), dict(backend="cpu"), dict(args=dict(meta["args"], envs=2048)),
                 dict(args=dict(meta["args"], ticks=10)), dict(args=dict(meta["args"], repeats=1)),
                 dict(args=dict(meta["args"], physics="warp"))):
    assert budget.kept(prev, dict(meta, **change)) == dict(results={}, ppo={}), change
  failed = _budget_json(results=dict(physics=dict(status="error: OOM")))
  assert budget.kept(failed, meta)["results"] == {}
  assert budget.kept(None, meta) == dict(results={}, ppo={}) and budget.kept({}, meta) == dict(results={}, ppo={})


def test_budget_report_says_what_a_cut_short_call_did_not_measure(tmp_path):
  """A budget JSON with physics, the env and one population (the H100 call that ran out of time) renders those
  numbers and names every missing measurement "not measured"; no projection is shown without the checkpoint time."""
  import json

  from eval import results
  from eval.bench import budget_report

  data = _budget_json()
  assert budget_report.missing(data) == ["ppo 3", "ppo 5", "checkpoint", "ppo_no_probes"]
  head = budget_report.headline(data)
  assert head.startswith("physics 218.9 k RL steps/s; default env 85.1 k (0.39 of physics); PPO 1 × 4096 envs "
                         "66.7 k env steps/s, first epoch 50 s; not measured: ppo 3, ppo 5")
  md = budget_report.markdown(data)
  assert "| the default RL env (high frequency) | 85.1 k | 0.389 | 38.8 |" in md
  assert "| 1 policy × 4096 envs | 50.1 | 1.97 | 66.7 k | 66.7 k |" in md
  assert "| 5 policies × 4096 envs | not measured | | | |" in md and "Checkpoint time: not measured." in md
  assert "| policies | total [s]" not in md
  (tmp_path / "b").mkdir()
  (tmp_path / "b" / "budget.json").write_text(json.dumps(data))
  man = dict(summary=[dict(label="Budget", entry="bud")],
             entries=[dict(name="bud", kind="budget", file="b/budget.json", title="Budget", card="H100",
                           date="2026-12-24", commands=["python -m eval.bench.budget --out b.json"])])
  (tmp_path / "manifest.json").write_text(json.dumps(man))
  doc, table = results.render(results.load_manifest(tmp_path / "manifest.json"), tmp_path)
  assert "| 3 policies × 4096 envs | not measured | | | |" in doc and "not measured: ppo 3" in table


def test_bench_qp_rejects_bad_arguments(tmp_path):
  from eval import bench_qp

  (tmp_path / "file").write_text("")
  for argv, msg in ((["--batches", "1,x"], "--batches must be comma-separated integers"),
                    (["--batches", "0"], "--batches needs positive batch sizes"),
                    (["--iters", "0"], "--iters, --repeats and --unroll must be >= 1"),
                    (["--repeats", "-2"], "--iters, --repeats and --unroll must be >= 1"),
                    (["--accuracy-n", "-1"], "--accuracy-n must be >= 0"),
                    (["--out", str(tmp_path / "file" / "q.json")], "cannot write --out")):
    with pytest.raises(SystemExit, match=msg):
      bench_qp.main(argv)
  assert bench_qp.parse_args(["--batches", "1,8"]).batch_list == [1, 8]


UNWRITABLE = "/proc/mjx_draco_no_such/out"  # /proc refuses every new file, to root too (os.access says yes to root)


@pytest.mark.parametrize("module, argv, message", [
    ("eval.rollout", ["--policy", "{tmp}/old.npz"], "observation layout mismatch"),
    ("eval.baseline", ["--out", UNWRITABLE], "cannot write --out"),
    ("eval.bench", ["--out", UNWRITABLE + "/b.json"], "cannot write --out"),
    ("eval.compare", ["--policy", "{tmp}/junk.npz", "--out", "{tmp}/c"], "junk.npz: it is corrupt"),
    ("eval.bench_qp", ["--iters", "0"], "--iters, --repeats and --unroll must be >= 1"),
    ("eval.recipes", ["{tmp}", "{tmp}/none", "--out", "{tmp}/r"], "has no compare.json"),
])
def test_cli_errors_are_one_line(tmp_path, module, argv, message):
  """The command line itself: exit status 1, the message as the last line of stderr, no traceback."""
  import subprocess
  import sys

  (tmp_path / "file").write_text("")
  _fake_policy(tmp_path / "old.npz", layout=["sigma", "T_r"])
  (tmp_path / "junk.npz").write_bytes(np.random.default_rng(0).bytes(4096))
  before = sorted(tmp_path.iterdir())
  r = subprocess.run([sys.executable, "-m", module, *(a.format(tmp=tmp_path) for a in argv)], capture_output=True,
                     text=True, cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(pathlib.Path(__file__).parents[1])))
  assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
  assert message in r.stderr.strip().splitlines()[-1]
  assert sorted(tmp_path.iterdir()) == before  # nothing left behind


@pytest.mark.skipif(not pathlib.Path("/proc").is_dir(), reason="needs /proc (Linux)")
def test_unwritable_out_is_refused_before_any_work(tmp_path, monkeypatch):
  """--out in a folder that refuses new files (os.access alone passes it for root): every CLI that writes results
  exits in one line at its argument check, before building anything, and creates nothing."""
  from eval import baseline, bench
  from mjx_draco import env as env_mod

  def no_env(*a, **k):
    raise AssertionError("the env was built before the arguments were checked")

  monkeypatch.setattr(env_mod, "make", no_env)
  pol_path = _fake_policy(tmp_path / "p.npz")
  for call, argv in ((rollout.parse_args, ["--out", UNWRITABLE + "/r.json"]),
                     (rollout.parse_args, ["--plot", UNWRITABLE + "/r.png"]),
                     (baseline.main, ["--out", UNWRITABLE]),
                     (bench.parse_args, ["--out", UNWRITABLE + "/b.json"]),
                     (compare.main, ["--policy", pol_path, "--out", UNWRITABLE])):
    with pytest.raises(SystemExit) as e:
      call(argv)
    msg = str(e.value)
    assert "cannot write" in msg and "/proc" in msg and "\n" not in msg, (argv, msg)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["p.npz"]
  # an existing read-only result file is refused too (not by root, whom the file system lets write it)
  ro = tmp_path / "ro.json"
  ro.write_text("{}")
  ro.chmod(0o444)
  if not os.access(ro, os.W_OK):
    with pytest.raises(SystemExit, match="read-only"):
      rollout.parse_args(["--out", str(ro)])


def test_compare_fails_before_building_and_leaves_no_folder(tmp_path, monkeypatch):
  """eval.compare: a bad --commands is refused by the argument check (the env is never built), and an error
  found after it (a missing, corrupt or mismatched policy) leaves no --out folder behind."""
  from mjx_draco import env as env_mod

  def no_env(*a, **k):
    raise AssertionError("the env was built")

  monkeypatch.setattr(env_mod, "make", no_env)
  good = _fake_policy(tmp_path / "p.npz")
  (tmp_path / "junk.npz").write_bytes(np.random.default_rng(1).bytes(2048))
  (tmp_path / "trunc.npz").write_bytes(pathlib.Path(good).read_bytes()[:300])  # a zip cut short
  cases = ((["--policy", good, "--commands", "0.3,fast"], "--commands expects comma-separated numbers"),
           (["--policy", good, "--commands", "0.3,"], "--commands expects comma-separated numbers"),
           (["--policy", str(tmp_path / "missing.npz")], "policy file not found"),
           (["--policy", str(tmp_path / "junk.npz")], "junk.npz: it is corrupt"),
           (["--policy", str(tmp_path / "trunc.npz")], "trunc.npz: it is corrupt"),
           (["--policy", f"{good},{_fake_policy(tmp_path / 'low.npz', mode='low')}"], "compare seeds of one recipe"))
  for argv, msg in cases:
    with pytest.raises(SystemExit, match=msg) as e:
      compare.main(argv + ["--out", str(tmp_path / "c" / "deep")])
    assert "pickle" not in str(e.value) and not (tmp_path / "c").exists(), argv
  assert compare.parse_args(["--policy", good, "--out", str(tmp_path / "c"), "--commands=-0.3,0.6"]).command_values == [
      -0.3, 0.6]
  assert not (tmp_path / "c").exists()


def test_command_schedule_is_piecewise_constant():
  args = rollout.parse_args(["--profile", "forward-ramp"])
  dt = 0.00875
  cmd = rollout.command_schedule(args, int(10 / dt), dt)
  t = np.arange(cmd.shape[0]) * dt
  assert (cmd[t < 2.0, 0] == 0.0).all()
  np.testing.assert_allclose(cmd[(t >= 4.0) & (t < 6.0), 0], 0.4)
  np.testing.assert_allclose(cmd[t >= 8.0, 0], 0.8)
  assert (cmd[:, 1:] == 0).all()


def test_missing_model_file_is_named(tmp_path):
  missing = tmp_path / "nope.xml"
  with pytest.raises(FileNotFoundError, match="nope.xml"):
    robot.load_model(missing)


def test_leg_torque_limit_sets_only_leg_motors():
  m = robot.load_model()
  before = m.actuator_ctrlrange.copy()
  rollout.set_leg_torque_limit(m, 200.0)
  idx = robot.make_index(m)
  legs = [i for i, n in enumerate(idx.act_names) if any(n.endswith(j) for j in robot.LEG_JOINTS)]
  assert len(legs) == 12
  np.testing.assert_allclose(m.actuator_ctrlrange[legs], [[-200.0, 200.0]] * 12)
  others = [i for i in range(m.nu) if i not in legs]
  np.testing.assert_allclose(m.actuator_ctrlrange[others], before[others])


def test_slope_table_after_a_fall_then_a_walk():
  """eval.baseline's slope judgement: the steepest walked angle stops at the first angle not walked (a
  fall, or running away from the command), and every angle still gets its cell (a later angle that is
  walked again once crashed the table)."""
  from eval import baseline

  def angle(deg, survived, vx):
    return dict(deg=deg, survived=survived, time_alive_s=10.0 if survived else 4.2, mean_vx=vx, mean_vy=0.0,
                qp_fallbacks=0, max_abs_tau=1.0)

  per = [angle(0, True, 0.2), angle(5, True, 0.25), angle(10, True, 0.35), angle(15, False, 0.1), angle(20, True, 0.2)]
  assert baseline.steepest_walked(per, 0.2) == 5  # 0.35 > 1.5 x 0.2: running away at 10 deg
  assert [r["walked"] for r in per] == [True, True, False, False, True]
  md = baseline.table([], [], slopes=[dict(case="downhill", cmd_vx=0.2, seconds=10.0, steepest_deg=5, per_angle=per)])
  assert "0.35 m/s (off the command)" in md and "fell 4.2 s" in md and md.count("m/s") >= 5
  assert baseline.steepest_walked([angle(0, False, 0.0)], 0.2) == 0.0


def test_set_solver_overrides_only_what_is_given():
  m = robot.load_model()
  it, ls = int(m.opt.iterations), int(m.opt.ls_iterations)
  assert robot.set_solver(m, ls_iterations=ls + 2) is m
  assert (m.opt.iterations, m.opt.ls_iterations) == (it, ls + 2)
  robot.set_solver(m, iterations=1)
  assert (m.opt.iterations, m.opt.ls_iterations) == (1, ls + 2)


def test_controller_overrides_round_trip_through_json():
  """controller.config_overrides records exactly the fields that differ from the defaults (nested ones as
  dicts, tuples as lists) and config_with rebuilds the same config from their JSON."""
  import dataclasses

  default = controller.ControllerConfig()
  assert controller.config_overrides(default) == {}
  cfg = dataclasses.replace(default, plan_midstep=not default.plan_midstep,
                            wbc_cfg=dataclasses.replace(default.wbc_cfg, rho_segments=1, rho_range=(1e-2, 1e2)))
  over = controller.config_overrides(cfg)
  assert over == {"plan_midstep": not default.plan_midstep, "wbc_cfg": {"rho_segments": 1, "rho_range": [1e-2, 1e2]}}
  back = controller.config_with(json.loads(json.dumps(over)))
  assert back == cfg and isinstance(back.wbc_cfg.rho_range, tuple)
  with pytest.raises(ValueError, match="unknown WbcConfig field"):
    controller.config_with({"wbc_cfg": {"no_such": 1}})


@pytest.mark.slow
def test_train_ctrl_and_solver_reach_env_policy_and_rollout(tmp_path):
  """train.ppo --ctrl / --mjx-iterations / --action-filter: recorded in the run, applied to the training env, exported
  in the policy's env config, and rebuilt from it by eval.compare's and eval.rollout --policy's paths."""
  import jax
  import jax.numpy as jnp
  from brax.training.acme import running_statistics

  from mjx_draco import env as env_mod
  from mjx_draco import policy as pol
  from train import envs, ppo

  argv = ["--envs", "2", "--timesteps", "64", "--out", str(tmp_path / "r"), "--ctrl", "wbc_cfg.rho_segments=1",
          "--mjx-iterations", "1", "--mjx-ls-iterations", "3", "--components", "x,yaw", "--recipe", "tuned",
          "--action-filter", "0.5"]
  run = ppo.resolve(ppo.parse_args(argv))
  assert run.components == ("x", "yaw") and run.action_filter == 0.5
  recipe = {"t_extra_speed": [0.08, 0.4], "mpc_cfg": {"u_x_max": 0.3}}  # the tuned recipe's, before --ctrl's
  assert run.ctrl == {**recipe, "wbc_cfg": {"rho_segments": 1}}
  assert (run.solver_iterations, run.solver_ls_iterations) == (1, 3)
  env = env_mod.make("forward", **envs.env_overrides(json.loads(json.dumps(run.to_dict()))))
  assert env.ctrl.cfg.wbc_cfg.rho_segments == 1 and env.ctrl.wbc.cfg.rho_segments == 1
  assert (env.m.opt.iterations, env.m.opt.ls_iterations, env.mx.opt.iterations) == (1, 3, 1)
  info = env.config_dict()
  assert info["ctrl"] == {**recipe, "wbc_cfg": {"rho_segments": 1}, "residual_box": "extended"}

  norm = running_statistics.init_state(jax.ShapeDtypeStruct((env.observation_size,), jnp.float32))
  actor = pol.make_networks(env.observation_size, 3).policy_network.init(jax.random.PRNGKey(0))
  path = pol.export_npz(tmp_path / "p.npz", (norm, actor, None), info)
  p = pol.load_policy(path)
  again = env_mod.make("forward", **env_mod.dynamics_overrides(p.env_config))  # eval.compare's env
  assert again.ctrl.cfg == env.ctrl.cfg and (again.m.opt.iterations, again.m.opt.ls_iterations) == (1, 3)
  assert again.cfg.action_components == ("x", "yaw") and list(again.action_mask) == [1.0, 0.0, 1.0]
  assert env.cfg.action_filter == again.cfg.action_filter == 0.5 and float(again.spec()["alpha"]) == 0.5
  other = pol.export_npz(tmp_path / "q.npz", (norm, actor, None),
                         dict(info, env=dict(info["env"], action_components=["x", "y", "yaw"])))
  with pytest.raises(SystemExit, match="other dynamics than"):  # not two seeds of one recipe: refused
    compare.main(["--policy", f"{path},{other}", "--out", str(tmp_path / "c")])
  over, it, ls = rollout.policy_dynamics(rollout.parse_args(["--policy", str(path)]))
  assert (over, it, ls) == ({**recipe, "wbc_cfg": {"rho_segments": 1}, "residual_box": "extended"}, 1, 3)
  old = dict(info, ctrl={"wbc_cfg": {"rho_segments": 1}})  # exported before residual_box was recorded
  assert env_mod.dynamics_overrides(old)["ctrl_cfg"].residual_box == "mpc"
  over, it, _ = rollout.policy_dynamics(rollout.parse_args(["--policy", str(path), "--ctrl", "plan_midstep=false",
                                                            "--mjx-iterations", "2"]))
  assert (over, it) == ({"plan_midstep": False}, 2)  # the command line wins
  plain = env_mod.make("forward")
  assert env_mod.dynamics_overrides(plain.config_dict()) == {"ctrl_cfg": plain.ctrl.cfg}  # defaults: no solver keys

  for bad, msg in ((["--ctrl", "wbc_cfg.nope=1"], "--ctrl expects NAME=VALUE"),
                   (["--mjx-iterations", "-1"], "must be >= 0"),
                   (["--action-filter", "0"], "--action-filter is the new action's share in"),
                   (["--mode", "low", "--action-filter", "0.5"], r"acts at high frequency, got 0.5 \(--mode low\)")):
    with pytest.raises(SystemExit, match=msg):
      ppo.resolve(ppo.parse_args(["--envs", "2", "--timesteps", "64", "--out", str(tmp_path / "b")] + bad))


def test_policy_names_stay_distinct_across_run_folders():
  # two --seeds run folders each hold seed0..seed2: evaluated together, the seed folder names collide, and results
  # keyed by name would overwrite each other (it happened: 6 policies reported as 3), so every policy gets policy<i>
  class P:
    meta = {}
  pols = [P()] * 4
  one_run = ["r/a/seed0/policy.npz", "r/a/seed1/policy.npz"]
  assert compare.policy_names(pols[:2], one_run) == ["seed0", "seed1"]
  two_runs = one_run + ["r/b/seed0/policy.npz", "r/b/seed1/policy.npz"]
  names = compare.policy_names(pols, two_runs)
  assert names == ["policy0", "policy1", "policy2", "policy3"]
  assert compare.policy_names(pols[:1], ["x/policy.npz"]) == ["policy"]


def test_physics_warp_is_checked_and_sized(tmp_path):
  """--physics warp: refused for sloped tasks and several devices, and (without warp-lang) in one line that names the
  package; the env gets a contact buffer for every env of the program (policies x (envs + both probe groups)); a
  policy's evaluation env is the JAX physics whatever it trained on; runs written before the flag read 'jax'."""
  from mjx_draco import env as env_mod
  from mjx_draco import robot
  from train import envs, ppo
  from train import run_config as rc

  base = ["--envs", "4", "--timesteps", "64", "--physics", "warp"]
  with pytest.raises(SystemExit, match="flat floors only; task 'slope'"):
    ppo.resolve(ppo.parse_args(base + ["--task", "slope", "--out", str(tmp_path / "a")]))
  with pytest.raises(SystemExit, match="one device"):
    ppo.resolve(ppo.parse_args(base + ["--devices", "2", "--out", str(tmp_path / "b")]))
  with pytest.raises(ValueError, match="flat floors only"):
    env_mod.make("slope", physics="warp")
  with pytest.raises(ValueError, match="physics must be one of jax, warp"):
    env_mod.make("forward", physics="mjx")
  with pytest.raises(ValueError, match="differentiable needs physics 'jax'"):
    env_mod.make("forward", physics="warp", differentiable=True)
  if robot.warp_available():  # CI: no warp-lang
    with pytest.raises(SystemExit, match="needs warp-lang"):
      ppo.resolve(ppo.parse_args(base + ["--out", str(tmp_path / "c")]))
    with pytest.raises(ValueError, match="needs warp-lang"):
      env_mod.make("forward", physics="warp")
  assert not (tmp_path / "a").exists() and not (tmp_path / "c").exists()

  run = rc.RunConfig(seeds=(0, 1, 2), probe_envs=8, physics="warp", out=str(tmp_path / "r"),
                     ppo=dataclasses.replace(rc.RunConfig().ppo, num_envs=256))
  over = envs.env_overrides(json.loads(json.dumps(run.to_dict())))
  assert (over["physics"], over["warp_worlds"]) == ("warp", 3 * (256 + 2 * 8))
  assert "physics" not in envs.env_overrides(rc.RunConfig(out="x"))  # the JAX physics: the env's default
  info = dict(env=dict(task="forward", mode="high", physics="warp", warp_worlds=1088), ctrl={})  # a Warp policy's
  assert not {"physics", "warp_worlds"} & set(env_mod.dynamics_overrides(info))
  old = {k: v for k, v in run.to_dict().items() if k != "physics"}
  assert rc.RunConfig.from_dict(old).physics == "jax"
