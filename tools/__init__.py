"""Studies behind figures of docs/PERF.md and the README, one command each: `python -m tools.NAME --help`.

  tools.train_dist_eval   a policy against the zero residual on the training distribution itself
  tools.explore_noise     what zero-mean exploration noise alone costs the MPC (survival, return)
  tools.seg1_stress       cold-start WBC stress errors of a few WbcConfig settings (seg1, rho, ticks)
  tools.wbc_pert_stats    cold-start WBC solves from random perturbed states: share unconverged
  tools.wbc_push_stats    WBC solve statistics while the torso is pushed
  tools.learning_curves   learning curves of several recipes (mean and range over seeds) against steps and wall time
  tools.residual_laws     scripted footstep residuals (speed feedback) through eval.compare's held-out evaluation
  tools.step_timing       the MJX robot's step period and the ALIP prediction's lag against the model's T_s
  tools.mutate            mutation check: random small bugs in the code behind reported numbers, kill rate, survivors

Every tool checks its arguments before it builds a model or compiles anything, so `--help` and a bad input answer
in a few seconds (the imports); an input error is one line on stderr with exit status 2. Results go to `--out`.
"""

import argparse
import dataclasses
import json
import pathlib
import textwrap

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)

from eval import reference
from eval.bench import variants
from mjx_draco import wbc


class Parser(argparse.ArgumentParser):
  """argparse with one-line errors: `python -m tools.NAME: error: MESSAGE`, without the usage block."""
  def error(self, message):
    self.exit(2, f"{self.prog}: error: {message}\n")


def parser(name: str, description: str, example: str) -> Parser:
  """The parser of tools.NAME: the description as one paragraph and an example command in --help."""
  return Parser(prog=f"python -m tools.{name}", description=textwrap.fill(" ".join(description.split()), 100),
                epilog=f"example:\n  {example}", formatter_class=argparse.RawDescriptionHelpFormatter)


def positive_int(text: str) -> int:
  """argparse type: an integer >= 1."""
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected an integer >= 1, got '{text}'") from None
  if value < 1:
    raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
  return value


def positive_float(text: str) -> float:
  """argparse type: a finite number > 0."""
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number > 0, got '{text}'") from None
  if not 0.0 < value < float("inf"):
    raise argparse.ArgumentTypeError(f"expected a number > 0, got {value}")
  return value


def float_list(text: str) -> list[float]:
  """argparse type: '0,0.3,0.6' -> [0.0, 0.3, 0.6], each finite and >= 0."""
  try:
    values = [float(tok) for tok in text.split(",") if tok.strip()]
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected comma-separated numbers >= 0 (e.g. 0,0.3,0.6), got '{text}'") from None
  if not values or any(not 0.0 <= v < float("inf") for v in values):
    raise argparse.ArgumentTypeError(f"expected comma-separated numbers >= 0 (e.g. 0,0.3,0.6), got '{text}'")
  return values


def law(text: str) -> list[float]:
  """argparse type: a scripted footstep law 'K,B[,A[,V]]' (mjx_draco.env.parse_law) -> [K, B(, A(, V))]."""
  from mjx_draco import env  # pylint: disable=import-outside-toplevel

  try:
    return env.parse_law(text)
  except ValueError as e:
    raise argparse.ArgumentTypeError(str(e)) from None


def name_list(text: str) -> list[str]:
  """argparse type: 'a,b' -> ['a', 'b'] (order kept, duplicates dropped)."""
  names = list(dict.fromkeys(tok.strip() for tok in text.split(",") if tok.strip()))
  if not names:
    raise argparse.ArgumentTypeError("expected comma-separated names, got none")
  return names


def check_out(p: Parser, flag: str, path: str, folder: bool = False) -> pathlib.Path:
  """Fail in one line, before any work, if `path` cannot be written: a file whose folder is a file, or a folder
  that is a file. Missing folders are created when the result is written."""
  target = pathlib.Path(path)
  if folder and target.exists() and not target.is_dir():
    p.error(f"{flag}: {target} is a file, not a folder")
  if not folder and target.is_dir():
    p.error(f"{flag}: {target} is a folder; give a file name")
  start = target if folder else target.parent
  for parent in (start, *start.parents):
    if parent.exists():
      if not parent.is_dir():
        p.error(f"{flag}: {parent} is not a folder")
      break
  return target


def write_json(path: pathlib.Path, result: dict) -> None:
  """Write `result` as indented JSON, creating the folder."""
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(result, indent=1) + "\n")
  print(f"wrote {path}")


def require_osqp(p: Parser) -> None:
  """Fail in one line, before any work, where osqp (the float64 references of eval.reference; the test extra) is
  missing."""
  try:
    reference.require_osqp()
  except ImportError as e:
    p.error(str(e))


def wbc_config(p: Parser, variant: str) -> wbc.WbcConfig:
  """The WbcConfig of an `eval.bench --variants` name ('default', 'default+seg1', 'seg1+it30', ...); a name that
  is not a WBC setting (plan0) or not understood is a one-line error."""
  try:
    over = variants.parse_variant(variant)
  except SystemExit as e:
    p.error(f"variant {variant!r}: {str(e).removeprefix('--variants: ')}")
  fields = {f.name for f in dataclasses.fields(wbc.WbcConfig)}
  other = sorted(set(over) - fields)
  if other:
    p.error(f"variant {variant!r} sets {', '.join(other)}, which is not a WbcConfig field")
  return dataclasses.replace(wbc.WbcConfig(), **over)
