"""Version shims, runtime flags and a quiet start-up; import this module first in every entry point.

Importing it is idempotent and cheap. It does three things:

1. **jax >= 0.10 vs brax 0.14.2.** brax's PPO/APG/SAC trainers and ``brax/training/pmap.py``
   call ``jax.device_put_replicated``, which jax 0.10 removed; on new jax merely *accessing*
   the attribute raises ``AttributeError`` with a deprecation message (google/brax#671, fixed
   upstream in 303d89d, not released). :func:`install_shims` puts drop-in replacements for
   ``jax.device_put_replicated`` and ``jax.device_put_sharded`` on the ``jax`` module, only
   where the running jax lacks them. Each leaf gets a leading axis of ``len(devices)``,
   placed one slice per device with a ``NamedSharding`` over a 1-D mesh; ``jax.pmap``
   consumes that axis.
2. **Runtime flags.** :func:`configure` (run on import with defaults):
   - ``XLA_PYTHON_CLIENT_PREALLOCATE=false`` unless the user set it (takes effect only if
     jax has not yet initialised its backends, hence "import first");
   - JAX's persistent compilation cache in ``$MJX_DRACO_CACHE`` or ``~/.cache/mjx_draco/jax``
     (compile time >= 0.5 s, no size minimum): CPU compiles of MJX are tens of seconds;
   - on a CUDA install (a jax CUDA plugin is importable and ``JAX_PLATFORMS`` does not exclude
     it), appends ``--xla_gpu_triton_gemm_any=true`` to ``XLA_FLAGS`` if that flag is absent.
   It never forces a platform.
3. **Quiet start-up.** ``mujoco/mjx/warp/__init__.py`` (mujoco-mjx 3.17) ``print``s
   "Failed to import warp: No module named 'warp'" and the same for ``mujoco_warp`` to stdout
   whenever the optional ``warp`` package is not installed, i.e. on every first ``from mujoco import
   mjx`` here. :func:`import_mjx_quietly` (run on import, after the flags) imports ``mujoco.mjx`` once
   with stdout captured and prints every other line again: only those two exact "not installed"
   lines are dropped (a warp that is installed but broken still reports). Every entry point imports
   mjx anyway, so importing it here costs nothing extra; it must happen before any other import of
   mjx, hence "import first".
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import re
import sys
import warnings
from typing import Any, Sequence

import jax
import numpy as np
from jax.experimental.compilation_cache import compilation_cache

ENV_CACHE_DIR = "MJX_DRACO_CACHE"
DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "mjx_draco", "jax")
GPU_XLA_FLAGS = ("--xla_gpu_triton_gemm_any=true",)
MIN_COMPILE_TIME_S = 0.5
_MESH_AXIS = "_mjx_draco_devices"


def _jax_has(name: str) -> bool:
  """True if ``jax.<name>`` exists and is usable (new jax raises on deprecated access)."""
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    try:
      return callable(getattr(jax, name))
    except AttributeError:
      return False


def _stack_on_devices(per_device: Sequence[Any], devices: Sequence[Any]) -> jax.Array:
  """One array with leading axis len(devices): slice i (= per_device[i]) lives on devices[i]."""
  first = np.shape(per_device[0])
  if any(np.shape(x) != first for x in per_device):
    raise ValueError(f"all shards must have the same shape, got {[np.shape(x) for x in per_device]}")
  sharding = jax.sharding.NamedSharding(
      jax.sharding.Mesh(np.asarray(devices, dtype=object), (_MESH_AXIS,)), jax.sharding.PartitionSpec(_MESH_AXIS)
  )
  slices = [jax.device_put(jax.numpy.expand_dims(x, 0), d) for x, d in zip(per_device, devices)]
  return jax.make_array_from_single_device_arrays((len(devices),) + first, sharding, slices)


def device_put_replicated(x: Any, devices: Sequence[Any]) -> Any:
  """Drop-in for the removed ``jax.device_put_replicated``: leaf -> [len(devices), *shape]."""
  devices = list(devices)
  if not devices:
    raise ValueError("device_put_replicated needs at least one device")
  return jax.tree_util.tree_map(lambda leaf: _stack_on_devices([leaf] * len(devices), devices), x)


def device_put_sharded(shards: Sequence[Any], devices: Sequence[Any]) -> Any:
  """Drop-in for the removed ``jax.device_put_sharded``: shards[i] goes to devices[i]."""
  shards, devices = list(shards), list(devices)
  if len(shards) != len(devices) or not devices:
    raise ValueError(f"need one shard per device, got {len(shards)} shards for {len(devices)} devices")
  return jax.tree_util.tree_map(lambda *leaves: _stack_on_devices(leaves, devices), *shards)


def install_shims() -> list[str]:
  """Install the device_put_* replacements on ``jax`` where missing; return names installed."""
  installed = []
  for name, fn in (("device_put_replicated", device_put_replicated), ("device_put_sharded", device_put_sharded)):
    if not _jax_has(name):
      setattr(jax, name, fn)
      installed.append(name)
  return installed


def _backends_initialized() -> bool:
  """True if jax already created its backends (env-var flags are then too late)."""
  try:  # a private module, imported here so that its absence in some jax version is caught
    from jax._src import xla_bridge

    return bool(xla_bridge.backends_are_initialized())
  except Exception:  # private API; assume the worst-case "not yet"
    return False


def _cuda_likely() -> bool:
  """True if a jax CUDA plugin is installed and JAX_PLATFORMS does not exclude it (no backend init)."""
  platforms = os.environ.get("JAX_PLATFORMS", os.environ.get("JAX_PLATFORM_NAME", ""))
  if platforms and not any(p in platforms.lower() for p in ("cuda", "gpu")):
    return False
  names = ("jax_cuda13_plugin", "jax_cuda12_plugin", "jax_plugins.xla_cuda13", "jax_plugins.xla_cuda12", "jaxlib.cuda")
  for name in names:
    try:
      if importlib.util.find_spec(name) is not None:
        return True
    except (ImportError, ValueError):
      continue
  return False


def cache_dir_default() -> str:
  """Cache directory: $MJX_DRACO_CACHE if set, else ~/.cache/mjx_draco/jax (expanded)."""
  return os.path.abspath(os.path.expanduser(os.environ.get(ENV_CACHE_DIR) or DEFAULT_CACHE_DIR))


def configure(cache_dir: str | None = None, min_compile_time_s: float = MIN_COMPILE_TIME_S) -> str:
  """Set allocator/XLA env flags and enable the persistent compilation cache; return the cache dir."""
  env_changed = False
  if "XLA_PYTHON_CLIENT_PREALLOCATE" not in os.environ:
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    env_changed = True
  if _cuda_likely():
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in GPU_XLA_FLAGS:
      if flag.split("=")[0] not in flags:
        flags = f"{flags} {flag}".strip()
        env_changed = True
    os.environ["XLA_FLAGS"] = flags
  if env_changed and _backends_initialized():
    warnings.warn(
        "mjx_draco.compat imported after jax initialised its backends; "
        "XLA_PYTHON_CLIENT_PREALLOCATE / XLA_FLAGS will not take effect",
        stacklevel=2,
    )

  path = os.path.abspath(os.path.expanduser(cache_dir)) if cache_dir else cache_dir_default()
  os.makedirs(path, exist_ok=True)
  previous = jax.config.jax_compilation_cache_dir
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
  if previous and previous != path:
    # jax initialises its cache once, at the first compile; re-point it at the new dir.
    compilation_cache.reset_cache()
  return path


# The two lines mujoco/mjx/warp/__init__.py prints when the optional warp package is absent.
_WARP_MISSING = re.compile(r"Failed to import (mujoco_)?warp: No module named 'warp'")


def without_warp_missing(text: str) -> str:
  """`text` without its lines that say the optional warp package is not installed."""
  return "".join(ln for ln in text.splitlines(keepends=True) if not _WARP_MISSING.fullmatch(ln.rstrip("\n")))


def import_mjx_quietly() -> None:
  """Import mujoco.mjx with stdout captured, then print what it printed but the warp-missing lines."""
  if "mujoco.mjx" in sys.modules:
    return
  buf = io.StringIO()
  try:
    with contextlib.redirect_stdout(buf):
      import mujoco.mjx  # noqa: F401  (here, under the capture: the first import prints, later ones do not)
  finally:
    sys.stdout.write(without_warp_missing(buf.getvalue()))


CPU_STALL_BATCH = 64  # docs/PERF.md, "A known CPU problem"


def cpu_stall_warning(batch: int, what: str) -> str | None:
  """The one-line warning for a batched CPU program that may stall (None when it should not): on a CPU with
  more than one core in the process's affinity mask, jax 0.10.2 programs of about 64 envs or more have been
  seen to stop after compiling, every XLA worker waiting and no CPU time used; pinned to one core they run.
  The cause is not found, so the entry points warn instead of pinning behind the user's back."""
  if jax.default_backend() != "cpu" or batch < CPU_STALL_BATCH:
    return None
  cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
  if cores < 2:
    return None
  return (f"note: {what} runs {batch} envs in one CPU program on {cores} cores; such programs have stalled after "
          f"compiling on multi-core CPUs (no CPU time used; docs/PERF.md). If it stops progressing, run it "
          f"under `taskset -c 0`.")


def warn_cpu_stall(batch: int, what: str) -> None:
  msg = cpu_stall_warning(batch, what)
  if msg:
    print(msg, file=sys.stderr, flush=True)


install_shims()
if not globals().get("_CONFIGURED"):
  CACHE_DIR = configure()
  _CONFIGURED = True
import_mjx_quietly()
