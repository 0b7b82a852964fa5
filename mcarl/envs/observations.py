"""Observation parts of the joystick env: layout, scaling, noise and the history buffer.

``obs['state']`` (45) is what a robot measures (IMU, joint encoders, its own last action and the
operator's command), in this order (``STATE_LAYOUT``):

=========  =====  ===========================================================================
slice      size   content
=========  =====  ===========================================================================
0:3        3      base angular velocity, base frame (rad/s) * ang_vel_scale (0.25)
3:6        3      gravity direction projected into the base frame (unit vector; (0,0,-1) level)
6:9        3      command (vx, vy, wz) * command_scale (2, 2, 0.25)
9:21       12     joint positions minus the default pose (rad) * dof_pos_scale (1)
21:33      12     joint velocities (rad/s) * dof_vel_scale (0.05)
33:45      12     previous action (the action applied in the step that produced this obs)
=========  =====  ===========================================================================

No robot measures its body's linear velocity, so it is not in ``state`` (the deployed student
path reads only ``state``, ``history``, the clock and the morph / ctrl vectors). It is in the
teacher's ``privileged`` vector (walk-these-ways estimates body velocity from the history the
same way): the teacher's env-factor encoder puts it into the latent e_t, and the student's
adaptation module, regressing e_t from the history, learns to estimate it. (With the velocity
nowhere in the actor's input, a 3M-step CPU quickstart learned no linear tracking.)

Joint order FR, FL, RR, RL x (hip, thigh, calf). Scales and uniform noise amplitudes are the
legged_gym ones (obs_scales, noise_scales; noise amplitude = noise_scale * noise_level *
obs_scale, as legged_gym ``_get_noise_scale_vec``); command and action carry no noise.

``obs['history']`` (H, 45): the last H ``state`` observations, oldest first (``[-1]`` is the
current one); shifted by one on every step, and filled with the current observation at an
episode start.

``obs['privileged']`` (32): the env factors (factors.py) friction, restitution, payload, COM
displacement (3), motor strength (12), joint damping / frictionloss / armature scales (3 each),
action latency, foot-contact softness, each mapped to [-1, 1] by its configured range (walk-these-ways'
get_scale_shift; a factor with an empty range is 0); then the base linear velocity in the base
frame (m/s) * lin_vel_scale, noiseless (``PRIVILEGED_LAYOUT``); then, each only where its
range is more than a point, the body factors (factors.BODY_NAMES: trunk / leg inertia scales,
leg COM shifts, default-pose offsets; ``privileged_layout``), so a run without them keeps the
32-D layout its networks were built for.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mcarl.systems import morphology

STATE_LAYOUT = {
    "ang_vel": slice(0, 3),
    "gravity": slice(3, 6),
    "command": slice(6, 9),
    "dof_pos": slice(9, 21),
    "dof_vel": slice(21, 33),
    "last_action": slice(33, 45),
}
STATE_SIZE = 45

PRIVILEGED_LAYOUT = {
    "friction": slice(0, 1),
    "restitution": slice(1, 2),
    "payload": slice(2, 3),
    "com_displacement": slice(3, 6),
    "motor_strength": slice(6, 18),
    "damping": slice(18, 21),
    "frictionloss": slice(21, 24),
    "armature": slice(24, 27),
    "latency": slice(27, 28),
    "contact_softness": slice(28, 29),
    "lin_vel": slice(29, 32),
}
PRIVILEGED_SIZE = 32
FACTOR_NAMES = tuple(k for k in PRIVILEGED_LAYOUT if k != "lin_vel")
BODY_SIZES = {"trunk_inertia": 3, "leg_inertia": 3, "leg_com": 3, "default_pose": 3}


def body_factors(factor_ranges):
    """The body factors (in BODY_SIZES order) that enter the privileged vector: the randomised
    ones (a range wider than a point)."""
    return tuple(n for n in BODY_SIZES
                 if n in factor_ranges and factor_ranges[n][1] > factor_ranges[n][0])


def privileged_layout(factor_ranges):
    """(layout name -> slice, size) of the privileged vector of these factor ranges:
    ``PRIVILEGED_LAYOUT``, then the randomised body factors."""
    layout, i = dict(PRIVILEGED_LAYOUT), PRIVILEGED_SIZE
    for n in body_factors(factor_ranges):
        layout[n] = slice(i, i + BODY_SIZES[n])
        i += BODY_SIZES[n]
    return layout, i


def noise_amplitudes(obs_cfg) -> np.ndarray:
    """Per-entry uniform noise half-width of the state observation (45,)."""
    amp = np.zeros(STATE_SIZE, np.float32)
    if obs_cfg.add_noise:
        lvl = obs_cfg.noise_level
        amp[STATE_LAYOUT["ang_vel"]] = obs_cfg.noise_ang_vel * lvl * obs_cfg.ang_vel_scale
        amp[STATE_LAYOUT["gravity"]] = obs_cfg.noise_gravity * lvl
        amp[STATE_LAYOUT["dof_pos"]] = obs_cfg.noise_dof_pos * lvl * obs_cfg.dof_pos_scale
        amp[STATE_LAYOUT["dof_vel"]] = obs_cfg.noise_dof_vel * lvl * obs_cfg.dof_vel_scale
    return amp


def state_obs(w_base, gravity, command, q_rel, qdot, last_action, obs_cfg, noise_amp, key):
    """The 45-D ``state`` observation (see the module table); ``noise_amp`` from
    ``noise_amplitudes``; ``key`` draws the uniform noise (unused when all amplitudes are 0)."""
    obs = jnp.concatenate([
        w_base * obs_cfg.ang_vel_scale,
        gravity,
        command * jnp.asarray(obs_cfg.command_scale, jnp.float32),
        q_rel * obs_cfg.dof_pos_scale,
        qdot * obs_cfg.dof_vel_scale,
        last_action,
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


def privileged_obs(factors, factor_ranges, v_base, lin_vel_scale):
    """The privileged observation (32-D, ``privileged_layout``): every env factor normalised to
    [-1, 1] by its range, then the base-frame linear velocity ``v_base`` (3) *
    ``lin_vel_scale``, then the randomised body factors normalised the same way.

    ``factors``: dict of the env factors (factors.NAMES); ``factor_ranges``: dict name ->
    (low, high).
    """
    parts = []
    for name in FACTOR_NAMES:
        lo, hi = factor_ranges[name]
        parts.append(jnp.atleast_1d(morphology.normalise(factors[name], lo, hi)))
    parts.append(jnp.asarray(v_base, jnp.float32) * lin_vel_scale)
    for name in body_factors(factor_ranges):
        lo, hi = factor_ranges[name]
        parts.append(jnp.atleast_1d(morphology.normalise(factors[name], lo, hi)))
    return jnp.concatenate(parts)
