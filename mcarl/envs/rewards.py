"""Reward terms of the McARL joystick task, one small pure function each.

Every function maps the quantities of ONE env (no batch axis; vmap for batches) to a scalar. Each
returns the *raw* term, without its scale; scales (and signs) live in the config
(``config.rewards.scales``), and the env multiplies every scaled term by the policy step
``dt = sim_dt * decimation = 0.02 s`` as legged_gym / walk-these-ways do in
``_prepare_reward_function`` (``reward_scales[key] *= self.dt``), so a scale means "per second".

Reading of the paper's reward table (mcarl_paper.tex, Table "Reward structure"):

* ``r_lin = 3 * exp(-||v_xy - v_xy^cmd||^2 / sigma)`` with weight 3.0. The "3" in the formula and
  the weight 3.0 are read as the SAME factor written twice: the function returns
  ``exp(-err / sigma)`` in [0, 1] and the scale is 3.0 (so the total is 3 exp(.), not 9 exp(.)).
  Same for ``r_ang`` (printed with the linear formula; read as ``exp(-(w_z - w_z^cmd)^2/sigma)``,
  see NOTES.md) and ``r_action_rate`` ("0.2 * ||a_t - a_{t-1}||^2" with weight 0.2 -> raw
  ``||a_t - a_{t-1}||^2``, scale -0.2).
* ``r_energy_efficiency = -| sum tau qdot / (||v_xy|| dt + eps) |`` with weight 1e-7: the function
  returns the magnitude (>= 0) and the scale carries the sign (-1e-7).
* ``r_base_height = 2 (h - h_target)^2`` has no weight in the paper; the scale is taken from
  walk-these-ways go1_config (-30), so the function returns ``(h - h_target)^2`` as legged_gym
  does and the paper's factor 2 is NOT applied (it would double count with a sourced scale).
* All other formulas are the legged_gym / walk-these-ways ones (legged_gym
  envs/base/legged_robot.py ``_reward_*``, walk-these-ways go1_gym/envs/rewards/corl_rewards.py),
  which the paper's table transcribes.
"""
from __future__ import annotations

import jax.numpy as jnp

# ----------------------------------------------------------------------------- task rewards


def tracking_lin_vel(v_xy, cmd_xy, sigma):
    """exp(-||v_xy - cmd_xy||^2 / sigma); v_xy is the base linear velocity in the base frame."""
    err = jnp.sum(jnp.square(v_xy - cmd_xy))
    return jnp.exp(-err / sigma)


def tracking_ang_vel(w_z, cmd_wz, sigma):
    """exp(-(w_z - cmd_wz)^2 / sigma); w_z is the base yaw rate in the base frame."""
    return jnp.exp(-jnp.square(w_z - cmd_wz) / sigma)


# Fine tracking (``tracking_lin_vel_fine`` / ``tracking_ang_vel_fine``, not in the paper): the
# same two kernels at ``rewards.tracking_sigma_fine`` (0.02) besides the paper's sigma 0.25. At
# 0.25 the kernel pays 0.94-1.0 of its maximum at the errors the policies are left with (a yaw
# rate 0.02-0.12 rad/s off, i.e. 10-57 deg of heading in 8 s; 0.05-0.15 m/s of sideways drift;
# a 1.5 m/s command walked at 1.1-1.3 m/s), so almost nothing asks for better
# (docs/results_notes.md, "Heading drift at zero command: the reward cannot see it"); at 0.02
# an error of 0.1 pays 0.61, 0.2 pays 0.14. Unlike the integrated-error terms (heading, drift)
# the quantities are observed (the gyro's yaw rate; the velocity the history shows). The
# curriculum reads only the paper's two terms. Measured at 1.0 each on qs36's two seeds
# (runs/fine): a steeper speed response (0.80-0.86 against 0.63-0.73), the walking heading
# tighter, but more heading drift at a zero command (6-39 deg in 8 s against 2-16) and one
# seed better, one worse on the grid; off by default (docs/results_notes.md).


# ----------------------------------------------------------------- augmented auxiliary rewards


def feet_air_time(air_time, first_contact, cmd_xy, target=0.5, min_command=0.1):
    """sum_feet (air_time - target) * first_contact, only while ||cmd_xy|| > min_command.

    ``air_time`` is each foot's time since it left the ground, read at the step where it lands
    (``first_contact``), as in legged_gym ``_reward_feet_air_time`` (target 0.5 s, command gate 0.1
    m/s). The paper's table writes the indicator as I_contact; legged_gym's first-contact form is
    used because a plain contact indicator would pay (air_time - 0.5) on every stance step.
    """
    rew = jnp.sum((air_time - target) * first_contact)
    return rew * (jnp.linalg.norm(cmd_xy) > min_command)


def energy(tau, qdot):
    """sum_i tau_i qdot_i (mechanical joint power, W; signed, as in the paper's table)."""
    return jnp.sum(tau * qdot)


def energy_efficiency(tau, qdot, v_xy, dt, eps):
    """|sum_i tau_i qdot_i / (||v_xy|| dt + eps)|: power per distance covered in one policy step.

    The paper's term is the negative of this (weight 1e-7): the scale carries the sign.
    ``eps`` (m) keeps it finite at standstill; the paper gives no value (config).
    """
    return jnp.abs(jnp.sum(tau * qdot) / (jnp.linalg.norm(v_xy) * dt + eps))


# --------------------------------------------------------------------- fixed auxiliary rewards


def lin_vel_z(v_z):
    """v_z^2 (base vertical velocity, base frame)."""
    return jnp.square(v_z)


def ang_vel_xy(w_xy):
    """||w_xy||^2 (base roll and pitch rates, base frame)."""
    return jnp.sum(jnp.square(w_xy))


def orientation(gravity_xy):
    """||g_xy||^2 of the unit gravity vector projected into the base frame (0 when level)."""
    return jnp.sum(jnp.square(gravity_xy))


def base_height(h, target):
    """(h - target)^2 with h the base height above the flat floor (see module doc on the 2)."""
    return jnp.square(h - target)


def torques(tau):
    """||tau||^2 over the 12 joint torques (N m)."""
    return jnp.sum(jnp.square(tau))


def dof_vel(qdot):
    """||qdot||^2 over the 12 joint velocities."""
    return jnp.sum(jnp.square(qdot))


def dof_acc(qdot, last_qdot, dt):
    """||(qdot_t - qdot_{t-1}) / dt||^2, dt the policy step (legged_gym uses self.dt)."""
    return jnp.sum(jnp.square((qdot - last_qdot) / dt))


def action_rate(action, last_action):
    """||a_t - a_{t-1}||^2."""
    return jnp.sum(jnp.square(action - last_action))


def collision(in_contact):
    """Number of penalised bodies in contact: sum I(||F|| > 0.1).

    The env passes a contact indicator per penalised body (thigh, calf). With feet-only collisions
    those bodies have no contact force, so the env derives the indicator geometrically (lowest
    point of the body's collision geom below the floor); see joystick.py.
    """
    return jnp.sum(in_contact.astype(jnp.float32))


def termination(reset, timeout):
    """I(reset) * not I(timeout): 1 on a real failure, 0 on a time-out or while running."""
    return (reset & ~timeout).astype(jnp.float32)


def survival(reset, timeout):
    """not (I(reset) * not I(timeout)): 1 on every step that does not end in failure."""
    return 1.0 - termination(reset, timeout)


def dof_pos_limits(q, low, high):
    """sum_i max(0, low_i - q_i, q_i - high_i) (the soft limits are passed in as low/high)."""
    return jnp.sum(jnp.maximum(low - q, 0.0) + jnp.maximum(q - high, 0.0))


def soft_limits(low, high, soft):
    """legged_gym's soft position limits: the range shrunk about its middle by ``soft``."""
    mid, half = 0.5 * (low + high), 0.5 * (high - low) * soft
    return mid - half, mid + half


def dof_vel_limits(qdot, qdot_max):
    """sum_i clip(|qdot_i| - qdot_max_i, 0, 1)."""
    return jnp.sum(jnp.clip(jnp.abs(qdot) - qdot_max, 0.0, 1.0))


def torque_limits(tau, tau_max):
    """sum_i max(0, |tau_i| - tau_max_i)."""
    return jnp.sum(jnp.maximum(jnp.abs(tau) - tau_max, 0.0))


def commanded(cmd, min_command=0.1):
    """Whether a command (vx, vy, wz) asks for motion: ||cmd_xy|| or |cmd_wz| above
    ``min_command`` (the gate of the gait clock's foot targets and of ``stand_still``)."""
    return (jnp.linalg.norm(cmd[:2]) > min_command) | (jnp.abs(cmd[2]) > min_command)


def stand_still(q, q_default, cmd, min_command=0.1):
    """sum_i |q_i - q_default_i| while no command is given: ||cmd_xy|| and |cmd_wz| both at
    most min_command (legged_gym's threshold 0.1; the gait clock's foot targets' gate).
    legged_gym gates on ||cmd_xy|| alone, which would also hold the pose while turning in
    place; mujoco_playground's Go1 joystick gates on the whole command's norm (< 0.01) and
    trains this term at scale -1.0."""
    return jnp.sum(jnp.abs(q - q_default)) * jnp.logical_not(commanded(cmd, min_command))


def stumble(foot_forces):
    """I(any foot has ||F_xy|| > 5 |F_z|); foot_forces (4, 3) in the world frame (flat floor)."""
    f_xy = jnp.linalg.norm(foot_forces[:, :2], axis=-1)
    return jnp.any(f_xy > 5.0 * jnp.abs(foot_forces[:, 2])).astype(jnp.float32)


def feet_contact_forces(foot_forces, max_force):
    """sum_feet max(0, ||F|| - max_force); legged_gym max_contact_force = 100 N."""
    return jnp.sum(jnp.maximum(jnp.linalg.norm(foot_forces, axis=-1) - max_force, 0.0))


def drift_error_update(err, v_xy, cmd_xy, dt, clip):
    """The integrated body-frame velocity error (m, 2) after one policy step: err + (v_xy -
    cmd_xy) dt, each component clipped to [-clip, clip] (the distance the robot has crept or
    crabbed against its command since the episode started, in its own frame)."""
    return jnp.clip(err + (v_xy - cmd_xy) * dt, -clip, clip)


def drift(err, sigma):
    """exp(-||err||^2 / sigma) of the integrated velocity error (``drift_error_update``). Not in
    the paper, legged_gym or walk-these-ways: as for ``heading``, their per-step kernel pays
    0.85-0.99 at the 0.05-0.2 m/s creep and sideways drift our policies had at zero command."""
    return jnp.exp(-jnp.sum(jnp.square(err)) / sigma)


def heading_error_update(err, w_z, cmd_wz, dt, clip):
    """The integrated yaw-rate error (rad) after one policy step: err + (w_z - cmd_wz) dt,
    clipped to [-clip, clip]. It is the heading the robot has gained or lost against the
    heading its yaw-rate command asks for since the episode started; the clip keeps it
    recoverable (a robot that turned the wrong way long ago is not punished forever)."""
    return jnp.clip(err + (w_z - cmd_wz) * dt, -clip, clip)


def heading(err, sigma):
    """exp(-err^2 / sigma) of the integrated yaw-rate error (``heading_error_update``).

    Not in the paper, legged_gym or walk-these-ways. Their per-step kernel exp(-(w_z -
    w_z^cmd)^2 / 0.25) pays 0.94-1.0 of its maximum at the 0.02-0.12 rad/s mean yaw-rate
    errors our policies had at zero command (docs/results_notes.md, "Heading drift"), while
    those errors turn the robot 10-57 deg in 8 s. The integral exposes a constant bias that
    the gait's own yaw oscillation hides in the per-step error; every quantity in it is
    measured on a robot (gyro yaw rate, the command)."""
    return jnp.exp(-jnp.square(err) / sigma)


def feet_phase(foot_z, foot_z_target, sigma):
    """exp(-sum_feet (z - z*)^2 / sigma): foot heights against the gait clock's targets (a
    half-sine swing, 0 in stance; see the env config's ``gait`` section). Not a paper term: a
    periodic-reward shaping in the spirit of walk-these-ways' contact-schedule rewards."""
    return jnp.exp(-jnp.sum(jnp.square(foot_z - foot_z_target)) / sigma)


def feet_phase_error(foot_z, foot_z_target, sigma):
    """1 - feet_phase, in [0, 1]: the same gait-clock score as a cost (scale < 0), the sign
    walk-these-ways gives its gait terms (tracking_contacts_shaped_force / _vel are in [-1, 0]):
    a policy is not paid for stepping in place, it pays less for stepping in time."""
    return 1.0 - feet_phase(foot_z, foot_z_target, sigma)


# The order in which the env evaluates and reports the terms (metrics keys).
TERMS = (
    "tracking_lin_vel", "tracking_ang_vel", "feet_air_time", "energy", "energy_efficiency",
    "lin_vel_z", "ang_vel_xy", "orientation", "base_height", "torques", "dof_vel", "dof_acc",
    "action_rate", "collision", "termination", "survival", "dof_pos_limits", "dof_vel_limits",
    "torque_limits", "stand_still", "stumble", "feet_contact_forces", "feet_phase", "heading",
    "drift", "feet_phase_error", "tracking_lin_vel_fine", "tracking_ang_vel_fine",
)


def all_terms(q: dict, params: dict, active=None) -> dict:
    """The raw terms from a dict of per-env quantities ``q`` and reward parameters ``params``.

    ``q`` keys: v_base (3), w_base (3), gravity (3), cmd (3), height, height_target, tau (12),
    qdot (12), last_qdot (12), q (12), q_default (12), q_low/q_high (12, soft limits), qdot_max
    (12), tau_max (12), action (12), last_action (12), air_time (4), first_contact (4),
    foot_forces (4, 3), collision_contact (k,) bool, reset, timeout (bool), foot_z (4),
    foot_z_target (4), heading_error (the integrated yaw-rate error after this step),
    drift_error (2, the integrated body-frame velocity error after this step).
    ``params`` keys: tracking_sigma, tracking_sigma_fine, dt, energy_eps,
    feet_air_time_target, min_command, max_contact_force, gait_sigma, heading_sigma,
    drift_sigma.
    ``active``: the terms to compute (default all of TERMS); the others are left out of the
    traced program (``active_terms``: the env computes only terms with a non-zero scale, and
    always the two tracking terms, which the curriculum reads).
    """
    cmd_xy = q["cmd"][:2]
    fns = {
        "tracking_lin_vel": lambda: tracking_lin_vel(q["v_base"][:2], cmd_xy,
                                                     params["tracking_sigma"]),
        "tracking_ang_vel": lambda: tracking_ang_vel(q["w_base"][2], q["cmd"][2],
                                                     params["tracking_sigma"]),
        "feet_air_time": lambda: feet_air_time(q["air_time"], q["first_contact"], cmd_xy,
                                               params["feet_air_time_target"],
                                               params["min_command"]),
        "energy": lambda: energy(q["tau"], q["qdot"]),
        "energy_efficiency": lambda: energy_efficiency(q["tau"], q["qdot"], q["v_base"][:2],
                                                       params["dt"], params["energy_eps"]),
        "lin_vel_z": lambda: lin_vel_z(q["v_base"][2]),
        "ang_vel_xy": lambda: ang_vel_xy(q["w_base"][:2]),
        "orientation": lambda: orientation(q["gravity"][:2]),
        "base_height": lambda: base_height(q["height"], q["height_target"]),
        "torques": lambda: torques(q["tau"]),
        "dof_vel": lambda: dof_vel(q["qdot"]),
        "dof_acc": lambda: dof_acc(q["qdot"], q["last_qdot"], params["dt"]),
        "action_rate": lambda: action_rate(q["action"], q["last_action"]),
        "collision": lambda: collision(q["collision_contact"]),
        "termination": lambda: termination(q["reset"], q["timeout"]),
        "survival": lambda: survival(q["reset"], q["timeout"]),
        "dof_pos_limits": lambda: dof_pos_limits(q["q"], q["q_low"], q["q_high"]),
        "dof_vel_limits": lambda: dof_vel_limits(q["qdot"], q["qdot_max"]),
        "torque_limits": lambda: torque_limits(q["tau"], q["tau_max"]),
        "stand_still": lambda: stand_still(q["q"], q["q_default"], q["cmd"],
                                           params["min_command"]),
        "stumble": lambda: stumble(q["foot_forces"]),
        "feet_contact_forces": lambda: feet_contact_forces(q["foot_forces"],
                                                           params["max_contact_force"]),
        "feet_phase": lambda: feet_phase(q["foot_z"], q["foot_z_target"], params["gait_sigma"]),
        "heading": lambda: heading(q["heading_error"], params["heading_sigma"]),
        "drift": lambda: drift(q["drift_error"], params["drift_sigma"]),
        "feet_phase_error": lambda: feet_phase_error(q["foot_z"], q["foot_z_target"],
                                                     params["gait_sigma"]),
        # the tracking kernels again at a small sigma (not in the paper): "Fine tracking" above
        "tracking_lin_vel_fine": lambda: tracking_lin_vel(q["v_base"][:2], cmd_xy,
                                                          params["tracking_sigma_fine"]),
        "tracking_ang_vel_fine": lambda: tracking_ang_vel(q["w_base"][2], q["cmd"][2],
                                                          params["tracking_sigma_fine"]),
    }
    keys = TERMS if active is None else tuple(k for k in TERMS if k in active)
    return {k: fns[k]() for k in keys}


def active_terms(scales: dict) -> tuple:
    """The terms worth computing: a non-zero scale, plus the two tracking terms (the
    curriculum's r_lin / r_ang are their raw episode means whatever their scales)."""
    return tuple(k for k in TERMS if scales[k] != 0.0
                 or k in ("tracking_lin_vel", "tracking_ang_vel"))


def combine(terms: dict, scales: dict, dt, only_positive: bool, negative_sigma: float = 0.0):
    """Total reward and the scaled per-term rewards (a term missing from ``terms``, one left out
    by ``all_terms(active=...)``, must have scale 0 and counts as 0; a NaN in such a term can
    no longer reach the reward, as 0 * NaN did).

    ``reward_k = scale_k * dt * term_k``; the total is over all terms except termination:

    * ``negative_sigma == 0``: their sum, clipped at 0 when ``only_positive`` (legged_gym /
      walk-these-ways ``only_positive_rewards``);
    * ``negative_sigma > 0``: walk-these-ways' ``only_positive_rewards_ji22_style``,
      ``P * exp(N / negative_sigma)`` with P the sum of the positive scaled terms and N of the
      negative ones (walk-these-ways splits by the sign of a scaled term's sum over the batch;
      here by its sign in this env, the same split for every term of one sign, i.e. all but
      feet_air_time): the costs scale the pay down instead of cancelling it, so the total is
      never 0 while anything is earned (its scripts/train.py: sigma_rew_neg 0.02);

    then the termination term is added, after the clip, as legged_gym ``compute_reward`` does.
    """
    missing = [k for k in TERMS if k not in terms and scales[k] != 0.0]
    if missing:
        raise KeyError(f"rewards.combine: terms {missing} have non-zero scales but were not "
                       "computed (all_terms(active=...) must include every non-zero scale)")
    zero = jnp.zeros((), jnp.float32)
    scaled = {k: scales[k] * dt * terms[k] if k in terms else zero for k in TERMS}
    if negative_sigma > 0:
        pos = sum(jnp.maximum(v, 0.0) for k, v in scaled.items() if k != "termination")
        neg = sum(jnp.minimum(v, 0.0) for k, v in scaled.items() if k != "termination")
        total = pos * jnp.exp(neg / negative_sigma)
    else:
        total = sum(v for k, v in scaled.items() if k != "termination")
        if only_positive:
            total = jnp.maximum(total, 0.0)
    return total + scaled["termination"], scaled
