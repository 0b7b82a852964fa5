"""Env factors (the 18-D privileged vector): sampling and their effect on the physics.

Factors (walk-these-ways go1_config ``domain_rand``, its priv_observe_* set; NOTES.md):
friction (1), restitution (1), payload (1, kg), COM displacement (3, m), motor strength (12).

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
"""
from __future__ import annotations

from typing import Dict, Sequence

import jax
import jax.numpy as jnp
import numpy as np

NAMES = ("friction", "restitution", "payload", "com_displacement", "motor_strength")
SHAPES = {"friction": (), "restitution": (), "payload": (), "com_displacement": (3,),
          "motor_strength": (12,)}
# System leaves the factors write (names as sysbatch.leaf_names gives them).
FIELDS = ("geom_friction", "geom_solref", "body_mass", "body_ipos", "actuator_gainprm",
          "actuator_biasprm")


def ranges_from_config(fcfg) -> Dict[str, tuple]:
    return {n: (float(fcfg[n][0]), float(fcfg[n][1])) for n in NAMES}


NOMINAL_FRICTION = 1.0  # the generated floor's friction (legged_gym terrain friction)


def nominal(factor_ranges) -> Dict[str, jax.Array]:
    """Factors without randomisation: friction 1.0 (the MJCF floor's), restitution 0, payload 0,
    no COM shift, strength 1; each clipped into its configured range."""
    def clip(name, x):
        lo, hi = factor_ranges[name]
        return jnp.clip(jnp.asarray(x, jnp.float32), lo, hi)
    return {
        "friction": clip("friction", NOMINAL_FRICTION),
        "restitution": clip("restitution", 0.0),
        "payload": clip("payload", 0.0),
        "com_displacement": clip("com_displacement", jnp.zeros(3)),
        "motor_strength": clip("motor_strength", jnp.ones(12)),
    }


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
          contact_geoms: Sequence[int], actuators: Sequence[int]) -> Dict[str, jax.Array]:
    """The per-env System leaves ``fields`` (geom_friction, geom_solref, body_mass, body_ipos,
    actuator_gainprm, actuator_biasprm, ...) with the factors applied (see module doc)."""
    g = np.asarray(contact_geoms)
    a = np.asarray(actuators)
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
    return out
