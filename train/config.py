"""PPO hyperparameters (keys are brax `ppo.train` kwargs) and the batch-size arithmetic.

The defaults are the authors' SB3 settings (docs/REFERENCE.md §6.6, §7): lr 3e-4, gamma 0.99, lambda 0.95,
clip 0.2, 10 passes per batch, entropy 0, value coefficient 0.5, gradient norm 0.5, running observation
normalisation (clip 60). Departures, for the high-frequency env (one RL step per 8.75 ms tick):

* exploration std 0.1 (x the residual scale), not 1, and held for a footstep (`noise="footstep"`): a draw
  made every tick is zero-mean jitter that the swing replans towards, costing reward without moving the
  foot, and at std 0.5 the noise alone halves the MPC's survival on the training distribution where 0.1
  costs 2-3 % of the return (`tools.explore_noise`; docs/PERF.md);
* 32-step unrolls: an 8-step unroll (70 ms) ends before the footstep an action moves has landed;
* per task, a recipe (`TASK_RECIPES`): on the forward tasks the policy acts on the forward footstep only, over an
  MPC whose remaining time grows with the forward command (`t_extra_speed` (0.08, 0.4): the lag of the robot's
  steps behind the ALIP model's) and whose foot box reaches 0.30 m, with no scripted law. Measured (H200, 3 seeds,
  19 speeds x 32 held-out episodes; docs/PERF.md "A forward-speed schedule of the MPC's remaining time"): that MPC
  alone keeps every episode up (the authors' falls from +0.6 m/s on) and the policies beat it by +2.1 .. +3.4, each
  CI above zero, all 608 episodes up, tracking <= 0.096 m/s; the previous recipe (a correction on the gated law
  dx = 0.05 v_cmd over the authors' MPC) fell at +0.8 / +0.9 m/s, and the earlier one (no law, std 0.5, all three
  components) reached +6.0 over the MPC.

At 4096 envs: unroll 32, 64 trajectories x 64 minibatches (2048 samples per minibatch, 131072 per update:
one unroll of every env); `adapt_batch` picks the same and adapts other env counts.

Budget (`TIMESTEPS`): 18 updates at 4096 envs (2 359 296 env steps), not the 16 M of earlier recipes. Measured on
the GPU (docs/PERF.md, "The main command on the GPU"): four policies trained to 16 M steps gain no more return on
the held-out grid than three stopped at 2.36 M (paired on the CPU's 80 episodes, 16 M - 2.36 M -1.4 [-5.5, +2.3])
and fall more at the ends (-0.9 m/s: 90 of 128 episodes up against 96 of 96); the gain over the law, probed in
training, is learned by about 5 M steps and flat after.
"""

import dataclasses

SAMPLES_PER_UPDATE = 32768
MINIBATCH_SAMPLES = 2048
MIN_UPDATES = 8  # a short run gets smaller updates rather than one big one
TIMESTEPS = 18 * 131072  # train.ppo's default budget on a GPU: 18 updates of 4096 envs x 32 steps (docstring)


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
  clip_obs: float = 60.0

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def ppo_config() -> PPOConfig:
  return PPOConfig()


# The task-dependent part of the default recipe: train.ppo's --residual-law and --components when not given, and
# controller overrides that come before any --ctrl (a task not listed: no law, all three components, the authors'
# controller, the paper's action space). Forward: the MPC's remaining time follows the forward command's lag and its
# foot box reaches 0.30 m (docs/PERF.md, "A forward-speed schedule of the MPC's remaining time"); no scripted law.
FORWARD_RECIPE = dict(residual_law=None, components="x", ctrl=("t_extra_speed=[0.08,0.4]", "mpc_cfg.u_x_max=0.3"))
TASK_RECIPES = {"forward": FORWARD_RECIPE, "forward-changing": FORWARD_RECIPE}


def task_recipe(task: str) -> dict:
  """{'residual_law': 'K,B,A,V' or None, 'components': 'x,...' or None, 'ctrl': (NAME=VALUE, ...)} for a task
  (None: no law / all three components; ctrl: --ctrl items that precede the command line's)."""
  r = TASK_RECIPES.get(task, {})
  return dict(residual_law=r.get("residual_law"), components=r.get("components"), ctrl=tuple(r.get("ctrl", ())))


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
