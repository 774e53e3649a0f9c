"""The docs state what exists: the README's budget, the commands the docs name, the files they link or cite, the
files docstrings and comments cite, and the generated results. Fast: nothing compiles; every `--help` runs in one
subprocess, so the imports are paid once."""

import json
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README] + sorted((ROOT / "docs").glob("*.md"))
README_LINES = 150
TOP = ("assets", "docs", "eval", "mjx_draco", "policies", "tests", "tools", "train", ".ci")
CODE = ("mjx_draco", "train", "eval", "tests")
# Files the code writes into its --out folders: named in docstrings, not files of the repository.
OUTPUTS = {"compare.md", "recipes.md", "laws.md", "timing.md", "table.md", "steps.md", "terms.md", "lateral.md",
           "turning.md", "pushes.md", "slopes.md"}
EXT = r"(?:py|md|json|jsonl|npz|png|xml|toml|txt)"


def _text(path):
  return path.read_text(encoding="utf-8")


def _exists(path: str) -> bool:
  """A repository path, a glob of one, or the installed location of assets/ (mjx_draco/assets/, pyproject)."""
  path = re.sub(r"^mjx_draco/assets/", "assets/", path.rstrip("/"))
  if any(c in path for c in "*?["):
    return any(ROOT.glob(path))
  return (ROOT / path).exists()


def test_readme_within_budget_and_undated():
  text = _text(README)
  assert len(text.splitlines()) <= README_LINES, f"README.md has {len(text.splitlines())} lines (budget {README_LINES})"
  outside = re.sub(r"<!-- results:begin -->.*<!-- results:end -->", "", text, flags=re.S)
  dates = re.findall(r"\b20\d\d-\d\d-\d\d\b", outside)
  assert not dates, f"README.md is dated outside its results table: {dates}"


def test_readme_keeps_the_ci_test_line():
  """.ci/run runs the first README line that starts with this command."""
  lines = [ln.strip() for ln in _text(README).splitlines() if re.match(r'^\s*pip install -e "\.\[test\]"', ln)]
  assert lines and lines[0] == 'pip install -e ".[test]" && ruff check . && python -m pytest -q -n 2 --dist loadfile'


def _modules() -> dict:
  """{module: the docs naming it} for every `python -m MODULE` in the README and docs/*.md."""
  out = {}
  for doc in DOCS:
    for mod in re.findall(r"python -m ([A-Za-z_][\w.]*\w)", _text(doc)):
      out.setdefault(mod, set()).add(doc.relative_to(ROOT).as_posix())
  return out


_HELP = """
import contextlib, io, json, runpy, sys, importlib.util
out = {}
for mod in sys.argv[1:]:
  if importlib.util.find_spec(mod) is None:
    out[mod] = "no such module"
    continue
  sys.argv = [mod, "--help"]
  buf = io.StringIO()
  try:
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
      runpy.run_module(mod, run_name="__main__", alter_sys=True)
    out[mod] = "returned without exiting"
  except SystemExit as e:
    out[mod] = 0 if e.code in (0, None) else f"exit {e.code}: {buf.getvalue()[-300:]}"
  except Exception as e:  # noqa: BLE001  (report any failure of the command, not only a bad exit)
    out[mod] = f"{type(e).__name__}: {e}"
print(json.dumps(out))
"""


def test_every_named_command_has_help():
  mods = _modules()
  assert {"train.ppo", "eval.compare", "eval.results"} <= set(mods)
  env = dict(__import__("os").environ, JAX_PLATFORMS="cpu", PYTHONWARNINGS="ignore")
  res = subprocess.run([sys.executable, "-c", _HELP, *sorted(mods)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
  assert res.returncode == 0, res.stderr[-2000:]
  got = json.loads(res.stdout.strip().splitlines()[-1])
  bad = {m: (got[m], sorted(mods[m])) for m in mods if got.get(m) != 0}
  assert not bad, f"`python -m MODULE --help` fails for: {bad}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_links_and_cited_paths_exist(doc):
  text = _text(doc)
  missing = []
  for target in re.findall(r"\]\(([^)\s]+)\)", text):  # [text](target) and ![alt](target)
    if re.match(r"^(https?|mailto):", target) or target.startswith("#"):
      continue
    path = (doc.parent / target.split("#")[0]).resolve()
    if not path.exists():
      missing.append(target)
  for span in re.findall(r"`([^`\n]+)`", text):  # repository paths in inline code
    for word in span.split():
      word = word.strip("'\"(),;").split("=")[-1].split("::")[0]
      if word.split("/")[0] in TOP and "/" in word and not re.search(r"[<{…]", word) and not _exists(word):
        missing.append(word)
  assert not missing, f"{doc.relative_to(ROOT)} cites what does not exist: {sorted(set(missing))}"


def test_code_cites_only_files_that_exist():
  """Docstrings and comments of the library, training, evaluation and tests name files of the repository."""
  names = {p.name for p in ROOT.rglob("*.md") if ".git" not in p.parts}
  bad = []
  for pkg in CODE:
    for path in sorted((ROOT / pkg).rglob("*.py")):
      text = _text(path)
      rel = path.relative_to(ROOT).as_posix()
      for cited in re.findall(rf"(?<![\w./~-])((?:{'|'.join(TOP)})/[\w./-]*\.{EXT})\b", text):
        if not _exists(cited):
          bad.append(f"{rel}: {cited}")
      for md in re.findall(r"(?<![\w./-])([\w-]+\.md)\b", text):
        if md not in names and md not in OUTPUTS:
          bad.append(f"{rel}: {md}")
  assert not bad, "cited files that are not in the repository: " + "; ".join(sorted(set(bad)))


def test_results_are_generated_from_the_manifest():
  """docs/RESULTS.md and the README's table are what `python -m eval.results` makes of the kept files."""
  from eval import results

  assert results.main(["--check"]) == 0, "run python -m eval.results"
