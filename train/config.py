"""PPO hyperparameters (keys are brax `ppo.train` kwargs) and the batch-size arithmetic.

Defaults follow algorithms.md §7 #26-29 (the authors' SB3 settings): lr 3e-4, gamma 0.99,
lambda 0.95, clip 0.2, 10 epochs per batch, entropy 0, value coefficient 0.5, gradient norm 0.5,
running observation normalisation (clip 60), 32768 samples per update in minibatches of 2048.
One departure: the initial exploration std is 0.3 (x 0.05 m / rad), not the authors' 1. In the
high-frequency env the noise is drawn afresh every 8.75 ms and the swing replans towards it; zero-mean
noise alone cut the forward task's mean return from 125 (std 0) to 106 / 67 / 63 at std 0.3 / 0.6 / 1.0
(16 episodes each, `python docs/perf/explore_noise.py`, CPU, 2026-12-14), and a 1.25 M-step CPU run at
std 1 ended below the zero residual (docs/runs/forward_hf_cpu).
Second departure: 32-step unrolls (brax's usual 8 was the first default). The authors' SB3 PPO
estimates advantages over 32768 / n_envs steps of each env; an 8-step unroll (70 ms) ends before the
footstep an action moves has landed, so GAE leans on the value estimate. On an H100, 16 M steps of
the forward task at 4096 envs: unroll 8 held-out mean reward 129.4 and 131.5 (two runs), unroll 32
154.4 (zero residual 154.1); 1024 envs x 32 steps (the authors' 32768 samples per update): 164.2
(README, "Training results"; docs/runs/forward_hf_h100_*).
With 4096 envs: unroll_length 32, batch_size 64, num_minibatches 64 (64 x 32 = 2048 samples per
minibatch, 4096 x 32 = 131072 per update: one unroll of every env; `adapt_batch` gives the same).
"""

import ml_collections

SAMPLES_PER_UPDATE = 32768
MINIBATCH_SAMPLES = 2048
MIN_UPDATES = 8  # a short run gets smaller updates rather than one big one


def ppo_config() -> ml_collections.ConfigDict:
  """The PPO defaults for 4096 envs (high-frequency mode)."""
  return ml_collections.ConfigDict(dict(
      num_envs=4096,
      unroll_length=32,
      batch_size=64,
      num_minibatches=64,
      num_updates_per_batch=10,
      learning_rate=3e-4,
      discounting=0.99,
      gae_lambda=0.95,
      clipping_epsilon=0.2,
      entropy_cost=0.0,
      vf_loss_coefficient=0.5,
      max_grad_norm=0.5,
      normalize_advantage=True,
      normalize_observations=True,
      reward_scaling=1.0,
      init_noise_std=0.5,
      noise="footstep",
      clip_obs=60.0,
  ))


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
