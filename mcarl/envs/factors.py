"""Env factors (per-episode domain randomisation, observed by the teacher): sampling and their
effect on the physics.

Factors (walk-these-ways go1_config ``domain_rand``, its priv_observe_* set; NOTES.md):
friction (1), restitution (1), payload (1, kg), COM displacement (3, m), motor strength (12);
and the actuator / joint model (issue 10): joint damping, dry friction and armature scales
(3 each: hip, thigh, calf joints, multiplying the model's vendor-grade values, specs.py) and
the action latency (1, seconds); the foot-contact softness (1, in [0, 1]); and the body the
morphology vector does not describe (``BODY_NAMES``): trunk inertia scales (3), leg-link inertia
scales (3: hip, thigh, calf), leg-link COM shifts (3, m) and default-pose offsets (3, rad).

How each enters the System (``apply``):

* friction -> ``geom_friction[floor, 0]`` (and the feet). The floor has priority 1 in the
  generated MJCF, so MuJoCo/MJX use the floor's contact parameters for every foot contact.
* restitution e in [0, 1] -> contact damping ratio of the floor (and feet) ``geom_solref[:, 1]``.
  A MuJoCo contact is a linear spring-damper (time constant, damping ratio zeta); a damped
  oscillator released into contact rebounds with e = exp(-zeta pi / sqrt(1 - zeta^2)), so
  zeta = -ln e / sqrt(pi^2 + ln^2 e): e = 0 -> zeta = 1 (critically damped, MuJoCo's default),
  e -> 1 -> zeta -> 0. (Isaac Gym, where walk-these-ways randomises it, has a restitution
  coefficient; MuJoCo has none, so this is our mapping.) The default range is [0, 0.5], not
  walk-these-ways' [0, 1]: PhysX only bounces above 0.5 m/s (bounce_threshold_velocity), while
  a MuJoCo soft contact with zeta < ~0.15 (e > ~0.6) pumps energy into a PD-standing robot;
  measured here, a zero-action Go1 on e >= 0.8 bounces to 0.4 m and flips within 2 s.
* payload -> added to the trunk ``body_mass`` (inertia unchanged, as walk-these-ways' Isaac
  ``mass +=``); the qpos0 derived constants (invweight0, subtreemass) are not recomputed for it,
  as mujoco_playground's randomisers do not.
* COM displacement -> added to the trunk ``body_ipos``.
* motor strength (per joint) -> scales the PD actuator's Kp and Kd: ``gainprm[:, 0]``,
  ``biasprm[:, 1]``, ``biasprm[:, 2]`` (on top of the control vector's scalar motor strength,
  which systems' edit already applied). The torque limit (forcerange) is not scaled, as
  walk-these-ways scales the PD torque before clipping.
* damping / frictionloss / armature scale (per joint type, the same on the four legs) ->
  multiply the model's ``dof_damping``, ``dof_frictionloss``, ``dof_armature`` of the leg dofs.
  ``factors.damping_zero_prob`` of the episodes (``sample``) draw undamped joints (scales 0):
  the uniform draw alone almost never gives the undamped, low-armature joints of Mini
  Cheetah's model, on which every policy vibrates at 10-25 Hz (drawing them in training did
  not stop that, docs/results_notes.md; default 0).
  MJX makes friction-loss constraint rows only for dofs whose base-model frictionloss is
  non-zero (static), so the base model carries the spec's frictionloss (mjcf.to_mjcf default)
  and a scale of 0 gives a row with zero bound. Damping is integrated implicitly by MuJoCo's
  Euler integrator, so large damping is stable at dt 0.005. The armature's effect on the qpos0
  derived constant ``dof_invweight0`` (constraint regularisation only) is not recomputed, as
  mujoco_playground's armature randomiser does not.
* contact softness s in [0, 1] -> the floor's and feet's ``geom_solimp[:, :3]`` (dmin, dmax,
  width) interpolated linearly from MuJoCo's default (0.9, 0.95, 0.001) at s = 0 (a stiff
  contact: the generated models) to the vendor-grade foot of menagerie's Unitree models
  (MEN_GO1 / MEN_GO2 / MEN_A1 foot class: 0.015, 1, 0.031) at s = 1 (an impedance that starts
  near 0 and reaches 1 over 3 cm of penetration: soft, sinking feet). The floor has priority
  1, so its solimp is the contact's.
* trunk inertia scale (x, y, z) -> multiplies the trunk's ``body_inertia`` (principal moments).
  The morphology edit scales the base's trunk inertia with the mass ratio only; the four
  robots' own trunks differ from that by 0.91-1.17 per axis (Go2 up to 1.17, Mini Cheetah
  0.91 about y; ``python bench/body_gap.py``).
* leg inertia scale (hip, thigh, calf; the same on the four legs) -> multiplies those links'
  ``body_inertia``. The edit's stretch rule (rules.py) misses the robots' own links by 0.5-2.5x
  (Mini Cheetah's calf 0.5-0.6, A1's calf 2.5 about x / y; bench/body_gap.py).
* leg COM shift (hip, thigh, calf; m) -> added to those links' ``body_ipos``: the hip's along
  its lateral axis, outward positive (mirrored on the left legs), the thigh's and calf's along
  the link axis (z, up positive). Mini Cheetah's calf COM sits 0.043 m above, and its hip COM
  0.042 m outward of, the edit's.
* default-pose offset (front thigh, rear thigh, calf; rad) -> not a System leaf: added to the
  env's default pose (joystick.py), which the PD target, the joint-position observation, the
  stand-still reward and the episode's initial pose are relative to, as a robot whose declared
  default pose differs (Mini Cheetah's: rear thigh -0.2, calf -0.12 rad from Go1's).
  The body factors enter the privileged vector only where randomised (observations.py).
* latency -> not a System leaf: the env holds the previous PD target for the first
  ``round(latency / sim_dt)`` physics steps of each policy step (joystick.py).
"""
from __future__ import annotations

from typing import Dict, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mcarl.systems.specs import LEG_SIGNS, LEGS

BASE_NAMES = ("friction", "restitution", "payload", "com_displacement", "motor_strength",
              "damping", "frictionloss", "armature", "latency", "contact_softness")
# drawn from their own key (a fold of the episode's factor key), so the draws of BASE_NAMES
# stay those of runs written before these existed
BODY_NAMES = ("trunk_inertia", "leg_inertia", "leg_com", "default_pose")
NAMES = BASE_NAMES + BODY_NAMES
SHAPES = {"friction": (), "restitution": (), "payload": (), "com_displacement": (3,),
          "motor_strength": (12,), "damping": (3,), "frictionloss": (3,), "armature": (3,),
          "latency": (), "contact_softness": (), "trunk_inertia": (3,), "leg_inertia": (3,),
          "leg_com": (3,), "default_pose": (3,)}
# nominal value of each factor (no randomisation): the MJCF's own model
NOMINAL = {"friction": 1.0, "restitution": 0.0, "payload": 0.0, "com_displacement": 0.0,
           "motor_strength": 1.0, "damping": 1.0, "frictionloss": 1.0, "armature": 1.0,
           "latency": 0.0, "contact_softness": 0.0, "trunk_inertia": 1.0, "leg_inertia": 1.0,
           "leg_com": 0.0, "default_pose": 0.0}
# System leaves the factors write (names as sysbatch.leaf_names gives them).
FIELDS = ("geom_friction", "geom_solref", "body_mass", "body_ipos", "actuator_gainprm",
          "actuator_biasprm", "dof_damping", "dof_frictionloss", "dof_armature", "geom_solimp",
          "body_inertia")
SOLIMP_STIFF = (0.9, 0.95, 0.001)   # MuJoCo's default (dmin, dmax, width)
SOLIMP_SOFT = (0.015, 1.0, 0.031)   # menagerie's Unitree foot class (MEN_GO1, MEN_GO2, MEN_A1)


def ranges_from_config(fcfg) -> Dict[str, tuple]:
    return {n: (float(fcfg[n][0]), float(fcfg[n][1])) for n in NAMES}


NOMINAL_FRICTION = 1.0  # the generated floor's friction (legged_gym terrain friction)


def nominal(factor_ranges) -> Dict[str, jax.Array]:
    """Factors without randomisation: friction 1.0 (the MJCF floor's), restitution 0, payload 0,
    no COM shift, strength 1, the model's own joints (scales 1), no latency; each clipped into
    its configured range."""
    assert NOMINAL["friction"] == NOMINAL_FRICTION
    out = {}
    for n in NAMES:
        lo, hi = factor_ranges[n]
        out[n] = jnp.clip(jnp.full(SHAPES[n], NOMINAL[n], jnp.float32), lo, hi)
    return out


def sample(key, factor_ranges, damping_zero_prob: float = 0.0) -> Dict[str, jax.Array]:
    """Every factor uniform in its [low, high] (independently per component); then, with
    probability ``damping_zero_prob`` (one draw per episode, from its own fold of the key, so
    the other draws are unchanged), the damping scales are 0 on all three joint types: the
    undamped joints of a direct-drive-like leg (Mini Cheetah's model: 0.01 N m s/rad)."""
    keys = jax.random.split(key, len(BASE_NAMES))
    keys = list(keys) + list(jax.random.split(jax.random.fold_in(key, 1), len(BODY_NAMES)))
    out = {n: jax.random.uniform(k, SHAPES[n], jnp.float32, *factor_ranges[n])
           for n, k in zip(NAMES, keys)}
    if damping_zero_prob > 0:
        undamped = jax.random.uniform(jax.random.fold_in(key, 2)) < damping_zero_prob
        out["damping"] = jnp.where(undamped, jnp.zeros_like(out["damping"]), out["damping"])
    return out


def pose_offset(offset):
    """The 12 joint offsets (specs.LEGS x hip, thigh, calf) of a default-pose offset (front
    thigh, rear thigh, calf): no abduction offset; the legs as RobotSpec.default_qpos orders
    them."""
    front, rear, calf = offset[0], offset[1], offset[2]
    zero = jnp.zeros_like(front)
    out = []
    for leg in LEGS:
        out += [zero, front if LEG_SIGNS[leg][0] > 0 else rear, calf]
    return jnp.stack(out)


def restitution_to_dampratio(e):
    """Damping ratio of a linear spring-damper contact whose rebound coefficient is e."""
    e = jnp.asarray(e, jnp.float32)
    ln = jnp.log(jnp.clip(e, 1e-12, 1.0))
    return jnp.where(e > 0, -ln / jnp.sqrt(jnp.pi ** 2 + ln ** 2), 1.0)


def apply(fields: Dict[str, jax.Array], factors: Dict[str, jax.Array], *, trunk: int,
          contact_geoms: Sequence[int], actuators: Sequence[int],
          leg_dofs: Sequence[int], leg_bodies: Sequence[int],
          hip_side: Sequence[float]) -> Dict[str, jax.Array]:
    """The per-env System leaves ``fields`` (geom_friction, geom_solref, body_mass, body_ipos,
    actuator_gainprm, actuator_biasprm, dof_damping, dof_frictionloss, dof_armature, ...) with
    the factors applied (see module doc). ``leg_dofs``: the 12 leg dof addresses, FR, FL, RR, RL
    x (hip, thigh, calf); ``leg_bodies``: the 12 leg link bodies in the same order and
    ``hip_side``: +1 / -1 for a left / right leg (4), both needed for the body factors."""
    g = np.asarray(contact_geoms)
    a = np.asarray(actuators)
    d = np.asarray(leg_dofs)
    out = dict(fields)
    out["geom_friction"] = fields["geom_friction"].at[g, 0].set(factors["friction"])
    out["geom_solref"] = fields["geom_solref"].at[g, 1].set(
        restitution_to_dampratio(factors["restitution"]))
    out["body_mass"] = fields["body_mass"].at[trunk].add(factors["payload"])
    out["body_ipos"] = fields["body_ipos"].at[trunk].add(factors["com_displacement"])
    s = factors["motor_strength"]
    out["actuator_gainprm"] = fields["actuator_gainprm"].at[a, 0].multiply(s)
    out["actuator_biasprm"] = (fields["actuator_biasprm"].at[a, 1].multiply(s)
                               .at[a, 2].multiply(s))
    for name, leaf in (("damping", "dof_damping"), ("frictionloss", "dof_frictionloss"),
                       ("armature", "dof_armature")):
        out[leaf] = fields[leaf].at[d].multiply(jnp.tile(factors[name], 4))
    out["geom_solimp"] = fields["geom_solimp"].at[g, :3].set(
        solimp_of_softness(factors["contact_softness"]))
    inertia = fields["body_inertia"].at[trunk].multiply(factors["trunk_inertia"])
    lb = np.asarray(leg_bodies).reshape(4, 3)
    inertia = inertia.at[lb.reshape(-1)].multiply(
        jnp.repeat(jnp.tile(factors["leg_inertia"], 4), 3).reshape(12, 3))
    com = factors["leg_com"]
    side = jnp.asarray(hip_side, jnp.float32)
    out["body_inertia"] = inertia
    out["body_ipos"] = (out["body_ipos"].at[lb[:, 0], 1].add(side * com[0])
                        .at[lb[:, 1], 2].add(com[1]).at[lb[:, 2], 2].add(com[2]))
    return out


def solimp_of_softness(s):
    """(dmin, dmax, width) of a contact softness s in [0, 1] (module doc)."""
    s = jnp.asarray(s, jnp.float32)
    return (1.0 - s) * jnp.asarray(SOLIMP_STIFF, jnp.float32) + s * jnp.asarray(
        SOLIMP_SOFT, jnp.float32)


def latency_substeps(latency, sim_dt: float):
    """Physics steps (int32) the previous PD target is held for: round(latency / sim_dt)."""
    return jnp.round(jnp.asarray(latency, jnp.float32) / sim_dt).astype(jnp.int32)
