"""Mutation check of the code that produces reported numbers: small random bugs, and whether the tests catch them.

Every mutant is one small change of the kind a developer makes, at one place of one target function (TARGETS:
eval.compare's and eval.recipes' statistics, the policy's inference, the env's observation, reward and termination,
the trainer's probes and noise, the run folder's checkpoint restore and the SHAC update), by an operator of
OPERATORS: a comparison flipped, an integer constant or a slice bound off by one, a float constant halved or
doubled, an arithmetic operator swapped, a boolean or bitwise condition dropped or its and/or swapped, a negation
dropped, two arguments of a call swapped, min/max-like functions exchanged. All the mutants of the targets are
listed and --n of them drawn at random (--seed); each is written into its file, the tests that cover that file
(TESTS) are run on it with pytest -x, and the file is restored (also on an error or Ctrl-C; the script checks at
the end that every target is byte for byte what it was). A mutant is killed when the tests fail (or fail to
import it); one whose tests run past --timeout is reported as a timeout and counted as killed, which the summary
says. With --fast only the fast tier runs (-m "not slow"); else the fast tier first and, for a mutant it leaves
alive, the slow tests of the same files (the full suite's verdict, without running the fast tests twice). The
output: each mutant's verdict, the kill rates (fast tier and, without --fast, full) and every survivor with its
file:line, operator and diff.
"""

import ast
import dataclasses
import difflib
import hashlib
import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

from tools import parser

ROOT = pathlib.Path(__file__).resolve().parent.parent

# file -> the functions (Class.method for methods) whose code is mutated
TARGETS = {
    "eval/episode_stats.py": ("bootstrap_ci", "pooled_ci", "seed_t_ci", "frontier", "episode_metrics", "tracking_rms",
                              "summary"),
    "eval/compare.py": ("parse_commands", "policy_paths", "cross_task_error", "policy_names", "_name"),
    "eval/select.py": ("best_index", "members", "snapshots", "steps_of", "apply"),
    "eval/steps.py": ("step_response", "summarize"),
    "eval/terms.py": ("variants", "summarize"),
    "eval/efficiency.py": ("wall_at", "curve"),
    "eval/recipes.py": ("recipe_ci", "combine"),
    "mjx_draco/policy.py": ("NumpyPolicy.__init__", "NumpyPolicy.__call__", "NumpyPolicy.jax_params",
                            "NumpyPolicy.check_env", "jax_apply", "load_policy", "export_npz", "_flat"),
    # mjx_draco/env.py's measure and step: slow tests only (MJX compiles)
    "mjx_draco/env.py": ("fallen", "push_xfrc", "DracoEnv.observation", "DracoEnv.reward_terms", "DracoEnv.terminated",
                         "DracoEnv.residual", "DracoEnv.penalized_residual"),
    "mjx_draco/residual.py": ("component_mask", "law_params", "law_action"),
    "train/trainer.py": ("PPOLearner._reset_all", "PPOLearner._update", "PPOLearner._actor_step",
                         "PPOLearner._epoch_fn", "NonFiniteGuard.step", "_strip_weak_type"),
    "train/runner.py": ("epoch_metrics",),
    "train/envs.py": ("stagger_reset",),
    "train/run_folder.py": ("restore_checkpoint", "_flat_env", "_unflat_env", "checkpoint_due", "env_steps",
                            "load_history", "stack", "member"),
    "mjx_draco/robot.py": ("shared_leaf", "map_envs", "data_where", "data_take", "_warp_shared_fields"),
    "train/shac.py": ("td_lambda", "SHACLearner._learn"),
    "eval/bench/backends.py": ("Robot.eq_residual", "Robot.tau_np", "contacts", "compare"),
    "eval/bench/backends_report.py": ("headline", "markdown"),
    "eval/bench/hlo.py": ("op_count", "lowered_size", "parse_args"),
}
# file -> the test files that cover it
TESTS = {
    "eval/episode_stats.py": ("tests/test_stats.py", "tests/test_select.py", "tests/test_cli.py",
                              "tests/test_train.py"),
    "eval/compare.py": ("tests/test_stats.py", "tests/test_select.py", "tests/test_cli.py", "tests/test_train.py"),
    "eval/select.py": ("tests/test_select.py",),
    "eval/steps.py": ("tests/test_steps.py",),
    "eval/terms.py": ("tests/test_select.py",),
    "eval/efficiency.py": ("tests/test_select.py",),
    "eval/recipes.py": ("tests/test_stats.py", "tests/test_train.py"),
    "mjx_draco/policy.py": ("tests/test_policy.py", "tests/test_cli.py"),
    "mjx_draco/env.py": ("tests/test_env.py",),
    "mjx_draco/residual.py": ("tests/test_env.py",),
    "train/trainer.py": ("tests/test_train.py",),
    "train/runner.py": ("tests/test_train.py",),
    "train/envs.py": ("tests/test_train.py",),
    "train/run_folder.py": ("tests/test_train.py", "tests/test_warp.py"),
    "mjx_draco/robot.py": ("tests/test_warp.py",),
    "train/shac.py": ("tests/test_apg.py",),
    "eval/bench/backends.py": ("tests/test_backends.py",),
    "eval/bench/backends_report.py": ("tests/test_backends.py",),
    "eval/bench/hlo.py": ("tests/test_hlo.py",),
}

_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
        ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_CMP_REVERSE = {ast.Lt: ast.Gt, ast.Gt: ast.Lt, ast.LtE: ast.GtE, ast.GtE: ast.LtE}
_ARITH = {ast.Add: (ast.Sub,), ast.Sub: (ast.Add,), ast.Mult: (ast.Div, ast.Add), ast.Div: (ast.Mult,),
          ast.FloorDiv: (ast.Div, ast.Mult), ast.Mod: (ast.FloorDiv,), ast.Pow: (ast.Mult,)}
_SWAP_NAMES = {"min": "max", "max": "min", "minimum": "maximum", "maximum": "minimum", "any": "all", "all": "any",
               "argmin": "argmax", "argmax": "argmin", "floor": "ceil", "ceil": "floor", "nanmin": "nanmax",
               "nanmax": "nanmin"}
OPERATORS = ("comparison", "int_constant", "float_constant", "arithmetic", "condition", "negation", "arguments",
             "slice_bound", "function")


@dataclasses.dataclass
class Mutant:
  file: str
  line: int
  operator: str
  start: tuple  # (line, col) of the replaced source segment (1-based line, 0-based col)
  end: tuple
  old: str
  new: str
  note: str = ""  # why a survivor is likely an equivalent mutant (no behaviour a test could pin changed)

  def apply(self, src: str) -> str:
    lines = src.splitlines(keepends=True)
    offs = [0]
    for ln in lines:
      offs.append(offs[-1] + len(ln))
    a = offs[self.start[0] - 1] + _byte_col(lines[self.start[0] - 1], self.start[1])
    b = offs[self.end[0] - 1] + _byte_col(lines[self.end[0] - 1], self.end[1])
    assert src[a:b] == self.old, (self, src[a:b])
    return src[:a] + self.new + src[b:]

  def diff(self, src: str) -> str:
    out = difflib.unified_diff(src.splitlines(), self.apply(src).splitlines(), self.file, self.file, n=0,
                               lineterm="")
    return "\n".join(ln for ln in out if not ln.startswith(("---", "+++", "@@")))


def _byte_col(line: str, col: int) -> int:
  """ast's col_offset counts UTF-8 bytes; the index into the str."""
  return len(line.encode()[:col].decode(errors="ignore"))


def _segment(node, text):
  return (node.lineno, node.col_offset), (node.end_lineno, node.end_col_offset), text


class _Source:
  """A file's text with `segment(node)`, ast.get_source_segment without splitting the file at every call."""

  def __init__(self, text: str):
    self.lines = text.splitlines(keepends=True)

  def segment(self, node):
    if getattr(node, "end_lineno", None) is None:
      return None
    first, last = self.lines[node.lineno - 1].encode(), self.lines[node.end_lineno - 1].encode()
    if node.lineno == node.end_lineno:
      return first[node.col_offset:node.end_col_offset].decode()
    mid = "".join(self.lines[node.lineno:node.end_lineno - 1])
    return first[node.col_offset:].decode() + mid + last[:node.end_col_offset].decode()


def _mutations(node, src):
  """(operator, start, end, old text, new text) of every mutant of one AST node (src: its file's _Source)."""
  seg = src.segment(node)
  if seg is None:
    return
  def repl(new_node, op):
    new = ast.unparse(new_node)
    if new != seg:
      yield (op, *_segment(node, seg), new)

  if isinstance(node, ast.Compare) and len(node.ops) == 1:
    op = type(node.ops[0])
    if op in _CMP:
      yield from repl(ast.Compare(node.left, [_CMP[op]()], node.comparators), "comparison")
    if op in _CMP_REVERSE:
      yield from repl(ast.Compare(node.left, [_CMP_REVERSE[op]()], node.comparators), "comparison")
  elif isinstance(node, ast.Constant) and type(node.value) is int:
    for d in (1, -1):
      yield ("int_constant", *_segment(node, seg), str(node.value + d))
  elif isinstance(node, ast.Constant) and type(node.value) is float:
    v = node.value
    for new in ((1.0,) if v == 0.0 else (v * 0.5, v * 2.0)):
      yield ("float_constant", *_segment(node, seg), repr(new))
  elif isinstance(node, ast.BinOp):
    op = type(node.op)
    for alt in _ARITH.get(op, ()):
      yield from repl(ast.BinOp(node.left, alt(), node.right), "arithmetic")
    if op in (ast.BitAnd, ast.BitOr):  # jnp's boolean and / or
      yield from repl(ast.BinOp(node.left, (ast.BitOr if op is ast.BitAnd else ast.BitAnd)(), node.right),
                      "condition")
      for keep in (node.left, node.right):
        yield ("condition", *_segment(node, seg), "(" + ast.unparse(keep) + ")")
  elif isinstance(node, ast.BoolOp):
    yield from repl(ast.BoolOp((ast.Or if isinstance(node.op, ast.And) else ast.And)(), node.values), "condition")
    for i in range(len(node.values)):
      rest = node.values[:i] + node.values[i + 1:]
      keep = rest[0] if len(rest) == 1 else ast.BoolOp(node.op, rest)
      yield ("condition", *_segment(node, seg), "(" + ast.unparse(keep) + ")")
  elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.Invert, ast.USub)):
    yield ("negation", *_segment(node, seg), "(" + ast.unparse(node.operand) + ")")
  elif isinstance(node, ast.Call):
    args = node.args
    for i in range(len(args) - 1):
      if isinstance(args[i], ast.Starred) or isinstance(args[i + 1], ast.Starred):
        continue
      swapped = args[:i] + [args[i + 1], args[i]] + args[i + 2:]
      yield from repl(ast.Call(node.func, swapped, node.keywords), "arguments")
  elif isinstance(node, ast.Slice):
    for bound in (node.lower, node.upper):
      if bound is not None and not isinstance(bound, ast.Constant):  # constants: int_constant's
        b_seg = src.segment(bound)
        for d in ("+ 1", "- 1"):
          yield ("slice_bound", *_segment(bound, b_seg), f"({b_seg} {d})")
  elif isinstance(node, (ast.Attribute, ast.Name)) and isinstance(getattr(node, "ctx", None), ast.Load):
    name = node.attr if isinstance(node, ast.Attribute) else node.id
    if name in _SWAP_NAMES:
      new = ast.Attribute(node.value, _SWAP_NAMES[name], ast.Load()) if isinstance(node, ast.Attribute) else \
          ast.Name(_SWAP_NAMES[name], ast.Load())
      yield from repl(new, "function")


def _functions(tree, names):
  """The FunctionDef nodes of `names` (Class.method for methods)."""
  found = {}
  for top in tree.body:
    if isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef)):
      found[top.name] = top
    elif isinstance(top, ast.ClassDef):
      for sub in top.body:
        if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)):
          found[f"{top.name}.{sub.name}"] = sub
  missing = [n for n in names if n not in found]
  if missing:
    raise ValueError(f"target function(s) not found: {', '.join(missing)}")
  return [found[n] for n in names]


def _skipped(fn):
  """Nodes whose mutants are no bugs of the computation: docstrings, f-strings, default values and annotations."""
  skip = set()
  body = fn.body
  if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
    skip.add(id(body[0].value))
  for n in ast.walk(fn):
    if isinstance(n, ast.JoinedStr):
      skip.update(id(x) for x in ast.walk(n))
    if isinstance(n, (ast.FunctionDef, ast.Lambda, ast.AsyncFunctionDef)):
      for d in n.args.defaults + [x for x in n.args.kw_defaults if x is not None]:
        skip.update(id(x) for x in ast.walk(d))
    if isinstance(n, ast.arg) and n.annotation is not None:
      skip.update(id(x) for x in ast.walk(n.annotation))
    if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.returns is not None:
      skip.update(id(x) for x in ast.walk(n.returns))
  return skip


def _note(node, parent) -> str:
  """A hint for the survivors' list: a mutant of a PRNG salt or of a float epsilon is likely equivalent."""
  if isinstance(node, ast.Constant) and isinstance(parent, ast.Call):
    name = getattr(parent.func, "attr", getattr(parent.func, "id", ""))
    if name in ("fold_in", "PRNGKey", "key") and node in parent.args[1:] + parent.args[:int(name != "fold_in")]:
      return "likely equivalent: another salt of a random stream"
  if isinstance(node, ast.Constant) and type(node.value) is float and 0.0 < abs(node.value) <= 1e-4:
    return "likely equivalent: a guard epsilon"
  return ""


def all_mutants(files=None) -> list:
  out = []
  for f, names in TARGETS.items():
    if files and f not in files:
      continue
    src = (ROOT / f).read_text()
    tree, text = ast.parse(src), _Source(src)
    seen = set()
    for fn in _functions(tree, names):
      skip = _skipped(fn)
      parent = {id(c): n for n in ast.walk(fn) for c in ast.iter_child_nodes(n)}
      for node in ast.walk(fn):
        if id(node) in skip:
          continue
        for op, start, end, old, new in _mutations(node, text):
          key = (start, end, new)
          if key not in seen:
            seen.add(key)
            out.append(Mutant(f, start[0], op, start, end, old, new, _note(node, parent.get(id(node)))))
  return out


def run_tests(files, marker, timeout: float, env) -> str:
  """'killed', 'survived' or 'timeout' of one pytest run of `files` (marker: a -m expression)."""
  cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", marker, *files]
  try:
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
  except subprocess.TimeoutExpired:
    return "timeout"
  if r.returncode == 5:  # no test selected by the marker: nothing to kill it
    return "survived"
  return "survived" if r.returncode == 0 else "killed"


def check(m: Mutant, fast: bool, timeout: float, env) -> dict:
  path = ROOT / m.file
  src = path.read_text()
  t0 = time.time()
  try:
    path.write_text(m.apply(src))
    verdict = dict(fast=run_tests(TESTS[m.file], "not slow", timeout, env))
    if not fast:
      verdict["full"] = verdict["fast"] if verdict["fast"] != "survived" else run_tests(TESTS[m.file], "slow",
                                                                                          timeout, env)
  finally:
    path.write_text(src)
  return dict(verdict, wall_s=round(time.time() - t0, 1))


def _digest(files):
  return {f: hashlib.sha256((ROOT / f).read_bytes()).hexdigest() for f in files}


def _rate(results, tier):
  n = len(results)
  killed = sum(r[tier] != "survived" for r in results)
  timeouts = sum(r[tier] == "timeout" for r in results)
  return killed, timeouts, n


def main(argv=None):
  p = parser("mutate", __doc__.split("\n\n")[0] + " Draws random mutants of the functions that produce reported "
             "numbers, runs the tests that cover each, restores the file, and prints the kill rate and the survivors "
             "(file:line, operator, diff).", "python -m tools.mutate --seed 1 --n 40 --fast")
  p.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
  p.add_argument("--n", type=int, default=40, help="mutants to draw (default 40)")
  p.add_argument("--fast", action="store_true", help='the fast tier only (-m "not slow"); default: also the slow tests '
                 "of the files, for the mutants the fast tier leaves alive")
  p.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run (default 600); a run past it "
                 "is a timeout, counted as killed")
  p.add_argument("--files", default=None, help=f"comma-separated target files (default all: {', '.join(TARGETS)})")
  p.add_argument("--list", action="store_true", help="only count the mutants per file and operator")
  p.add_argument("--json", default=None, help="also write the results here")
  args = p.parse_args(argv)
  files = [f for f in args.files.split(",") if f] if args.files else list(TARGETS)
  bad = [f for f in files if f not in TARGETS]
  if bad:
    p.error(f"--files: not a target: {', '.join(bad)}; targets: {', '.join(TARGETS)}")
  if args.n < 1 or args.timeout <= 0:
    p.error("--n must be >= 1 and --timeout > 0")
  if args.json:
    from eval import rollout

    try:
      rollout.check_writable("--json", args.json)
    except SystemExit as e:
      p.error(str(e))
  mutants = all_mutants(files)
  if args.list:
    counts = {}
    for m in mutants:
      counts.setdefault(m.file, {}).setdefault(m.operator, 0)
      counts[m.file][m.operator] += 1
    for f, c in counts.items():
      print(f"{f}: {sum(c.values())} mutants ({', '.join(f'{k} {v}' for k, v in sorted(c.items()))})")
    return 0
  draw = random.Random(args.seed).sample(mutants, min(args.n, len(mutants)))
  draw.sort(key=lambda m: (m.file, m.line))
  before = _digest(files)
  env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
  print(f"{len(draw)} of {len(mutants)} mutants (seed {args.seed}), {'fast tier' if args.fast else 'full suite'}, "
        f"timeout {args.timeout:g} s per pytest run", flush=True)
  results = []

  def stop(signum, _frame):  # SIGTERM too ends the run through the finally clauses that restore the files
    raise KeyboardInterrupt(f"signal {signum}")

  signal.signal(signal.SIGTERM, stop)
  try:
    for i, m in enumerate(draw):
      src = (ROOT / m.file).read_text()
      res = dict(file=m.file, line=m.line, operator=m.operator, diff=m.diff(src), note=m.note,
                 **check(m, args.fast, args.timeout, env))
      results.append(res)
      verdict = res["fast"] if args.fast else f"fast {res['fast']}, full {res['full']}"
      print(f"[{i + 1}/{len(draw)}] {m.file}:{m.line} {m.operator}: {verdict} ({res['wall_s']:.0f} s)", flush=True)
  finally:
    changed = [f for f, h in _digest(files).items() if h != before[f]]
    if changed:
      print(f"ERROR: {', '.join(changed)} differ from before the run", file=sys.stderr)
  tiers = ["fast"] + ([] if args.fast else ["full"])
  print()
  for tier in tiers:
    k, t, n = _rate(results, tier)
    print(f"{'fast tier' if tier == 'fast' else 'full suite'}: {k} of {n} killed ({100.0 * k / max(n, 1):.0f} %)"
          + (f", {t} of them by a timeout" if t else ""))
  last = tiers[-1]
  survivors = [r for r in results if r[last] == "survived"]
  print(f"\nsurvivors ({'full suite' if last == 'full' else 'fast tier'}): {len(survivors)}")
  for r in survivors:
    note = f" ({r['note']})" if r["note"] else ""
    print(f"  {r['file']}:{r['line']} {r['operator']}{note}\n    " + r["diff"].replace("\n", "\n    "))
  if not args.fast:
    late = [r for r in results if r["fast"] == "survived" and r["full"] != "survived"]
    print(f"\nkilled only by the slow tests: {len(late)}")
    for r in late:
      print(f"  {r['file']}:{r['line']} {r['operator']}")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(dict(seed=args.seed, n=len(draw), total=len(mutants),
                                                       fast=args.fast, results=results), indent=1) + "\n")
  return 1 if changed else 0


if __name__ == "__main__":
  sys.exit(main())
