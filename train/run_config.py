"""A training run's configuration as one typed, frozen tree (`RunConfig`), what train.ppo and train.apg resolve from
their command lines and every part of train/ reads by attribute (`run.task`, `run.ppo.num_envs`).

  RunConfig.from_dict(d, where)   config.json's "run" (a run folder's, or a --seeds member's seed<S>/) -> RunConfig
  run.to_dict()                   the same layout back, key for key (what config.json stores)
  load(folder)                    from_dict of folder/config.json's "run"
  from_overrides(items, base)     dotted NAME=VALUE strings (`ppo.learning_rate=1e-4`, `timesteps=1000000`) applied
                                  to `base` (default: RunConfig(), train.ppo's run on a GPU with no flags) through
                                  mjx_draco.config.parse / apply, the format of --ctrl

The tree: the run's own fields, `ppo` (train.config.PPOConfig, brax's names) for a PPO run or `apg`
(`APGConfig`) for an APG (SHAC) one, `recipe` (train.config.Recipe), `ctrl` (ControllerConfig overrides,
mjx_draco.config's nested dict) and `reward` (RewardConfig overrides). Lists of config.json are tuples here.

The two algorithms write different layouts (`LAYOUTS`: which keys, in which order); a member run of --seeds adds
`population` (its --seeds run's folder). `from_dict` refuses an unknown key and a missing one in one line naming the
folder, except the keys run folders written before they existed lack (`LEGACY`): those get the value the code read
for an absent key before this module (e.g. `devices` 1, `stagger` off, `ppo.noise` "step"), so old folders load and
resume; their config.json is then written in today's layout, the migrated keys included. The fields outside an
algorithm's layout hold `OUTSIDE`'s values (no PPO settings in an APG run, and the reverse).
"""

import copy
import dataclasses
import json
import pathlib
import time

from train import config as tconfig

SNAPSHOTS = 12  # train.ppo --snapshots' default


@dataclasses.dataclass(frozen=True)
class APGConfig:
  """train.apg's SHAC hyperparameters (config.json's run["apg"]; the CLI's defaults on a GPU)."""
  horizon: int = 32
  learning_rate: float = 1e-3
  critic_learning_rate: float = 5e-4
  grad_clip: float = 1.0
  discounting: float = 0.99
  td_lambda: float = 0.95
  critic_iterations: int = 16
  critic_minibatches: int = 4
  target_alpha: float = 0.9
  betas: tuple = (0.7, 0.95)
  reward_scaling: float = 1.0
  clip_obs: float = 60.0
  num_envs: int = 1024
  hidden: tuple = (64, 64)  # mjx_draco.policy.POLICY_HIDDEN, or an --init policy's
  value_hidden: tuple = (64, 64)  # mjx_draco.policy.VALUE_HIDDEN

  def __post_init__(self):
    _tuples(self, "betas", "hidden", "value_hidden")

  def to_dict(self) -> dict:
    return _plain(dataclasses.asdict(self))


def _paper_ctrl() -> dict:
  from mjx_draco import controller  # pylint: disable=import-outside-toplevel  (MJX)

  return controller.parse_overrides(list(tconfig.PAPER.ctrl))


@dataclasses.dataclass(frozen=True)
class RunConfig:
  """One training run. The defaults are train.ppo's run with no flags on a GPU (the paper recipe, forward task,
  one device) but `out` ('': from_overrides names it runs/<task>-<mode>-<time>, as the CLI does). seeds: the
  policies trained together (--seeds), seed == seeds[0]; components (): the env's default (all three);
  residual_law (): none; recipe None, snapshot_every 0: none (APG runs, old runs)."""
  task: str = "forward"
  mode: str = "high"
  no_mpc: bool = False
  timesteps: int = tconfig.PAPER.timesteps
  seed: int = 0
  seeds: tuple = (0,)
  probe_envs: int = 64
  out: str = ""
  episode_length: int = 0
  epoch_updates: int = 0
  ckpt_every: int = 0
  ckpt_seconds: float = 60.0
  ckpt_envs: bool = True
  ppo: tconfig.PPOConfig | None = tconfig.PPOConfig(init_noise_std=tconfig.PAPER.init_noise_std)
  demo: bool = False
  resume: bool = False
  devices: int = 1
  stagger: bool = True
  ctrl: dict = dataclasses.field(default_factory=_paper_ctrl)
  reward: dict = dataclasses.field(default_factory=dict)
  residual_law: tuple = ()
  components: tuple = ("x", "y", "yaw")
  cmd_tilt: float = 0.0
  action_filter: float = 1.0  # EnvConfig.action_filter (train.ppo --action-filter)
  solver_iterations: int = 0
  solver_ls_iterations: int = 0
  physics: str = "jax"  # EnvConfig.physics (train.ppo --physics): "jax" or "warp"
  recipe: tconfig.Recipe | None = tconfig.PAPER
  snapshot_every: int = tconfig.PAPER.timesteps // SNAPSHOTS
  select: bool = True
  algo: str = "ppo"  # "apg": train.apg's run (apg set, ppo None)
  apg: APGConfig | None = None
  init: str = "zero"  # train.apg --init
  grad_stats: tuple | None = None  # train.apg --grad-stats' horizons
  grad_batches: int = 8
  population: str | None = None  # a --seeds member's: the --seeds run's folder
  tasks: tuple = ()  # --task A,B: a population over tasks (task == tasks[0]; a member's: its one task); (): one task

  def __post_init__(self):
    _tuples(self, "seeds", "residual_law", "components", "grad_stats", "tasks")
    if self.algo not in LAYOUTS:
      raise ValueError(f"run algo must be one of {', '.join(LAYOUTS)}, got '{self.algo}'")
    if (self.ppo is None) != (self.algo != "ppo") or (self.apg is None) != (self.algo != "apg"):
      raise ValueError(f"a {self.algo} run holds {self.algo}'s settings only (ppo: {self.ppo is not None}, "
                       f"apg: {self.apg is not None})")

  def to_dict(self) -> dict:
    """config.json's "run": the keys of the algorithm's layout in its order (and `population` when set), JSON
    values (tuples as lists, the nested configs as dicts)."""
    keys = LAYOUTS[self.algo] + (("population",) if self.population is not None else ()) + (
        ("tasks",) if self.tasks else ())
    return {k: _plain(getattr(self, k)) for k in keys}

  @classmethod
  def from_dict(cls, d: dict, where: str = "run") -> "RunConfig":
    """A run from config.json's "run" (`where`: the folder, for the messages). ValueError (one line) on an unknown
    or a missing key; the keys of `LEGACY` get its values when absent (runs written before they existed)."""
    if not isinstance(d, dict):
      raise ValueError(f"{where}: the run must be a JSON object, got {type(d).__name__}")
    algo = d.get("algo", "ppo")
    if algo not in LAYOUTS:
      raise ValueError(f"{where}: unknown run algo '{algo}' (train.ppo's runs have none, train.apg's 'apg')")
    layout = LAYOUTS[algo]
    bad = sorted(set(d) - set(layout) - {"algo", "population", "tasks"})
    if bad:
      raise ValueError(f"{where}: unknown run key(s) {', '.join(bad)} (a {algo} run has {', '.join(layout)})")
    missing = [k for k in layout if k not in d and k not in LEGACY]
    if missing:
      raise ValueError(f"{where}: the run lacks key(s) {', '.join(missing)} (not a run folder this code can read)")
    fields = dict(OUTSIDE[algo], algo=algo)
    fields.update({k: copy.deepcopy(LEGACY[k]) for k in layout if k not in d})
    fields.update({k: v for k, v in d.items() if k != "algo"})
    if not fields["seeds"]:  # runs before --seeds: the one seed
      fields["seeds"] = [fields["seed"]]
    if algo == "ppo":
      fields["ppo"] = _nested(tconfig.PPOConfig, fields["ppo"], f"{where}: run.ppo", PPO_LEGACY)
    else:
      fields["apg"] = _nested(APGConfig, fields["apg"], f"{where}: run.apg", {})
    if fields["recipe"] is not None:
      fields["recipe"] = _nested(tconfig.Recipe, fields["recipe"], f"{where}: run.recipe", {})
    try:
      return cls(**fields)
    except (TypeError, ValueError) as e:
      raise ValueError(f"{where}: {e}") from None


LAYOUTS = {  # config.json's run keys, in the order they are written, of each algorithm
    "ppo": ("task", "mode", "no_mpc", "timesteps", "seed", "seeds", "probe_envs", "out", "episode_length",
            "epoch_updates", "ckpt_every", "ckpt_seconds", "ckpt_envs", "ppo", "demo", "resume", "devices", "stagger",
            "ctrl", "reward", "residual_law", "components", "cmd_tilt", "action_filter", "solver_iterations",
            "solver_ls_iterations", "physics", "recipe", "snapshot_every", "select"),
    "apg": ("algo", "task", "mode", "no_mpc", "timesteps", "seed", "seeds", "probe_envs", "out", "episode_length",
            "epoch_updates", "ckpt_every", "ckpt_seconds", "ckpt_envs", "apg", "init", "demo", "resume", "stagger",
            "ctrl", "solver_iterations", "solver_ls_iterations", "grad_stats", "grad_batches", "residual_law",
            "components"),
}
# The one migration of old run folders: a key a run written before it existed lacks, and the value the training
# code took for it then (seeds None: the run's seed; ckpt_every 1: they checkpointed every epoch; stagger off: their
# envs started in phase; components (): the env's default, all three; ppo.noise "step": drawn every step, brax's).
LEGACY = dict(seeds=None, probe_envs=0, ckpt_every=1, ckpt_seconds=60.0, ckpt_envs=True, demo=False, resume=False,
              devices=1, stagger=False, ctrl={}, reward={}, residual_law=[], components=[], cmd_tilt=0.0,
              action_filter=1.0, solver_iterations=0, solver_ls_iterations=0, physics="jax", recipe=None,
              snapshot_every=0,
              select=False, grad_stats=None)
PPO_LEGACY = dict(noise="step", noise_schedule="", lr_end=1.0, policy_hidden=(64, 64), value_hidden=(64, 64))
# The fields outside an algorithm's layout: off (an APG run has no PPO settings, devices, reward overrides, command
# tilt, recipe or snapshots; a PPO run no APG settings).
OUTSIDE = {"ppo": dict(apg=None, init="zero", grad_stats=None, grad_batches=8),
           "apg": dict(ppo=None, devices=1, reward={}, cmd_tilt=0.0, action_filter=1.0, physics="jax", recipe=None,
                       snapshot_every=0, select=False)}


def _nested(cls, d, where: str, legacy: dict):
  """A nested config (PPOConfig, APGConfig, Recipe) from its dict: unknown and missing keys refused in one line."""
  if not isinstance(d, dict):
    raise ValueError(f"{where} must be a JSON object, got {type(d).__name__}")
  names = [f.name for f in dataclasses.fields(cls)]
  bad = sorted(set(d) - set(names))
  if bad:
    raise ValueError(f"{where}: unknown key(s) {', '.join(bad)} (it has {', '.join(names)})")
  missing = [k for k in names if k not in d and k not in legacy]
  if missing:
    raise ValueError(f"{where}: lacks key(s) {', '.join(missing)}")
  fields = dict(legacy, **d)
  if cls is tconfig.Recipe:
    fields["ctrl"] = tuple(fields["ctrl"])
  return cls(**fields)


def _tuples(obj, *names):
  """Sequence fields of a frozen dataclass as tuples (config.json gives lists)."""
  for name in names:
    v = getattr(obj, name)
    if isinstance(v, list):
      object.__setattr__(obj, name, tuple(v))


def _plain(v):
  """A field's config.json value: nested configs as their to_dict, tuples as lists, dicts copied."""
  if hasattr(v, "to_dict"):
    return v.to_dict()
  if isinstance(v, (tuple, list)):
    return [_plain(x) for x in v]
  if isinstance(v, dict):
    return {k: _plain(x) for k, x in v.items()}
  return v


def coerce(run) -> RunConfig:
  """A RunConfig as it is; a dict (config.json's "run", or one built by hand) through RunConfig.from_dict."""
  return run if isinstance(run, RunConfig) else RunConfig.from_dict(run)


def load(folder, algo: str | None = None) -> RunConfig:
  """The run of a run folder's config.json; ValueError (one line, naming the folder) when it cannot be read, or when
  `algo` is given and the run is another algorithm's."""
  path = pathlib.Path(folder) / "config.json"
  try:
    d = json.loads(path.read_text())
  except (OSError, json.JSONDecodeError) as e:
    raise ValueError(f"{folder}: cannot read {path}: {e}") from None
  if not isinstance(d, dict) or "run" not in d:
    raise ValueError(f"{folder}: {path} holds no run")
  run = RunConfig.from_dict(d["run"], where=str(folder))
  if algo is not None and run.algo != algo:
    raise ValueError(f"{folder} is not a train.{algo} run")
  return run


def from_overrides(items, base: RunConfig | None = None) -> RunConfig:
  """`base` (default RunConfig()) with dotted NAME=VALUE overrides, each value typed like the field's
  (mjx_draco.config.parse: bool, int, float, str, tuples of as many numbers as the base's; nested configs with
  dots, `ppo.learning_rate=1e-4`). ValueError (one line) on a bad name or value. Like the CLI, `seed` without
  `seeds` trains that one seed and an empty `out` becomes runs/<task>-<mode>-<time>; other derived fields (the
  batch, snapshot_every) are not derived again."""
  from mjx_draco import config as mconfig  # pylint: disable=import-outside-toplevel

  base = RunConfig() if base is None else base
  over = mconfig.parse(items, base, "run override")
  run = mconfig.apply(base, over)
  if "seed" in over and "seeds" not in over:
    run = dataclasses.replace(run, seeds=(run.seed,))
  if not run.out:
    run = dataclasses.replace(run, out=f"runs/{run.task}-{run.mode}-{time.strftime('%Y%m%d-%H%M%S')}")
  return run
