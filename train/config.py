"""PPO hyperparameters (keys are brax `ppo.train` kwargs), the named recipes, and the batch-size arithmetic.

The defaults are the authors' SB3 settings (docs/REFERENCE.md §6.6, §7): lr 3e-4, gamma 0.99, lambda 0.95,
clip 0.2, 10 passes per batch, entropy 0, value coefficient 0.5, gradient norm 0.5, running observation
normalisation (clip 60). Departures, for the high-frequency env (one RL step per 8.75 ms tick):

* exploration held for a footstep (`noise="footstep"`): a draw made every tick is zero-mean jitter that the swing
  replans towards, costing reward without moving the foot;
* 32-step unrolls: an 8-step unroll (70 ms) ends before the footstep an action moves has landed.

A recipe (`RECIPES`, `train.ppo --recipe`) is the rest of a run's definition: the controller, the residual's
components, a scripted law, the exploration std and the budget. 'paper' (the default) keeps the authors' MPC and the
paper's action space (x, y, yaw) with a learned std from 0.5 and trains 72 updates of 4096 envs (9.4 M env steps per
policy); 'tuned' is an ablation on a retuned MPC (x only, std 0.1, 18 updates). docs/RESULTS.md has what each
reaches on held-out episodes.

At 4096 envs: unroll 32, 64 trajectories x 64 minibatches (2048 samples per minibatch, 131072 per update:
one unroll of every env); `adapt_batch` picks the same and adapts other env counts.
"""

import dataclasses

SAMPLES_PER_UPDATE = 32768
MINIBATCH_SAMPLES = 2048
MIN_UPDATES = 8  # a short run gets smaller updates rather than one big one
TIMESTEPS = 18 * 131072  # train.ppo's default budget on a GPU: 18 updates of 4096 envs x 32 steps (docstring)
# --mode low's default budget on a GPU, whatever the recipe: 8 updates of 4096 envs x 32 footsteps, about the
# authors' low-frequency checkpoints (0.9 M steps, docs/REFERENCE.md); a recipe's timesteps are high-frequency steps.
LOW_TIMESTEPS = 8 * 131072


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """The PPO defaults for 4096 envs (high-frequency mode); field names are brax's."""
  num_envs: int = 4096
  unroll_length: int = 32
  batch_size: int = 64
  num_minibatches: int = 64
  num_updates_per_batch: int = 10
  learning_rate: float = 3e-4
  discounting: float = 0.99
  gae_lambda: float = 0.95
  clipping_epsilon: float = 0.2
  entropy_cost: float = 0.0
  vf_loss_coefficient: float = 0.5
  max_grad_norm: float = 0.5
  normalize_advantage: bool = True
  normalize_observations: bool = True
  reward_scaling: float = 1.0
  init_noise_std: float = 0.1
  noise: str = "footstep"
  noise_schedule: str = ""  # "START:END": exploration std annealed over the run and not learned; "": learned
  lr_end: float = 1.0  # the learning rate at the run's last env step, a share of learning_rate (linear; 1: constant)
  clip_obs: float = 60.0
  policy_hidden: tuple = (64, 64)  # hidden layer widths of the policy and value MLPs (mjx_draco.policy's defaults)
  value_hidden: tuple = (64, 64)

  def __post_init__(self):  # config.json gives lists
    object.__setattr__(self, "policy_hidden", tuple(int(w) for w in self.policy_hidden))
    object.__setattr__(self, "value_hidden", tuple(int(w) for w in self.value_hidden))

  def to_dict(self) -> dict:
    return dict(dataclasses.asdict(self), policy_hidden=list(self.policy_hidden), value_hidden=list(self.value_hidden))


def ppo_config() -> PPOConfig:
  return PPOConfig()


# Named recipes: the task-dependent part of a run that is not a PPO hyperparameter of brax's, chosen by
# `train.ppo --recipe NAME` (any flag given on the command line wins over the recipe's value). A run and its policy
# record the recipe by name and in full (config.json "run.recipe", policy.npz "extra.run.recipe").
@dataclasses.dataclass(frozen=True)
class Recipe:
  """residual_law: 'K,B,A,V' or None (no scripted law); components: 'x,y,yaw'-style text or None (all three);
  ctrl: ControllerConfig NAME=VALUE overrides (before --ctrl's); init_noise_std, noise_schedule: PPO's exploration
  (PPOConfig fields); timesteps: the GPU budget (env steps per policy) when --timesteps is not given."""
  name: str
  residual_law: str | None = None
  components: str | None = None
  ctrl: tuple = ()
  init_noise_std: float = 0.1
  noise_schedule: str = ""
  timesteps: int = 0
  about: str = ""

  def to_dict(self) -> dict:
    """As config.json stores it (JSON types: the ctrl items as a list)."""
    return dict(dataclasses.asdict(self), ctrl=list(self.ctrl))


# The paper's setting: the authors' MPC unchanged (t_extra_speed (0, 0), the 0.25 m foot box: ControllerConfig's
# defaults, written out here so the record is explicit), the residual on x, y and yaw, a learned exploration std from
# 0.5 held for a footstep, trained past the 18 updates that do not reach +0.9 m/s (docs/PERF.md).
PAPER = Recipe(name="paper", residual_law=None, components="x,y,yaw",
               ctrl=("t_extra_speed=[0,0]", "mpc_cfg.u_x_max=0.25"), init_noise_std=0.5, timesteps=72 * 131072,
               about="the authors' MPC unchanged, residual x, y, yaw, learned std from 0.5")
# A retuned MPC (an ablation beside the paper's): its remaining time follows the forward command's measured lag and
# its foot box reaches 0.30 m; the policy acts on the forward footstep only, std 0.1, 18 updates.
TUNED = Recipe(name="tuned", residual_law=None, components="x",
               ctrl=("t_extra_speed=[0.08,0.4]", "mpc_cfg.u_x_max=0.3"), init_noise_std=0.1, timesteps=TIMESTEPS,
               about="MPC remaining time t_extra_speed (0.08, 0.4), 0.30 m box, residual x only, std 0.1")
FORWARD_TASKS = ("forward", "forward-changing", "forward-wide")
RECIPES = {"paper": PAPER, "tuned": TUNED}
DEFAULT_RECIPE = "paper"


def recipe_error(name: str, task: str) -> str | None:
  """Why recipe `name` cannot train `task` (None when it can)."""
  if name not in RECIPES:
    return f"unknown --recipe '{name}'; choose from {', '.join(RECIPES)}"
  if name != "paper" and task not in FORWARD_TASKS:
    return f"--recipe {name} is a forward-walking recipe ({', '.join(FORWARD_TASKS)}); task '{task}' has 'paper' only"
  return None


def get_recipe(name: str, task: str) -> Recipe:
  """The recipe `name` for `task`: on tasks other than the forward ones 'paper' is the paper's action space on the
  authors' controller with brax's defaults (no overrides). ValueError on an unknown name or task."""
  why = recipe_error(name, task)
  if why:
    raise ValueError(why)
  r = RECIPES[name]
  if task not in FORWARD_TASKS:
    r = Recipe(name=name, components="x,y,yaw", init_noise_std=r.init_noise_std, timesteps=TIMESTEPS,
               about="the paper's action space on the authors' controller")
  return r


def task_recipe(task: str, name: str = DEFAULT_RECIPE) -> dict:
  """{'residual_law': 'K,B,A,V' or None, 'components': 'x,...' or None, 'ctrl': (NAME=VALUE, ...)} of recipe `name`
  on `task` (None: no law / all three components; ctrl: --ctrl items that precede the command line's)."""
  r = get_recipe(name, task)
  return dict(residual_law=r.residual_law, components=r.components, ctrl=tuple(r.ctrl))


def noise_schedule(text: str) -> tuple[float, float] | None:
  """'START:END' -> (START, END), the exploration std (action units) at the first and the last env step of the
  run, linear in env steps between them; '' -> None (the std is a learned parameter, brax's). ValueError on a
  malformed or non-positive value."""
  if not text:
    return None
  parts = text.split(":")
  try:
    start, end = (float(x) for x in parts)
  except ValueError:
    raise ValueError(f"--noise-schedule expects START:END (two stds, e.g. 0.5:0.05), got '{text}'") from None
  if not (0.0 < start < float("inf") and 0.0 < end < float("inf")):
    raise ValueError(f"--noise-schedule stds must be > 0, got '{text}'")
  return start, end


def batch_error(num_envs: int, batch_size: int, num_minibatches: int) -> str | None:
  """Why a batch setting cannot be used with num_envs (None when it can)."""
  if num_envs < 1:
    return f"--envs must be >= 1, got {num_envs}"
  if batch_size < 1 or num_minibatches < 1:
    return f"--batch-size and --num-minibatches must be >= 1, got {batch_size}, {num_minibatches}"
  if (batch_size * num_minibatches) % num_envs:
    return (f"--envs {num_envs} cannot be used with batch_size {batch_size} x num_minibatches {num_minibatches} "
            f"= {batch_size * num_minibatches} trajectories per update (must be a multiple of the env count)")
  return None


def device_error(n_dev: int, local: int, envs: int, batch_size: int | None = None,
                 num_minibatches: int | None = None, backend: str = "") -> str | None:
  """Why n_dev of the host's `local` devices cannot split envs (and the batch) evenly (None when they can)."""
  if n_dev < 1:
    return f"--devices must be >= 1, got {n_dev}"
  if n_dev > local:
    where = f" ({backend})" if backend else ""
    return f"--devices {n_dev} exceeds the {local} local device{'s' if local > 1 else ''} of this host{where}"
  if envs % n_dev:
    return f"--envs {envs} is not divisible by --devices {n_dev} (every device steps the same number of envs)"
  if batch_size is not None and batch_size % n_dev:
    return (f"--batch-size {batch_size} is not divisible by --devices {n_dev}: each of the {num_minibatches} "
            f"minibatches of {batch_size} trajectories is split evenly over the devices")
  return None


def adapt_batch(num_envs: int, unroll_length: int, timesteps: int, samples_per_update: int = SAMPLES_PER_UPDATE,
                minibatch_samples: int = MINIBATCH_SAMPLES) -> tuple[int, int]:
  """(batch_size, num_minibatches) for num_envs: about samples_per_update per update (fewer when the
  whole run is shorter), minibatches of about minibatch_samples, and trajectories per update a
  multiple of num_envs (the constraint of brax's PPO). Short runs get at least MIN_UPDATES updates
  where the env count allows."""
  per_collect = num_envs * unroll_length
  k = max(1, round(samples_per_update / per_collect))
  k = max(1, min(k, timesteps // per_collect, timesteps // (per_collect * MIN_UPDATES)))
  traj = num_envs * k
  want = max(1, round(traj * unroll_length / minibatch_samples))
  nmb = min(range(1, traj + 1), key=lambda n: (traj % n != 0, abs(n - want)))
  return traj // nmb, nmb
