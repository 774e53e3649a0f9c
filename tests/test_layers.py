"""The import graph points down (README, "Layout"): read with `ast` from the source, no module is imported.

Packages: `mjx_draco/` (the library) <- `train/` <- `eval/`, and `tools/` beside eval; nothing imports `tests/`.
Inside mjx_draco every module sits on a floor and imports only from lower floors, so the library is a DAG.
Every import counts, also one inside a function (a lazy import is still a dependency).
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("mjx_draco", "train", "eval", "tools")
# What each package must not import.
FORBIDDEN = {
    "mjx_draco": {"train", "eval", "tools", "tests"},
    "train": {"eval", "tools", "tests"},
    "eval": {"tools", "tests"},
    "tools": {"tests"},
}
# The floors of mjx_draco, bottom up: a module imports only modules of lower floors.
FLOORS = (
    {"__init__", "compat", "config", "geometry", "tasks"},  # no mjx_draco imports
    {"alip", "qp", "robot"},  # models and solvers on geometry
    {"mpc", "rewards", "swing", "wbc"},  # the controller's stages; the reward terms
    {"controller", "draws", "residual"},  # FSM, plan and tick around the stages; the env's episode draws and actions
    {"env"},  # the RL environment around the controller
    {"policy"},  # the residual policy: networks, files, and its rollout in an env
)
# Known upward imports, kept visible until their modules are changed: {module file: {imported module: the fix}}.
# Remove an entry when its import goes; a new upward import anywhere else fails.
KNOWN: dict = {}
SYS_PATH_EDITS = {"insert", "append", "extend", "remove", "pop", "clear", "__setitem__", "__delitem__"}


def _modules() -> dict:
  """{dotted module name: source path} of every module of PACKAGES (a package's __init__ is the package)."""
  out = {}
  for pkg in PACKAGES:
    for path in sorted((ROOT / pkg).rglob("*.py")):
      parts = path.relative_to(ROOT).with_suffix("").parts
      out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
  return out


MODULES = _modules()
TEST_MODULES = {p.stem for p in (ROOT / "tests").glob("*.py")}


def _resolve(name: str) -> str:
  """The module a dotted import name refers to, as far as it is one of ours (a test file's bare name, as imported
  through an edited sys.path, is `tests.<name>`); other names are returned as they are."""
  if name.split(".")[0] in TEST_MODULES:
    return "tests." + name
  return name


def _is_module(name: str) -> bool:
  """`name` (dotted) is a module or package of this repository."""
  path = ROOT.joinpath(*name.split("."))
  return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imports_of(path: pathlib.Path) -> set:
  """Dotted names of every module the file `path` imports (anywhere in it), plus "sys.path" if it edits sys.path."""
  return imports_in(path.read_text(), path.relative_to(ROOT).with_suffix("").parts[:-1])


def imports_in(source: str, package: tuple) -> set:
  """`imports_of` for the source of a module in `package` (its parts: where relative imports start from)."""
  tree = ast.parse(source)
  out = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      out |= {_resolve(a.name) for a in node.names}
    elif isinstance(node, ast.ImportFrom):
      start = package[:len(package) - node.level + 1] if node.level else ()
      base = ".".join(start + ((node.module,) if node.module else ()))
      for a in node.names:  # `from pkg import name`: the submodule pkg.name where there is one, else pkg
        sub = f"{base}.{a.name}" if base else a.name
        out.add(_resolve(sub if _is_module(sub) else base))
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in SYS_PATH_EDITS:
      target = node.func.value
      if isinstance(target, ast.Attribute) and target.attr == "path" and getattr(target.value, "id", "") == "sys":
        out.add("sys.path")
    elif isinstance(node, (ast.Assign, ast.AugAssign)):
      for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
        seen = ast.unparse(target)
        if seen == "sys.path" or seen.startswith("sys.path["):
          out.add("sys.path")
  return out


def _file(module: str) -> str:
  return str(MODULES[module].relative_to(ROOT))


def _unknown(module: str, bad: set) -> list:
  """The violations of `module` that KNOWN does not list."""
  return sorted(bad - set(KNOWN.get(_file(module), {})))


@pytest.mark.parametrize("module", sorted(MODULES))
def test_packages_import_only_downwards(module):
  """mjx_draco imports no train/eval/tools/tests, train no eval/tools/tests, eval and tools no tests, eval no
  tools; no module edits sys.path."""
  forbidden = FORBIDDEN[module.split(".")[0]]
  bad = {m for m in imports_of(MODULES[module]) if m.split(".")[0] in forbidden or m == "sys.path"}
  assert not _unknown(module, bad), f"{_file(module)} imports {_unknown(module, bad)} (layers: README, 'Layout')"


def _library_graph() -> dict:
  """{mjx_draco module: set of the mjx_draco modules it imports}, short names."""
  graph = {}
  for module, path in MODULES.items():
    if module == "mjx_draco" or module.startswith("mjx_draco."):
      name = module.split(".", 1)[1] if "." in module else "__init__"
      graph[name] = {m.split(".")[1] for m in imports_of(path) if m.startswith("mjx_draco.")}
  return graph


def test_every_library_module_has_a_floor():
  placed = set().union(*FLOORS)
  missing = sorted(set(_library_graph()) - placed)
  assert not missing, f"mjx_draco module(s) {missing} are on no floor: add them to FLOORS"


def test_library_modules_import_only_lower_floors():
  floor = {name: i for i, names in enumerate(FLOORS) for name in names}
  upward = [f"{m} (floor {floor[m]}) imports {d} (floor {floor[d]})" for m, deps in sorted(_library_graph().items())
            if m in floor for d in sorted(deps) if d in floor and floor[d] >= floor[m]]
  assert not upward, "; ".join(upward)


def find_cycle(graph: dict) -> list:
  """One cycle of `graph` ({node: set of nodes}) as a list of nodes, [] if it is a DAG."""
  state, stack = {}, []

  def visit(node):
    state[node] = "open"
    stack.append(node)
    for nxt in sorted(graph.get(node, ())):
      if state.get(nxt) == "open":
        return stack[stack.index(nxt):] + [nxt]
      if nxt not in state:
        found = visit(nxt)
        if found:
          return found
    state[node] = "done"
    stack.pop()
    return []

  for node in sorted(graph):
    if node not in state:
      found = visit(node)
      if found:
        return found
  return []


def test_library_has_no_circular_imports():
  cycle = find_cycle(_library_graph())
  assert not cycle, f"circular import in mjx_draco: {' -> '.join(cycle)}"


def test_the_checks_see_what_they_check():
  """The parser finds each kind of import and sys.path edit, and the cycle finder finds a cycle."""
  assert {"mjx_draco.geometry", "mjx_draco.qp"} <= imports_of(MODULES["mjx_draco.mpc"])
  assert "mjx_draco.env" in imports_of(MODULES["mjx_draco.policy"])  # an import inside a function counts
  assert "mjx_draco.geometry" in imports_of(MODULES["mjx_draco.swing"])  # from mjx_draco.geometry import name
  source = ("import sys\nsys.path.insert(0, 'x')\nfrom . import env\nfrom .. import train\nimport conftest\n"
            "from tests.test_wbc import refs\n")
  assert imports_in(source, ("mjx_draco",)) == {"sys", "sys.path", "mjx_draco.env", "train", "tests.conftest",
                                                "tests.test_wbc"}
  assert "sys.path" in imports_in("import sys\nsys.path = ['x']\n", ("eval",))
  assert "sys.path" in imports_in("import sys\nsys.path[0] = 'x'\n", ("eval",))
  assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
  assert find_cycle({"a": {"b"}, "b": set()}) == []
