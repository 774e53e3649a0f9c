"""eval.bench.hlo: the operation counter on programs whose size is known, and its command line (no MJX)."""

import jax
import jax.numpy as jnp
import pytest

from eval.bench import hlo


def _ops(fn, *args):
  return hlo.lowered_size(fn, *args)[0]["ops"]


def test_op_count_counts_each_operation_once():
  x = jnp.ones(3)
  assert _ops(lambda x: jnp.sin(x), x) == 1
  assert _ops(lambda x: jnp.cos(jnp.sin(x)), x) == 2
  assert _ops(lambda x: jnp.cos(jnp.sin(x)) * x, x) == 3


def test_a_loop_body_counts_once_and_a_python_loop_per_iteration():
  x = jnp.ones(3)

  def looped(n):
    return lambda x: jax.lax.fori_loop(0, n, lambda i, y: jnp.sin(y), x)

  def unrolled(n):
    def f(x):
      for _ in range(n):
        x = jnp.sin(x)
      return x
    return f

  assert _ops(looped(3), x) == _ops(looped(30), x)  # the same program whatever the trip count
  assert _ops(unrolled(30), x) - _ops(unrolled(3), x) == 27  # one sine per Python iteration
  assert _ops(looped(30), x) < _ops(unrolled(30), x)


def test_lowered_size_reports_the_module_text():
  rec, lo = hlo.lowered_size(lambda x: jnp.sin(x) * 2.0, jnp.ones((4, 5)))
  assert rec["text_kb"] == round(len(lo.as_text()) / 1000.0, 1) and rec["text_kb"] > 0.1
  assert lo.compile()(jnp.zeros((4, 5))).shape == (4, 5)  # the lowered object is the program itself


def test_hlo_arguments():
  a = hlo.parse_args(["--envs", "1", "--pieces", "tick,plan"])
  assert (a.envs, a.piece_list) == (1, ["tick", "plan"])
  assert hlo.parse_args([]).piece_list == list(hlo.PIECES)


def test_hlo_rejects_bad_arguments():
  for argv, msg in ((["--pieces", "tick,wbc"], "--pieces: choose from"), (["--envs", "0"], "--envs must be >= 1"),
                    (["--pieces", ","], "--pieces: choose from")):
    with pytest.raises(SystemExit, match=msg):
      hlo.parse_args(argv)


def test_hlo_physics_is_the_envs():
  assert hlo.parse_args([]).physics == "jax" and hlo.parse_args(["--physics", "warp"]).physics == "warp"
  with pytest.raises(SystemExit, match="flat floors only"):  # the env's own refusal, in one line
    hlo.main(["--physics", "warp", "--task", "slope"])
