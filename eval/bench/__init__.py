"""Throughput of the DRACO 3 stack in MJX, per stage and batch size: `python -m eval.bench --help`.

  cli        the command line: arguments (one-line errors), the run over stages x batches x variants, the JSON
  variants   the WBC variant language (--variants default+seg1+plan0) and Setup, the model and controller of one
  stages     the timed function of each stage (physics, physics_split, wbc, full, mpc, env_high, env_low, ppo)
  timing     the one timing harness (lower + compile, warm-up, timed calls, median), also used by eval.bench_qp
  accuracy   WBC accuracy on the device against float64 OSQP references (--accuracy, --dump-problems, closed loop)
  profile    device-kernel time per named scope from a jax.profiler trace (--profile)
  report     the summary tables, the /physics ratios, the JSON metadata and file
"""

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

from eval.bench.cli import main, parse_args  # noqa: F401  (the package's API: python -m eval.bench, tests/test_cli.py)
