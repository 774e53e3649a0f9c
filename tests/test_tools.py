"""tools/: every tool's --help and a bad input (one-line errors, nothing compiled); the WBC studies on a tiny case;
pyproject.toml lists every package and ships the model."""

import json
import pathlib
import shutil
import subprocess
import sys
import tomllib
import zipfile

import mujoco
import numpy as np
import pytest

from tools import mutate, residual_laws, step_timing

ROOT = pathlib.Path(__file__).resolve().parent.parent
TOOLS = {"residual_laws": residual_laws, "step_timing": step_timing, "mutate": mutate}


@pytest.mark.parametrize("name", list(TOOLS))
def test_help_describes_and_gives_an_example(name, capsys):
  with pytest.raises(SystemExit) as e:
    TOOLS[name].main(["--help"])
  assert e.value.code == 0
  out = capsys.readouterr().out
  assert f"python -m tools.{name}" in out and "example:" in out
  description = out.split("\n\n")[1]  # after the usage block
  assert len(description.split()) > 30


@pytest.mark.parametrize("name, argv, message", [
    ("residual_laws", ["--law", "0.2"], "--law: expected K,B[,A[,V]] (gains in s, bias in m, gate in m/s)"),
    ("residual_laws", ["--law", "0,0", "--commands", "0.3,fast"], "--commands expects comma-separated numbers"),
    ("residual_laws", ["--law", "0,0", "--ctrl", "residual_box=wide"], "residual_box"),
    ("residual_laws", ["--law", "0,0.05", "--law", "0,0.05,0"], "the same law is given twice"),
    ("residual_laws", ["--law", "0,0,0.05,inf"], "--law: expected finite K,B[,A[,V]]"),
    ("step_timing", ["--commands", "0.3,fast"], "--commands expects comma-separated numbers"),
    ("step_timing", ["--t-r", "0.3"], "--t-r must be in (0, T_s = 0.275) s"),
    ("step_timing", ["--ctrl", "t_extra=-0.01"], "t_extra must be in [0, T_s"),
    ("mutate", ["--files", "eval/rollout.py"], "--files: not a target: eval/rollout.py"),
    ("mutate", ["--n", "0"], "--n must be >= 1"),
])
def test_bad_input_is_one_line(name, argv, message, capsys, monkeypatch):
  monkeypatch.chdir(ROOT)
  with pytest.raises(SystemExit) as e:
    TOOLS[name].main(argv)
  assert e.value.code == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and err.startswith(f"python -m tools.{name}: error: "), err
  assert message in err


def test_step_timing_lag_inverts_the_alip_flow():
  """The effective lag is the extra time the ALIP flow needs to end at a given momentum: given the momentum the
  flow reaches 27 ms (or -8 ms) later, it finds 27 (-8) ms back, to 0.1 ms; nan when no lag in range reaches it."""
  from mjx_draco import alip

  p = alip.AlipParams()
  x = np.asarray(alip.flow(p, np.array([0.1, 0.05, -2.0, 0.6 * p.mzh]), -0.2))  # 0.2 s before a forward step's end
  for tau in (0.027, -0.008):
    ly = float(np.asarray(alip.flow(p, x, 0.2 + tau))[3])
    assert abs(step_timing._lag(p, x, 0.2, ly) - tau) < 1e-4
  assert np.isnan(step_timing._lag(p, x, 0.2, 1e3))


def test_runs_as_a_module():
  r = subprocess.run([sys.executable, "-m", "tools.step_timing", "--commands", "0.3,fast"], cwd=ROOT,
                     capture_output=True, text=True, timeout=120)
  assert r.returncode == 2 and r.stdout == ""
  assert r.stderr.strip().splitlines()[-1].startswith("python -m tools.step_timing: error: ")


@pytest.mark.slow
@pytest.mark.slow
def test_residual_laws_pair_with_the_zero_residual(tmp_path):
  """A law of zero gain and bias is the zero residual exactly (same held-out episodes), and so is a feed-forward
  gated off at this command; a +5 cm bias and the ungated feed-forward change the return; the table names each
  law. 120 steps (1.05 s) so that every episode's command onset (within 1 s) has passed."""
  residual_laws.main(["--law", "0,0", "--law", "0,0.05", "--law", "0,0,0.1", "--law", "0,0,0.1,0.5",
                      "--commands", "0.3", "--episodes", "2", "--episode-length", "120", "--bootstrap", "200",
                      "--out", str(tmp_path)])
  res = json.loads((tmp_path / "laws.json").read_text())
  row = res["rows"][0]
  assert res["names"] == ["K0_B0", "K0_B0.05", "K0_B0_A0.1", "K0_B0_A0.1_V0.5"]
  assert res["footstep_box"][0] == pytest.approx(0.30) and res["laws"][3]["V"] == 0.5 and res["laws"][2]["V"] is None
  assert row["K0_B0"]["diff_vs_zero"] == dict(mean=0.0, ci=[0.0, 0.0])
  assert row["K0_B0_A0.1_V0.5"]["diff_vs_zero"] == dict(mean=0.0, ci=[0.0, 0.0])
  assert abs(row["K0_B0.05"]["diff_vs_zero"]["mean"]) > 1e-3
  assert abs(row["K0_B0_A0.1"]["diff_vs_zero"]["mean"]) > 1e-3
  md = (tmp_path / "laws.md").read_text()
  assert "| K0_B0.05 return diff |" in md and "(the A term at v_cmd >= 0.5)" in md and (tmp_path / "laws.png").exists()


@pytest.mark.slow
def test_pyproject_lists_every_package_and_ships_the_model():
  """The packages are listed by name (pyproject.toml says why): a package folder left out of the list would be
  missing from a non-editable install."""
  cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
  listed = set(cfg["packages"])
  on_disk = {".".join(p.parent.relative_to(ROOT).parts) for top in ("mjx_draco", "train", "eval", "tools")
             for p in (ROOT / top).rglob("__init__.py")}
  assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
  assets = ROOT / cfg["package-dir"]["mjx_draco.assets"]
  assert (assets / "draco3.xml").is_file() and cfg["package-data"]["mjx_draco.assets"] == ["*.xml"]


@pytest.mark.slow
def test_a_built_wheel_holds_the_model_and_every_module(tmp_path):
  """What `pip install .` (non-editable) installs: the wheel built from this tree holds the MJCF at the path
  robot.model_path() looks for first, and every module of the packages, so the main command runs from any
  directory. (The full check, a fresh venv running train.ppo from /tmp, is the closing-note recipe.)"""
  src = tmp_path / "src"  # a copy, so that setuptools' build/ folder is not left in the checkout
  src.mkdir()
  for name in ("pyproject.toml", "README.md", "LICENSE"):
    shutil.copy(ROOT / name, src / name)
  for name in ("assets", "mjx_draco", "train", "eval", "tools"):
    shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
  subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q",
                  "-w", str(tmp_path)], check=True, cwd=tmp_path, capture_output=True)
  (whl,) = tmp_path.glob("mjx_draco-*.whl")
  with zipfile.ZipFile(whl) as z:
    names = set(z.namelist())
    xml = z.read("mjx_draco/assets/draco3.xml")
  sources = {str(p.relative_to(ROOT)) for top in ("mjx_draco", "train", "eval", "tools")
             for p in (ROOT / top).rglob("*.py")}
  assert sources <= names, f"missing from the wheel: {sorted(sources - names)}"
  model = mujoco.MjModel.from_xml_string(xml.decode())  # self-contained: no mesh or include beside it
  assert model.nu == mujoco.MjModel.from_xml_path(str(ROOT / "assets" / "draco3.xml")).nu > 0


def _metrics(folder, steps, values, wall):
  folder.mkdir(parents=True)
  rows = [{"env_steps": s, "probe/gain_per_step": v, "wall_s": w} for s, v, w in zip(steps, values, wall)]
  (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"env_st')  # a torn line


def test_negative_lists_reach_their_flags():
  """'--commands -0.9,0.9' is a value, not an unknown option (argparse alone fails it with 'expected one
  argument'); the same for a law with a negative gain."""
  from eval import compare
  args = residual_laws.parse_args(["--law", "-0.1,0.02", "--commands", "-0.9,-0.6,0.3", "--out", "x"])
  assert args.values == [-0.9, -0.6, 0.3]
  assert args.law[0][:2] == (-0.1, 0.02)
  args = compare.parse_args(["--policy", "p.npz", "--out", "x", "--commands", "-1e-1,-0.5"])
  assert compare.parse_commands(args.commands) == [-0.1, -0.5]
  # A lone negative number and other flags' values pass through untouched.
  assert compare.glue_negative_lists(["--commands", "-0.5", "--out", "-0.9,0.9"]) == [
      "--commands", "-0.5", "--out", "-0.9,0.9"]


def test_compare_model_physics_drops_only_the_solver():
  """eval.compare --physics model: a policy trained in train.apg's solver settings (one Newton iteration, the WBC's
  'dot' kernel) runs in the physics of a train.ppo policy with the same controller, law and action components;
  'trained' keeps them; a policy of another controller stays apart."""
  from eval import compare, heldout
  ppo_like = dict(env=dict(residual_law=[0.0, 0.0, 0.05, 0.45], action_components=["x"]),
                  ctrl=dict(residual_box="none"))
  apg_like = dict(env=dict(ppo_like["env"], differentiable=True, solver_iterations=1, solver_ls_iterations=4),
                  ctrl=dict(residual_box="none", wbc_cfg=dict(matvec="dot")))
  trained, model = heldout.dynamics(apg_like, "trained"), heldout.dynamics(apg_like, "model")
  assert trained["differentiable"] and trained["solver_iterations"] == 1 and trained["solver_ls_iterations"] == 4
  assert trained["ctrl_cfg"].wbc_cfg.matvec == "dot" and model["ctrl_cfg"].wbc_cfg.matvec == "auto"
  other = dict(apg_like, ctrl=dict(apg_like["ctrl"], mpc_cfg=dict(u_x_max=0.3)))
  assert heldout.dynamics(other, "model") != model
  assert model == heldout.dynamics(ppo_like, "model") == heldout.dynamics(ppo_like, "trained") != trained
  assert model["action_components"] == ("x",) and model["residual_law"] == [0.0, 0.0, 0.05, 0.45]
  assert compare.parse_args(["--policy", "p.npz", "--out", "x", "--physics", "model"]).physics == "model"
  with pytest.raises(SystemExit):
    compare.parse_args(["--policy", "p.npz", "--out", "x", "--physics", "newton1"])


def test_mutants_are_small_valid_changes():
  """tools.mutate: a random sample of its mutants each parses and changes the code on its own lines only, and every
  target function exists (a renamed one fails the listing)."""
  import ast
  import random

  src = {f: (ROOT / f).read_text() for f in mutate.TARGETS}
  for f, names in mutate.TARGETS.items():
    assert len(mutate._functions(ast.parse(src[f]), names)) == len(names)
  assert set(mutate.TARGETS) == set(mutate.TESTS) and all((ROOT / t).exists() for ts in mutate.TESTS.values()
                                                            for t in ts)
  ms = mutate.all_mutants(["eval/compare.py", "eval/episode_stats.py", "train/shac.py"])
  assert len(ms) > 200 and {m.operator for m in ms} == set(mutate.OPERATORS)
  for m in random.Random(0).sample(ms, 40):
    new = m.apply(src[m.file])
    ast.parse(new)  # valid Python
    assert m.new != m.old and new != src[m.file], m
    changed = [i for i, (a, b) in enumerate(zip(src[m.file].splitlines(), new.splitlines())) if a != b]
    assert changed and changed[0] + 1 >= m.start[0] and changed[-1] + 1 <= m.end[0], m
    assert m.diff(src[m.file]).startswith("-")
