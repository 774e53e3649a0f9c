"""One way to override a configuration: frozen dataclasses changed by nested dicts of the fields that differ.

A run, an exported policy and a command line all speak the same format: {"field": value, "sub_cfg": {...}}
with plain JSON values (tuples as lists). Three functions make and use it:

  diff(cfg, default)        the fields of cfg that differ from default's (what a run records)
  apply(default, over)      default with over applied (what an evaluation rebuilds)
  parse(items, default)     NAME=VALUE strings (`--ctrl wbc_cfg.iters=40`) -> over, typed like the field

`controller.config_with` / `config_overrides`, `env.make(ctrl_cfg=...)` and the `--ctrl` flags of train.ppo
and eval.rollout are these functions on ControllerConfig.
"""

import dataclasses
import pathlib
import re
import sys


def diff(cfg, default) -> dict:
  """The fields of dataclass `cfg` that differ from `default`'s; nested dataclasses as dicts of their own
  differing fields, tuples as lists (plain JSON)."""
  out = {}
  for f in dataclasses.fields(cfg):
    x, y = getattr(cfg, f.name), getattr(default, f.name)
    if dataclasses.is_dataclass(x):
      sub = diff(x, y)
      if sub:
        out[f.name] = sub
    elif x != y:
      out[f.name] = list(x) if isinstance(x, tuple) else x
  return out


def apply(default, over: dict):
  """`default` (a dataclass) with the nested overrides `over` applied; lists become tuples where the field's
  default is a tuple. Unknown names raise ValueError naming them."""
  if not isinstance(over, dict):
    raise ValueError(f"overrides of {type(default).__name__} must be a dict, got {type(over).__name__}")
  names = {f.name for f in dataclasses.fields(default)}
  bad = sorted(set(over) - names)
  if bad:
    raise ValueError(f"unknown {type(default).__name__} field(s): {', '.join(bad)}")
  new = {}
  for k, v in over.items():
    cur = getattr(default, k)
    if dataclasses.is_dataclass(cur):
      new[k] = apply(cur, v)
    else:
      new[k] = tuple(v) if isinstance(cur, tuple) and isinstance(v, list) else v
  return dataclasses.replace(default, **new)


def _typed(path: str, current, text: str, flag: str):
  """`text` as a value of the type of `current` (bool: true/false/1/0, int, float, str; a tuple of numbers as
  comma-separated numbers, as many as the default has, returned as a list)."""
  kind = type(current)
  if kind is tuple and current and all(type(x) in (int, float) for x in current):
    toks = [t for t in text.strip("[]()").split(",") if t.strip()]
    if len(toks) != len(current):
      raise ValueError(f"{flag} {path}: expected {len(current)} comma-separated numbers, got '{text}'")
    return [_typed(f"{path}[{i}]", x, t.strip(), flag) for i, (x, t) in enumerate(zip(current, toks))]
  try:
    if kind is bool:
      if text.lower() not in ("true", "false", "1", "0"):
        raise ValueError
      return text.lower() in ("true", "1")
    if kind in (int, float, str):
      return kind(text)
  except ValueError:
    raise ValueError(f"{flag} {path}: '{text}' is not a {kind.__name__}") from None
  raise ValueError(f"{flag} {path}: a {kind.__name__} field cannot be set from the command line")


def settable(default, prefix: str = "") -> list:
  """Dotted names of the fields of `default` that `parse` can set (bool, int, float and str, at any depth; tuples
  of numbers are settable too but not listed)."""
  out = []
  for f in dataclasses.fields(default):
    v = getattr(default, f.name)
    if dataclasses.is_dataclass(v):
      out += settable(v, f"{prefix}{f.name}.")
    elif isinstance(v, (bool, int, float, str)):
      out.append(prefix + f.name)
  return out


def parse(items, default, flag: str = "--ctrl") -> dict:
  """NAME=VALUE strings -> nested overrides of dataclass `default` (`apply`'s format), each value typed like
  the field's default; a nested field is named with dots (`wbc_cfg.rho_segments=1` lands as
  {"wbc_cfg": {"rho_segments": 1}}). A bad name or value, also one the dataclass itself refuses, raises
  ValueError with a one-line message."""
  out: dict = {}
  for item in items:
    path, sep, text = item.partition("=")
    node, cur, parts = out, default, path.split(".")
    ok = bool(sep) and all(parts)
    for i, name in enumerate(parts if ok else ()):
      if not dataclasses.is_dataclass(cur) or name not in {f.name for f in dataclasses.fields(cur)}:
        ok = False
        break
      cur = getattr(cur, name)
      if i < len(parts) - 1:
        node = node.setdefault(name, {})
      elif dataclasses.is_dataclass(cur):
        ok = False
    if not ok:
      top = sorted({n for n in (f.name for f in dataclasses.fields(default))
                    if dataclasses.is_dataclass(getattr(default, n))})
      simple = [n for n in settable(default) if "." not in n]
      raise ValueError(f"{flag} expects NAME=VALUE with NAME one of {', '.join(simple)} or "
                       f"{'/'.join(top)}.FIELD; got '{item}'")
    node[parts[-1]] = _typed(path, cur, text, flag)
  apply(default, out)  # the dataclasses' own checks (e.g. residual_box's choices), before anything is built
  return out


# A list of numbers whose first one is negative: argparse takes '-0.9,0.9' for an option, not a value.
_NEGATIVE_LIST = re.compile(r"-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,[-+]?\d*\.?\d*(?:[eE][-+]?\d+)?)+")


def glue_negative_lists(argv, flags=("--commands",)):
  """argv with '--commands -0.9,0.9' rewritten to '--commands=-0.9,0.9' (for each of `flags`), so a list
  that starts with a negative number reaches the flag instead of failing as 'expected one argument'."""
  argv = list(sys.argv[1:] if argv is None else argv)
  out, i = [], 0
  while i < len(argv):
    if argv[i] in flags and i + 1 < len(argv) and _NEGATIVE_LIST.fullmatch(argv[i + 1]):
      out.append(f"{argv[i]}={argv[i + 1]}")
      i += 2
    else:
      out.append(argv[i])
      i += 1
  return out


def make_out(path, err) -> pathlib.Path:
  """Create the --out folder `path` (and its parents); err(message) when it cannot be written (a command's
  one-line exit)."""
  out = pathlib.Path(path)
  try:
    out.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    err(f"cannot write --out {out}: {e.strerror or e}")
  return out
