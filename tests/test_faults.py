"""Faults of a training run (a run killed (SIGKILL) while orbax writes a checkpoint resumes from the newest
complete one and continues) and eval.compare's summaries of the tasks beyond forward."""

import json
import os
import pathlib
import signal
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).parents[1]
TINY = ["--envs", "2", "--unroll-length", "4", "--batch-size", "8", "--num-minibatches", "2", "--episode-length", "20",
        "--epoch-updates", "1", "--no-progress", "--seed", "1", "--timesteps", "320"]
# train.ppo with orbax's atomic-rename temporary folder patched: on the save of step argv[1] the process kills
# itself with SIGKILL at argv[2]: "create" (the temporary folder made, nothing of the step written yet) or
# "finalize" (every file written, the folder not yet renamed to its step). The rest of argv goes to train.ppo.
KILLER = """
import os, signal, sys
from orbax.checkpoint._src.path import atomicity
step, where = sys.argv[1], sys.argv[2]
cls = atomicity.AtomicRenameTemporaryPath
create, finalize = cls.create, cls.finalize
async def killing_create(self):
  tmp = await create(self)
  if where == "create" and self.get_final().name == step:
    os.kill(os.getpid(), signal.SIGKILL)
  return tmp
async def killing_finalize(self):
  if where == "finalize" and self.get_final().name == step:
    os.kill(os.getpid(), signal.SIGKILL)
  return await finalize(self)
cls.create, cls.finalize = killing_create, killing_finalize
from train import ppo
sys.exit(ppo.main(sys.argv[3:]))
"""


def _run(argv):
  return subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=ROOT, timeout=900,
                        env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _steps(out):
  return [json.loads(r)["env_steps"] for r in (out / "metrics.jsonl").read_text().splitlines()]


def _rewards(out):
  rows = map(json.loads, (out / "metrics.jsonl").read_text().splitlines())
  return {r["epoch"]: r["train/reward_per_step"] for r in rows}


@pytest.mark.slow
def test_kill_during_checkpoint_write_resumes_from_the_last_complete(tmp_path):
  """Checkpoints every 2 epochs of 5 (the last one written at the end, off that rhythm): killed in the commit of
  checkpoint 4, resumed from 2 and killed again in the final checkpoint's write, resumed from 4 and finished."""
  out = tmp_path / "run"
  ckpt = out / "checkpoints"
  # Killed at the commit of checkpoint 4: its files are written, its folder is still the temporary one.
  r = _run(["-c", KILLER, "4", "finalize", *TINY, "--ckpt-every", "2", "--out", str(out)])
  assert r.returncode == -signal.SIGKILL, r.stderr[-3000:]
  assert sorted(p.name for p in ckpt.iterdir()) == ["2", "4.orbax-checkpoint-tmp"]
  assert _steps(out) == [64, 128, 192, 256]  # epochs 3 and 4 were logged before checkpoint 4
  killed = _rewards(out)

  # Resumed from checkpoint 2; killed as soon as the temporary folder of the final checkpoint (5) exists.
  r = _run(["-c", KILLER, "5", "create", "--resume", "--out", str(out), "--no-progress"])
  assert r.returncode == -signal.SIGKILL, r.stdout[-2000:] + r.stderr[-3000:]
  assert f"resumed {out} at 128 env steps (epoch 2)" in r.stdout, r.stdout[-2000:]
  assert sorted(p.name for p in ckpt.iterdir()) == ["2", "4", "5.orbax-checkpoint-tmp"]
  assert _steps(out) == [64, 128, 192, 256, 320]
  again = _rewards(out)
  for epoch in (3, 4):  # the same epochs again: an exact continuation
    assert again[epoch] == pytest.approx(killed[epoch], rel=1e-5)

  # The plain CLI resumes from checkpoint 4 and finishes; the temporary folders are gone.
  r = _run(["-m", "train.ppo", "--resume", "--out", str(out), "--no-progress"])
  assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-3000:]
  assert "at 256 env steps (epoch 4)" in r.stdout and "done: 320 env steps" in r.stdout, r.stdout[-2000:]
  assert sorted(p.name for p in ckpt.iterdir()) == ["2", "4", "5"]
  assert _steps(out) == [64, 128, 192, 256, 320] and _rewards(out)[5] == pytest.approx(again[5], rel=1e-5)
  cfg = json.loads((out / "config.json").read_text())
  assert cfg["env_steps"] == 320 and cfg["run"]["out"] == str(out)


def test_compare_lateral_turning_and_stance_summaries():
  """eval.compare's numbers beyond the forward task: lateral tracking reads v_y = -L_x^offset / (m z_H) from L_x,
  which alternates about the offset at the switches; turning reads the slope of the heading; the survival per
  initial stance counts the episodes that began on the right foot (stance +1) and on the left (-1)."""
  from eval import episode_stats

  mzh, main, vy, n_t = 20.0, 3.0, 0.3, 8
  t = np.tile(np.arange(n_t, dtype=float), (2, 1))
  lx = -mzh * vy + main * (-1.0) ** np.arange(n_t)  # offset -m z_H v_y, +-main about it
  rec = dict(r=np.ones((2, n_t)), alive=np.ones((2, n_t), bool), switch=np.ones((2, n_t), bool),
             lx=np.tile(lx, (2, 1)), ly=np.zeros((2, n_t)), yaw=0.5 * t, t=t)
  draws = dict(t_on=np.array([-1.0, -1.0]))  # tracked from t = 0
  lateral = np.array([[0.0, vy, 0.0], [0.0, -vy, 0.0]], np.float32)
  np.testing.assert_allclose(episode_stats.episode_metrics(rec, draws, lateral, 1, mzh)[2], [0.0, 2 * vy], atol=1e-6)
  turning = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.0]], np.float32)
  np.testing.assert_allclose(episode_stats.episode_metrics(rec, draws, turning, 2, mzh)[2], [0.0, 0.5], atol=1e-6)
  surv = np.array([True, True, False, True])
  out = episode_stats.summary(np.ones(4), surv, np.zeros(4), np.array([1.0, 1.0, -1.0, -1.0]), 200,
                         np.random.default_rng(0))
  assert (out["survival"], out["survival_right_stance"], out["survival_left_stance"]) == (0.75, 1.0, 0.5)


def test_a_torn_metrics_line_keeps_the_rows_before_it(tmp_path, capsys):
  """A metrics.jsonl whose last line was cut mid-write (power loss, full disk) resumes with the rows before it."""
  from train import run_folder

  rows = [{"env_steps": 64 * k, "train/reward_per_step": 0.1} for k in (1, 2, 3)]
  text = "".join(json.dumps(r) + "\n" for r in rows)
  (tmp_path / "metrics.jsonl").write_text(text + '{"env_steps": 256, "train/rew')
  assert run_folder.load_history(tmp_path, upto_steps=128) == rows[:2]
  assert "unreadable line after 3 rows" in capsys.readouterr().err
  assert (tmp_path / "metrics.jsonl").read_text() == text[:text.index('{"env_steps": 192')]
