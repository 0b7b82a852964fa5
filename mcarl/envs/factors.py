"""Env factors (per-episode domain randomisation, observed by the teacher): sampling and their
effect on the physics.

Factors (walk-these-ways go1_config ``domain_rand``, its priv_observe_* set; NOTES.md):
friction (1), restitution (1), payload (1, kg), COM displacement (3, m), motor strength (12);
and the actuator / joint model (issue 10): joint damping, dry friction and armature scales
(3 each: hip, thigh, calf joints, multiplying the model's vendor-grade values, specs.py) and
the action latency (1, seconds); the foot-contact softness (1, in [0, 1]).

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
* latency -> not a System leaf: the env holds the previous PD target for the first
  ``round(latency / sim_dt)`` physics steps of each policy step (joystick.py).
"""
from __future__ import annotations

from typing import Dict, Sequence

import jax
import jax.numpy as jnp
import numpy as np

NAMES = ("friction", "restitution", "payload", "com_displacement", "motor_strength",
         "damping", "frictionloss", "armature", "latency", "contact_softness")
SHAPES = {"friction": (), "restitution": (), "payload": (), "com_displacement": (3,),
          "motor_strength": (12,), "damping": (3,), "frictionloss": (3,), "armature": (3,),
          "latency": (), "contact_softness": ()}
# nominal value of each factor (no randomisation): the MJCF's own model
NOMINAL = {"friction": 1.0, "restitution": 0.0, "payload": 0.0, "com_displacement": 0.0,
           "motor_strength": 1.0, "damping": 1.0, "frictionloss": 1.0, "armature": 1.0,
           "latency": 0.0, "contact_softness": 0.0}
# System leaves the factors write (names as sysbatch.leaf_names gives them).
FIELDS = ("geom_friction", "geom_solref", "body_mass", "body_ipos", "actuator_gainprm",
          "actuator_biasprm", "dof_damping", "dof_frictionloss", "dof_armature", "geom_solimp")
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


def sample(key, factor_ranges) -> Dict[str, jax.Array]:
    """Every factor uniform in its [low, high] (independently per component)."""
    keys = jax.random.split(key, len(NAMES))
    return {n: jax.random.uniform(k, SHAPES[n], jnp.float32, *factor_ranges[n])
            for n, k in zip(NAMES, keys)}


def restitution_to_dampratio(e):
    """Damping ratio of a linear spring-damper contact whose rebound coefficient is e."""
    e = jnp.asarray(e, jnp.float32)
    ln = jnp.log(jnp.clip(e, 1e-12, 1.0))
    return jnp.where(e > 0, -ln / jnp.sqrt(jnp.pi ** 2 + ln ** 2), 1.0)


def apply(fields: Dict[str, jax.Array], factors: Dict[str, jax.Array], *, trunk: int,
          contact_geoms: Sequence[int], actuators: Sequence[int],
          leg_dofs: Sequence[int]) -> Dict[str, jax.Array]:
    """The per-env System leaves ``fields`` (geom_friction, geom_solref, body_mass, body_ipos,
    actuator_gainprm, actuator_biasprm, dof_damping, dof_frictionloss, dof_armature, ...) with
    the factors applied (see module doc). ``leg_dofs``: the 12 leg dof addresses, FR, FL, RR, RL
    x (hip, thigh, calf)."""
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
    return out


def solimp_of_softness(s):
    """(dmin, dmax, width) of a contact softness s in [0, 1] (module doc)."""
    s = jnp.asarray(s, jnp.float32)
    return (1.0 - s) * jnp.asarray(SOLIMP_STIFF, jnp.float32) + s * jnp.asarray(
        SOLIMP_SOFT, jnp.float32)


def latency_substeps(latency, sim_dt: float):
    """Physics steps (int32) the previous PD target is held for: round(latency / sim_dt)."""
    return jnp.round(jnp.asarray(latency, jnp.float32) / sim_dt).astype(jnp.int32)
