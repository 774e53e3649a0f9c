"""Named experiment configs (the paper's training tasks) and the reward weights of the MDP.

A `Task` says what is drawn per episode (command ranges, command changes, pushes, slope) and which
prior the residual is added to. `RewardConfig` holds the kernel weights and widths of
docs/REFERENCE.md §6.4 (the authors' values); `reward_config(task, mode)` picks the variant.
Speeds are m/s; angular-momentum errors are divided by m z_H inside the reward, so every kernel
width is a velocity (m/s), as in the authors' code.
"""

import dataclasses
import math

PUSH_SHORT = (350.0, 0.0175)  # force N, duration s
PUSH_LONG = (35.0, 1.0)
PUSH_PHASE_MAX = 0.9  # a push starts at t_step = U(0, PUSH_PHASE_MAX) T_s of a swing


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  """Weights (w_*) and kernel widths (s_*) of r_end / r_sw; Ker(e) = w exp(-(e / s)^2)."""

  alive: float = 0.3  # r_a
  w_lx: float = 1.5  # r_Lx at the switch (L_x vs offset -/+ main of the finished step)
  s_lx: float = math.sqrt(0.1)
  w_ly: float = 2.0  # r_Ly at the switch
  s_ly: float = 0.1
  w_yaw: float = 1.0  # r_gamma: torso yaw vs the finished step's heading
  s_yaw: float = 0.1
  w_zh: float = 1.0  # r_zH = -w |z_c - z_H|
  w_rp: float = 1.0  # r_phi = -w ||(roll, pitch)||^2
  w_lx_sym: float = 0.0  # LF: symmetric L_x over two switches, w exp(-((Lx_k+1 + Lx_k - 2 off)/mzh/s)^2)
  s_lx_sym: float = 0.01
  # Residual penalties (authors' code, not in the paper): -w ||a_xy||^p_xy, -w |a_yaw|^p_yaw, on the
  # scaled residual in m and rad, every RL step.
  w_res_xy: float = 1.0
  p_res_xy: float = 2.0
  w_res_yaw: float = 3.0
  p_res_yaw: float = 2.0
  # With a scripted law under the policy (train.ppo --residual-law): the share of the law's part of the residual the
  # two penalties see. 1: all of it, the residual as the controller gets it (law + correction); 0: the policy's
  # correction only, so the penalties pull the policy towards the law and not the law towards zero.
  res_on_law: float = 1.0
  # Intra-step (HF only).
  w_lx_sw: float = 0.01  # w exp(-e / s), e = max(0, |L_x - off| - main) / mzh (not squared)
  s_lx_sw: float = 0.01
  w_ly_sw: float = 0.005
  s_ly_sw: float = 0.2
  # Action smoothness Ker(||delta a|| / dt_plan), delta a = change of the target the swing follows.
  # The authors' width, 0.1 m/s, is 0.9 mm per 114 Hz step: far narrower than PPO's exploration
  # (sigma 0.3 = 15 mm), so it gives no gradient while training and the deterministic policy loses
  # it to small jitter. Here 20 times wider: 2 m/s = 17.5 mm per step.
  # The authors' released envs had the term at about exp(-100) = 0 (docs/REFERENCE.md §8.4).
  w_pi: float = 0.04
  s_pi: float = 2.0


HF_FORWARD = RewardConfig()
# Turning env of the authors (freq_env_turn_20_v4): bigger alive bonus and yaw term, narrower L_x.
# Its r_pi width (sqrt(0.001)) is widened by the same factor 20 as the forward one.
HF_TURNING = dataclasses.replace(HF_FORWARD, alive=2.0, w_yaw=1.5, w_lx=0.6, s_lx=0.05, w_pi=0.1,
                                 s_pi=20.0 * math.sqrt(0.001))
# Low-frequency env (rl_one_step): no intra-step terms, a symmetric-L_x term, non-squared penalties.
LF = dataclasses.replace(HF_FORWARD, w_ly=1.5, w_lx=0.0, w_lx_sym=0.75, w_res_xy=0.5, p_res_xy=1.0, w_res_yaw=2.0,
                         p_res_yaw=1.0, w_lx_sw=0.0, w_ly_sw=0.0, w_pi=0.0)

# Terms of r_end (at a switch) and r_sw (intra-step); res_* apply at every step.
END_TERMS = ("alive", "lx", "ly", "yaw", "z_h", "roll_pitch", "lx_sym")
SW_TERMS = ("lx_sw", "ly_sw", "smooth")
STEP_TERMS = ("res_xy", "res_yaw")
TERMS = END_TERMS + SW_TERMS + STEP_TERMS


@dataclasses.dataclass(frozen=True)
class Task:
  """What one episode draws. Ranges are uniform (lo, hi); commands are (vx, vy, yaw_rate)."""

  name: str
  vx: tuple = (0.0, 0.0)  # m/s (end-of-step CoM speed, L_y^des / (m z_H))
  vy: tuple = (0.0, 0.0)  # m/s (L_x^offset = -m z_H v_y)
  yaw_rate: tuple = (0.0, 0.0)  # rad/s
  cmd_change: tuple | None = None  # (min, max) s between command re-draws within an episode
  # 0: each component uniform in (lo, hi); n >= 2: one of n evenly spaced values lo ... hi (the authors'
  # forward task: L_y^des in {-25, -20, ..., 25} kg m^2/s, 11 levels of 0.185 m/s).
  cmd_levels: int = 0
  # Weight of the fast commands: a draw's density (uniform) or a level's probability (levels) grows as
  # exp(cmd_tilt |x|), x in [-1, 1] the command's place in its range (0: even; 2: the end levels of the
  # forward task twice as often as even, the standing level a quarter as often). Training only.
  cmd_tilt: float = 0.0
  cmd_onset: tuple = (0.0, 0.0)  # s: the command is zero until a time drawn in this range
  # Initial-state perturbation, drawn per episode (uniform in +-value): base xy velocity (m/s), base yaw
  # rate (rad/s), upper-body joint angles (rad). Every episode starts from a different state.
  init_base_vel: float = 0.0
  init_yaw_rate: float = 0.0
  init_upper_q: float = 0.0
  push: bool = False  # pushes of random type (short/long), direction (+-x, +-y) and timing
  push_gap: tuple = (1.0, 3.0)  # s from the end of a push (or the episode start) to the next one
  slope_deg: float = 0.0  # floor pitch drawn in [-slope_deg, slope_deg] (uphill and downhill)
  prior: str = "mpc"  # "mpc": residual on the MPC footstep; "none": the action is the footstep


# What every training task draws around the nominal start (eval.compare draws the same).
PERTURB = dict(cmd_onset=(0.0, 1.0), init_base_vel=0.1, init_yaw_rate=0.1, init_upper_q=0.1)
NO_PERTURB = dict(cmd_onset=(0.0, 0.0), init_base_vel=0.0, init_yaw_rate=0.0, init_upper_q=0.0)  # `make` overrides

TASKS = {
    # The authors' forward task: one of 11 speeds per episode, held (after the onset).
    "forward": Task("forward", vx=(-0.925, 0.925), cmd_levels=11, **PERTURB),
    # Uniform speeds re-drawn every 2-5 s (the paper's changing-command experiment, Fig. 4(b)).
    "forward-changing": Task("forward-changing", vx=(-0.925, 0.925), cmd_change=(2.0, 5.0), **PERTURB),
    # Beyond the paper: the forward task widened to +-1.2 m/s, 13 levels of 0.2 m/s.
    "forward-wide": Task("forward-wide", vx=(-1.2, 1.2), cmd_levels=13, **PERTURB),
    "lateral": Task("lateral", vy=(-0.83, 0.83), **PERTURB),
    "turning": Task("turning", yaw_rate=(-1.27, 1.27), **PERTURB),
    "push": Task("push", vx=(-0.3, 0.3), push=True, **PERTURB),
    "slope": Task("slope", vx=(-0.3, 0.3), slope_deg=11.5, **PERTURB),
    "no-mpc": Task("no-mpc", vx=(-0.925, 0.925), cmd_levels=11, prior="none", **PERTURB),
    # Beyond the paper, each drawn past where this MPC alone fails (docs/BASELINE.md; the paper's tasks above are the
    # reference): lateral beyond its 0.39 m/s saturation to the 1.0 m/s goal, yaw rates to 2.5 rad/s (this MPC alone
    # turns at 1.345), floors pitched to the initial-state table's 20 deg (this MPC alone walks 15-17.5). One
    # controller and action space with the paper's tasks: `train.ppo --task lateral-wide,turning-fast,push,slope-steep`.
    "lateral-wide": Task("lateral-wide", vy=(-1.0, 1.0), **PERTURB),
    "turning-fast": Task("turning-fast", yaw_rate=(-2.5, 2.5), **PERTURB),
    "slope-steep": Task("slope-steep", vx=(-0.3, 0.3), slope_deg=20.0, **PERTURB),
}
MODES = ("high", "low")
MAX_LEVELS = 32  # the most command levels a task may have (a tilted draw picks among this many slots)


def check_task(task: Task) -> Task:
  """The task, or a ValueError naming what is out of range."""
  if task.cmd_levels == 1 or not 0 <= task.cmd_levels <= MAX_LEVELS:
    raise ValueError(f"cmd_levels must be 0 (uniform) or 2..{MAX_LEVELS}, got {task.cmd_levels}")
  if not (task.cmd_tilt >= 0.0 and math.isfinite(task.cmd_tilt)):
    raise ValueError(f"cmd_tilt must be a finite number >= 0, got {task.cmd_tilt}")
  return task


def get_task(name: str) -> Task:
  """Task by name, with a clear error."""
  if name not in TASKS:
    raise ValueError(f"unknown task '{name}'; choose from {', '.join(TASKS)}")
  return TASKS[name]


def reward_config(task: Task, mode: str) -> RewardConfig:
  """Reward variant of the authors' code for this task and mode."""
  if mode == "low":
    return LF
  return HF_TURNING if task.name.startswith("turning") else HF_FORWARD
