"""Studies the code and docs still cite, and the mutation check, one command each: `python -m tools.NAME --help`.
(The studies behind figures the docs no longer show were removed; they are in git history.)

  tools.residual_laws     scripted footstep residuals (speed feedback) through eval.compare's held-out evaluation
  tools.step_timing       the MJX robot's step period and the ALIP prediction's lag against the model's T_s
  tools.mutate            mutation check: random small bugs in the code behind reported numbers, kill rate, survivors

Every tool checks its arguments before it builds a model or compiles anything, so `--help` and a bad input answer
in a few seconds (the imports); an input error is one line on stderr with exit status 2. Results go to `--out`.
"""

import argparse
import pathlib
import textwrap

import mjx_draco.compat  # noqa: F401  (first: shims, flags, compilation cache)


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
