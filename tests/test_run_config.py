"""train.run_config: the CLIs write config.json's run byte for byte as before the typed tree (a fixture captured
from the code before it), real run folders round-trip, old ones migrate, bad ones fail in one line, and the
dotted overrides reach the fields."""

import dataclasses
import json
import pathlib

import jax
import pytest

from train import apg, ppo, run_folder
from train import run_config as rc

DATA = pathlib.Path(__file__).parent / "data"
FIXTURE = json.loads((DATA / "run_configs.json").read_text())
POLICIES = pathlib.Path(__file__).parents[1] / "policies"


def _written(run: rc.RunConfig, out) -> str:
  """config.json's "run" as train.run_folder.write_config writes it, the folder as <OUT>."""
  return json.dumps(run.to_dict(), indent=1, default=str).replace(str(out), "<OUT>")


def _expected(d: dict) -> str:
  return json.dumps(d, indent=1)


@pytest.mark.parametrize("name", sorted(FIXTURE["argv"]))
def test_the_cli_writes_the_same_run_as_before(name, tmp_path):
  mod = ppo if name.startswith("ppo") else apg
  out = tmp_path / "run"
  run = mod.resolve(mod.parse_args(FIXTURE["argv"][name] + ["--out", str(out)]))
  assert isinstance(run, rc.RunConfig)
  assert _written(run, out) == _expected(FIXTURE["run"][name])
  rf_out = tmp_path / "written"
  rf_out.mkdir()
  run_folder.write_config(rf_out, run=run)  # what a run folder gets
  assert json.dumps(json.loads((rf_out / "config.json").read_text())["run"], indent=1) == _written(run, "\0")


def _fake_folder(mod, argv, out: pathlib.Path):
  """A fresh run's folder (config.json as the CLI writes it) with a checkpoint in each policy's folder."""
  run = mod.resolve(mod.parse_args(argv + ["--out", str(out)]))
  run_folder.write_config(out, run=run)
  for m in run_folder.member_runs(run):
    (pathlib.Path(m.out) / "checkpoints").mkdir(parents=True)
    (pathlib.Path(m.out) / "checkpoints" / "1").write_text("")
  return run


@pytest.mark.parametrize("name", sorted(FIXTURE["resume_argv"]))
def test_resume_of_a_moved_folder_resolves_the_same_run_as_before(name, tmp_path):
  mod = apg if name == "apg" else ppo
  _fake_folder(mod, FIXTURE["resume_argv"][name], tmp_path / "run")
  moved = tmp_path / "moved"
  (tmp_path / "run").rename(moved)
  run = mod.resolve(mod.parse_args(["--resume", "--out", str(moved), "--timesteps", "1024"]))
  assert run.resume and run.out == str(moved) and run.timesteps == 1024
  assert _written(run, moved) == _expected(FIXTURE["resume"][name])


@pytest.mark.parametrize("name", ["forward_hf", "forward_hf_tuned"])
def test_shipped_run_records_load(name):
  """The shipped policies' config.json (a --seeds member, with population), both written before --lr-end (their
  learning rate constant: lr_end 1), --policy-hidden / --value-hidden (64, 64 each), --action-filter (1: none) and
  --physics (jax):
  forward_hf's round-trips key for key but for those; forward_hf_tuned's, written
  also before --no-ckpt-envs, the recipes, --snapshots and --select, gains exactly those keys with the values that
  code used."""
  d = json.loads((POLICIES / f"{name}.config.json").read_text())["run"]
  run = rc.RunConfig.from_dict(d, where=name)
  assert run.population == d["population"] and run.ppo.num_envs == 4096 and run.components == tuple(d["components"])
  assert "lr_end" not in d["ppo"] and run.ppo.lr_end == 1.0
  assert "policy_hidden" not in d["ppo"] and run.ppo.policy_hidden == run.ppo.value_hidden == (64, 64)
  assert "action_filter" not in d and run.action_filter == 1.0
  assert "physics" not in d and run.physics == "jax"  # written before --physics: the JAX physics
  back = run.to_dict()
  back["ppo"] = {k: v for k, v in back["ppo"].items() if k not in ("lr_end", "policy_hidden", "value_hidden")}
  del back["action_filter"], back["physics"]
  if name == "forward_hf":
    assert json.dumps(back, indent=1) == json.dumps(d, indent=1)
    assert run.recipe.name == "paper" and run.recipe == ppo.tconfig.PAPER
  else:
    assert {k: v for k, v in back.items() if k in d} == d
    assert {k: back[k] for k in set(back) - set(d)} == dict(ckpt_envs=True, recipe=None, snapshot_every=0,
                                                            select=False)
  assert rc.RunConfig.from_dict(json.loads(json.dumps(run.to_dict()))) == run


def test_an_old_folder_without_devices_migrates_and_resumes(tmp_path):
  """A folder from before --devices (and before --stagger and --noise): --resume reads it as one device, envs in
  phase and noise drawn every step, the values the code took for the absent keys then; its config.json is written
  back in today's layout."""
  out = tmp_path / "old"
  _fake_folder(ppo, ["--envs", "4", "--timesteps", "512"], out)
  cfg = json.loads((out / "config.json").read_text())
  for k in ("devices", "stagger"):
    del cfg["run"][k]
  del cfg["run"]["ppo"]["noise"]
  (out / "config.json").write_text(json.dumps(cfg))
  run = ppo.resolve(ppo.parse_args(["--resume", "--out", str(out)]))
  assert (run.devices, run.stagger, run.ppo.noise, run.resume) == (1, False, "step", True)
  assert list(run.to_dict()) == list(rc.LAYOUTS["ppo"])
  assert ppo.resolve(ppo.parse_args(["--resume", "--out", str(out), "--devices", "1"])).devices == 1


def _one_line_error(mod, out) -> str:
  with pytest.raises(SystemExit) as e:
    mod.resolve(mod.parse_args(["--resume", "--out", str(out)]))
  msg = str(e.value)
  assert "\n" not in msg and str(out) in msg
  return msg


@pytest.mark.parametrize("mod", [ppo, apg], ids=["ppo", "apg"])
def test_a_bad_config_json_fails_in_one_line(mod, tmp_path):
  out = tmp_path / "run"
  _fake_folder(mod, ["--envs", "4", "--timesteps", "512"], out)
  good = json.loads((out / "config.json").read_text())
  algo = "ppo" if mod is ppo else "apg"

  def write(run):
    (out / "config.json").write_text(json.dumps(dict(good, run=run)))

  write(dict(good["run"], bogus=1))
  assert "unknown run key(s) bogus" in _one_line_error(mod, out)
  write({k: v for k, v in good["run"].items() if k != "episode_length"})
  assert "lacks key(s) episode_length" in _one_line_error(mod, out)
  write(dict(good["run"], **{algo: dict(good["run"][algo], nope=0.5)}))
  assert f"run.{algo}: unknown key(s) nope" in _one_line_error(mod, out)
  (out / "config.json").write_text("{not json")
  assert "cannot read" in _one_line_error(mod, out)
  other = rc.RunConfig() if mod is apg else rc.RunConfig.from_dict(FIXTURE["run"]["apg_full"])
  write(other.to_dict())
  assert f"not a train.{algo} run" in _one_line_error(mod, out)


def test_overrides_reach_the_fields():
  run = rc.from_overrides(["ppo.learning_rate=1e-4", "timesteps=1000000", "seed=3", "stagger=false"])
  assert (run.ppo.learning_rate, run.timesteps, run.seed, run.seeds, run.stagger) == (1e-4, 1000000, 3, (3,), False)
  assert run.ppo.num_envs == rc.RunConfig().ppo.num_envs and run.out.startswith("runs/forward-high-")
  base = rc.RunConfig.from_dict(FIXTURE["run"]["apg_full"])
  tuned = rc.from_overrides(["apg.horizon=8", "apg.betas=0.8,0.9", "out=runs/x"], base)
  assert (tuned.apg.horizon, tuned.apg.betas, tuned.out, tuned.seeds) == (8, (0.8, 0.9), "runs/x", base.seeds)
  assert rc.RunConfig.from_dict(tuned.to_dict()) == tuned
  for bad, msg in ((["ppo.nope=1"], "expects NAME=VALUE"), (["timesteps=many"], "is not a int"),
                   (["learning_rate"], "expects NAME=VALUE"), (["algo=sac"], "algo must be one of")):
    with pytest.raises(ValueError, match=msg) as e:
      rc.from_overrides(bad)
    assert "\n" not in str(e.value)


def test_the_default_run_is_the_cli_run_on_a_gpu(tmp_path, monkeypatch):
  """RunConfig() is what train.ppo resolves with no flags but --out on a GPU host (one device)."""
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  out = tmp_path / "run"
  run = ppo.resolve(ppo.parse_args(["--devices", "1", "--out", str(out)]))
  assert run == dataclasses.replace(rc.RunConfig(), out=str(out))


def test_seeds_members_are_the_run_per_seed(tmp_path):
  run = rc.RunConfig.from_dict(FIXTURE["run"]["ppo_full"])
  members = run_folder.member_runs(run)
  assert [m.seed for m in members] == [1, 2] and all(m.seeds == (m.seed,) for m in members)
  assert [m.out for m in members] == [f"<OUT>/seed{k}" for k in (1, 2)]
  assert all(m.population == "<OUT>" and list(m.to_dict())[-1] == "population" for m in members)
  assert all(dataclasses.replace(m, seed=run.seed, seeds=run.seeds, out=run.out, population=None) == run
             for m in members)


def test_network_widths_reach_the_networks_and_the_record(tmp_path):
  """--policy-hidden / --value-hidden: the run records them, a resume reads them back, and the trainer's networks
  have those layers (the parameter shapes of a fresh training state); a bad width is refused in one line."""
  from train.trainer import PPOLearner

  argv = ["--envs", "2", "--timesteps", "64", "--policy-hidden", "32,16", "--value-hidden", "8", "--out",
          str(tmp_path / "run")]
  run = ppo.resolve(ppo.parse_args(argv))
  assert (run.ppo.policy_hidden, run.ppo.value_hidden) == ((32, 16), (8,))
  assert rc.RunConfig.from_dict(json.loads(json.dumps(run.to_dict()))) == run
  learner = PPOLearner(run)
  ts = jax.eval_shape(learner.init_state, jax.random.PRNGKey(0))
  kernels = lambda tree: {jax.tree_util.keystr(path): leaf.shape  # noqa: E731
                          for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0] if "kernel" in str(path)}
  obs = learner.env.observation_size
  assert sorted(kernels(ts.params.policy).values()) == sorted([(obs, 32), (32, 16), (16, 3)])  # hidden, the mean head
  assert sorted(kernels(ts.params.value).values()) == sorted([(obs, 8), (8, 1)])
  for bad in ("0,5", "64,x", ""):
    with pytest.raises(SystemExit, match="--policy-hidden expects comma-separated positive layer widths"):
      ppo.resolve(ppo.parse_args(argv[:5] + [bad] + ["--out", str(tmp_path / "bad")]))
