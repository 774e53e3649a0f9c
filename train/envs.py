"""The training env of a run, shared by train.ppo and train.apg: env.make's overrides from the run's settings and
the staggered first episodes (--stagger)."""

import jax


def env_overrides(run: dict) -> dict:
  """env.make overrides of a run: episode length, RL-only prior, controller, reward and MJX solver (runs
  written before --ctrl / --reward / --mjx-iterations existed give the defaults)."""
  from mjx_draco import controller  # pylint: disable=import-outside-toplevel

  over = dict(episode_length=run["episode_length"], ctrl_cfg=controller.config_with(run.get("ctrl", {})),
              solver_iterations=run.get("solver_iterations", 0),
              solver_ls_iterations=run.get("solver_ls_iterations", 0))
  over.update(run.get("reward", {}))  # RewardConfig fields (train.ppo --reward)
  if run.get("residual_law"):
    over["residual_law"] = tuple(run["residual_law"])
  if run.get("components"):
    over["action_components"] = tuple(run["components"])
  if run.get("cmd_tilt"):
    over["cmd_tilt"] = float(run["cmd_tilt"])
  if run["no_mpc"]:
    over["prior"] = "none"
  return over


def make_env(run: dict, err, **kw):
  """The run's env (env.make with `env_overrides` and kw); `err(msg)` reports a task, mode or setting it refuses."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  try:
    return env_mod.make(run["task"], mode=run["mode"], **kw, **env_overrides(run))
  except (ValueError, NotImplementedError) as e:
    err(str(e))


def task_and_reward(run: dict) -> tuple:
  """(tasks.Task, tasks.RewardConfig) of a run's task with its overrides (env.configs of env_overrides)."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  _, task, reward, _ = env_mod.configs(run["task"], run["mode"], **env_overrides(run))
  return task, reward


def env_info(env, run: dict) -> dict:
  """What a policy of `run` records about its env (DracoEnv.config_dict): in a population over tasks (--task A,B)
  the member's own task and reward, although every member steps the first task's env (DracoEnv.retask)."""
  return env.config_dict(*task_and_reward(run)) if run.get("tasks") else env.config_dict()


def stagger_reset(reset, keys, episode_length: int):
  """`reset(keys)` of a brax-wrapped env (EpisodeWrapper inside), with each env's step counter set to
  a draw in [0, episode_length) from its own key: brax's EpisodeWrapper then truncates that env's
  first episode after episode_length - draw steps (a truncation, so PPO bootstraps its value), and
  after it the envs reset out of phase. Without it every env starts at step 0 and the ones that
  survive reset together, so an update of a few steps per env sees one slice of the episode."""
  state = reset(keys)
  draw = jax.vmap(lambda k: jax.random.randint(jax.random.fold_in(k, 0x57A6), (), 0, episode_length))(keys)
  return state.replace(info={**state.info, "steps": draw.astype(state.info["steps"].dtype)})
