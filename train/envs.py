"""The training env of a run, shared by train.ppo and train.apg: env.make's overrides from the run's settings and
the staggered first episodes (--stagger)."""

import jax

from train.run_config import coerce


def env_overrides(run) -> dict:
  """env.make overrides of a run (a train.run_config.RunConfig, or config.json's dict of one): episode length,
  RL-only prior, controller, reward and MJX solver (runs written before --ctrl / --reward / --mjx-iterations
  existed give the defaults: run_config.LEGACY)."""
  from mjx_draco import controller  # pylint: disable=import-outside-toplevel

  run = coerce(run)
  over = dict(episode_length=run.episode_length, ctrl_cfg=controller.config_with(run.ctrl),
              solver_iterations=run.solver_iterations,
              solver_ls_iterations=run.solver_ls_iterations)
  over.update(run.reward)  # RewardConfig fields (train.ppo --reward)
  if run.residual_law:
    over["residual_law"] = tuple(run.residual_law)
  if run.components:
    over["action_components"] = tuple(run.components)
  if run.cmd_tilt:
    over["cmd_tilt"] = float(run.cmd_tilt)
  if run.action_filter != 1.0:
    over["action_filter"] = float(run.action_filter)
  if run.no_mpc:
    over["prior"] = "none"
  if run.physics != "jax":  # MuJoCo Warp: the contact buffer of every env the program steps (policies x envs + probes)
    from train.run_folder import member_runs  # pylint: disable=import-outside-toplevel

    envs = run.ppo.num_envs if run.ppo is not None else 0
    over.update(physics=run.physics, warp_worlds=len(member_runs(run)) * (envs + 2 * run.probe_envs))
  return over


def make_env(run, err, **kw):
  """The run's env (env.make with `env_overrides` and kw); `err(msg)` reports a task, mode or setting it refuses."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  run = coerce(run)
  try:
    return env_mod.make(run.task, mode=run.mode, **kw, **env_overrides(run))
  except (ValueError, NotImplementedError) as e:
    err(str(e))


def task_and_reward(run) -> tuple:
  """(tasks.Task, tasks.RewardConfig) of a run's task with its overrides (env.configs of env_overrides)."""
  from mjx_draco import env as env_mod  # pylint: disable=import-outside-toplevel

  run = coerce(run)
  _, task, reward, _ = env_mod.configs(run.task, run.mode, **env_overrides(run))
  return task, reward


def env_info(env, run) -> dict:
  """What a policy of `run` records about its env (DracoEnv.config_dict): in a population over tasks (--task A,B)
  the member's own task and reward, although every member steps the first task's env (DracoEnv.retask)."""
  return env.config_dict(*task_and_reward(run)) if coerce(run).tasks else env.config_dict()


def stagger_reset(reset, keys, episode_length: int):
  """`reset(keys)` of a brax-wrapped env (EpisodeWrapper inside), with each env's step counter set to
  a draw in [0, episode_length) from its own key: brax's EpisodeWrapper then truncates that env's
  first episode after episode_length - draw steps (a truncation, so PPO bootstraps its value), and
  after it the envs reset out of phase. Without it every env starts at step 0 and the ones that
  survive reset together, so an update of a few steps per env sees one slice of the episode."""
  state = reset(keys)
  draw = jax.vmap(lambda k: jax.random.randint(jax.random.fold_in(k, 0x57A6), (), 0, episode_length))(keys)
  return state.replace(info={**state.info, "steps": draw.astype(state.info["steps"].dtype)})
