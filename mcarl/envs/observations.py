"""Observation parts of the joystick env: layout, scaling, noise and the history buffer.

``obs['state']`` (48) is the robot's own observation, in this order (``STATE_LAYOUT``):

=========  =====  ===========================================================================
slice      size   content
=========  =====  ===========================================================================
0:3        3      base angular velocity, base frame (rad/s) * ang_vel_scale (0.25)
3:6        3      gravity direction projected into the base frame (unit vector; (0,0,-1) level)
6:9        3      command (vx, vy, wz) * command_scale (2, 2, 0.25)
9:21       12     joint positions minus the default pose (rad) * dof_pos_scale (1)
21:33      12     joint velocities (rad/s) * dof_vel_scale (0.05)
33:45      12     previous action (the action applied in the step that produced this obs)
45:48      3      base linear velocity, base frame (m/s) * lin_vel_scale (2.0)
=========  =====  ===========================================================================

The base linear velocity is what legged_gym and mujoco_playground's Go1 joystick observe (a
real robot gets it from a state estimator). Without it the actor has no feedback on its own
speed: the actor sees ``state`` and the encoders' latents, not the history (only the adaptation
module does, and it regresses the 18 env factors, which hold no velocity). Measured: a 3M-step
CPU quickstart without it learned yaw-rate tracking (r_ang 0.36 -> 0.78) but no linear tracking
(r_lin flat at ~0.2, forward speed ~0 at every command). ``lin_vel_scale = 0`` gives the
strictly proprioceptive observation (zeros in 45:48) for experiments that want it.

Joint order FR, FL, RR, RL x (hip, thigh, calf). Scales and uniform noise amplitudes are the
legged_gym ones (obs_scales, noise_scales; noise amplitude = noise_scale * noise_level *
obs_scale, as legged_gym ``_get_noise_scale_vec``); command and action carry no noise.

``obs['history']`` (H, 45): the last H ``state`` observations, oldest first (``[-1]`` is the
current one); shifted by one on every step, and filled with the current observation at an
episode start.

``obs['privileged']`` (18): friction, restitution, payload, COM displacement (3), motor strength
(12), each mapped to [-1, 1] by its configured range (walk-these-ways' get_scale_shift).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

STATE_LAYOUT = {
    "ang_vel": slice(0, 3),
    "gravity": slice(3, 6),
    "command": slice(6, 9),
    "dof_pos": slice(9, 21),
    "dof_vel": slice(21, 33),
    "last_action": slice(33, 45),
    "lin_vel": slice(45, 48),
}
STATE_SIZE = 48

PRIVILEGED_LAYOUT = {
    "friction": slice(0, 1),
    "restitution": slice(1, 2),
    "payload": slice(2, 3),
    "com_displacement": slice(3, 6),
    "motor_strength": slice(6, 18),
}
PRIVILEGED_SIZE = 18


def normalise(x, low, high):
    """Affine map of [low, high] onto [-1, 1] (0 where low == high)."""
    low, high = jnp.asarray(low), jnp.asarray(high)
    span = jnp.where(high > low, high - low, 1.0)
    return jnp.where(high > low, 2.0 * (x - low) / span - 1.0, 0.0)


def noise_amplitudes(obs_cfg) -> np.ndarray:
    """Per-entry uniform noise half-width of the state observation (48,)."""
    amp = np.zeros(STATE_SIZE, np.float32)
    if obs_cfg.add_noise:
        lvl = obs_cfg.noise_level
        amp[STATE_LAYOUT["ang_vel"]] = obs_cfg.noise_ang_vel * lvl * obs_cfg.ang_vel_scale
        amp[STATE_LAYOUT["gravity"]] = obs_cfg.noise_gravity * lvl
        amp[STATE_LAYOUT["dof_pos"]] = obs_cfg.noise_dof_pos * lvl * obs_cfg.dof_pos_scale
        amp[STATE_LAYOUT["dof_vel"]] = obs_cfg.noise_dof_vel * lvl * obs_cfg.dof_vel_scale
        amp[STATE_LAYOUT["lin_vel"]] = obs_cfg.noise_lin_vel * lvl * obs_cfg.lin_vel_scale
    return amp


def state_obs(w_base, gravity, command, q_rel, qdot, last_action, v_base, obs_cfg, noise_amp,
              key):
    """The 48-D ``state`` observation (see the module table); ``noise_amp`` from
    ``noise_amplitudes``; ``key`` draws the uniform noise (unused when all amplitudes are 0)."""
    obs = jnp.concatenate([
        w_base * obs_cfg.ang_vel_scale,
        gravity,
        command * jnp.asarray(obs_cfg.command_scale, jnp.float32),
        q_rel * obs_cfg.dof_pos_scale,
        qdot * obs_cfg.dof_vel_scale,
        last_action,
        v_base * obs_cfg.lin_vel_scale,
    ])
    if np.any(noise_amp > 0):
        obs = obs + noise_amp * jax.random.uniform(key, (STATE_SIZE,), minval=-1.0, maxval=1.0)
    return jnp.clip(obs, -obs_cfg.clip, obs_cfg.clip)


def history_init(obs, length: int):
    """History at an episode start: ``length`` copies of the current observation."""
    return jnp.broadcast_to(obs, (length,) + obs.shape)


def history_push(history, obs):
    """Drop the oldest entry, append ``obs`` as the newest (index -1)."""
    return jnp.concatenate([history[1:], obs[None]], axis=0)


def privileged_obs(factors, factor_ranges):
    """The 18-D privileged observation: every env factor normalised to [-1, 1] by its range.

    ``factors``: dict friction (), restitution (), payload (), com_displacement (3),
    motor_strength (12); ``factor_ranges``: dict name -> (low, high).
    """
    parts = []
    for name in ("friction", "restitution", "payload", "com_displacement", "motor_strength"):
        lo, hi = factor_ranges[name]
        parts.append(jnp.atleast_1d(normalise(factors[name], lo, hi)))
    return jnp.concatenate(parts)
