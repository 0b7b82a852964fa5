"""The scaling rules shared by the MJCF generator (NumPy) and the pure edit (JAX).

Every function takes the array module ``xp`` (``numpy`` or ``jax.numpy``) so that
``mjcf.to_mjcf(robot, morph, ctrl)`` (compiled by MuJoCo C) and
``edit.apply(load_system(robot), morph, ctrl)`` compute the same numbers from the same formulas.

Rules
-----
* **Link stretch.** Changing a link length from L to L' stretches its mass distribution along the
  link axis by s = L'/L (hip link: y, the hip->thigh offset; thigh and calf: z). With the
  per-axis second moments sigma_k = int x_k^2 dm = (tr I)/2 - I_kk (principal axes = link axes),
  the stretch maps sigma_axis -> s^2 sigma_axis; a mass change m -> m' scales every sigma by
  m'/m; the new inertia is I'_kk = sum_j sigma'_j - sigma'_k. This keeps the tensor physical
  (triangle inequality) and reduces to "x mass ratio, x s^2 on the two axes perpendicular to a
  thin rod" for slender links. The COM coordinate along the link axis scales by s.
* **Trunk.** Only its mass changes: inertia x mass ratio (principal frame unchanged).
* **Foot.** A solid sphere: I = 2/5 m r^2 on all axes (reproduces the Unitree URDF foot, 0.06 kg,
  r 0.02 -> 9.6e-6), COM at the foot centre.
* **Geoms.** Capsules span their link: centre at half the length along the link axis,
  half-length max(L/2, MIN_HALF_LENGTH); rbound = radius + half-length; the foot sphere sits at
  the foot body origin, which moves with the calf length. The calf capsule is the exception: it
  stops one foot diameter (2 R) above the foot centre (``calf_capsule``), as the calf
  collision geoms of the vendor-grade models stop short of the foot (mujoco_menagerie's
  Unitree calves). Run to the foot centre, its end cap (radius r < R) lay inside the foot
  sphere only R - r (6-11 mm) above the sphere's bottom, while the softest training foot (the
  vendor-grade solimp of the contact-softness factor) sinks 19-22 mm into the floor standing:
  the calf "touched" the floor under every stance foot (a phantom collision penalty in a third
  of the training envs, a hard contact in the full-body evaluation). With the 2 R cut the end
  cap clears the floor by R - sink + 2 R cos(tilt) - r, 5-20 mm at the standing calf tilt of
  50-55 deg even on the softest foot (tests/test_env_contacts.py).
* **Drive.** gainprm[0] = Kp * strength, biasprm = (0, -Kp * strength, -Kd * strength),
  forcerange = +-torque limit (per joint type).
"""
from __future__ import annotations

import numpy as np

MIN_HALF_LENGTH = 1e-3  # m; floor of capsule half-lengths (a zero-length link is a sphere)
AXIS_ONEHOT = np.eye(3)


def safe_ratio(new, old, xp):
    """new / old, with 1 where old == 0 (no information to scale from)."""
    ok = old > 0
    return xp.where(ok, new / xp.where(ok, old, 1.0), 1.0)


def stretch_inertia(inertia, mass_ratio, s, axis: int, xp):
    """Diagonal link inertia after scaling its mass by ``mass_ratio`` and stretching by ``s``.

    inertia: [..., 3] principal moments in the link frame; mass_ratio, s: [...] scalars.
    """
    sigma = 0.5 * xp.sum(inertia, axis=-1, keepdims=True) - inertia
    sigma = xp.maximum(sigma, 0.0)
    factor = 1.0 + (xp.asarray(s)[..., None] ** 2 - 1.0) * AXIS_ONEHOT[axis]
    sigma = sigma * factor * xp.asarray(mass_ratio)[..., None]
    return xp.sum(sigma, axis=-1, keepdims=True) - sigma


def stretch_com(com, s, axis: int, xp):
    """COM [..., 3] with its coordinate along ``axis`` scaled by s [...]."""
    return com * (1.0 + (xp.asarray(s)[..., None] - 1.0) * AXIS_ONEHOT[axis])


def sphere_inertia(mass, radius, xp):
    """Solid-sphere principal inertia [..., 3]: 2/5 m r^2."""
    i = 0.4 * xp.asarray(mass) * xp.asarray(radius) ** 2
    return xp.stack([i, i, i], axis=-1)


def capsule_half_length(length, xp):
    return xp.maximum(0.5 * xp.asarray(length), MIN_HALF_LENGTH)


def calf_capsule(length, foot_radius, xp):
    """(centre distance below the knee, half-length) of the calf capsule: from the knee to one
    foot diameter above the foot centre (see the module doc)."""
    span = xp.maximum(xp.asarray(length) - 2.0 * xp.asarray(foot_radius), 2.0 * MIN_HALF_LENGTH)
    return 0.5 * span, capsule_half_length(span, xp)


def foot_z(q, hip_to_thigh, thigh, calf, side_y, xp):
    """z of a foot centre relative to its hip (abduction) joint, trunk level.

    q: [..., 3] (abduction, thigh, calf) in Unitree signs; side_y: +1 left, -1 right.
    Chain: Rx(q0) [ (0, side_y * hip_to_thigh, 0) + Ry(q1) ((0, 0, -thigh) + Ry(q2) (0, 0, -calf)) ].
    """
    a, t, c = q[..., 0], q[..., 1], q[..., 2]
    vy = side_y * hip_to_thigh
    vz = -thigh * xp.cos(t) - calf * xp.cos(t + c)
    return xp.sin(a) * vy + xp.cos(a) * vz


def standing_height(q12, hip_to_thigh, thigh, calf, foot_radius, xp):
    """Trunk height (level trunk) at which the lowest foot sphere just touches z = 0.

    q12: [..., 12] joint angles FR, FL, RR, RL x (hip, thigh, calf). Legs whose feet end higher
    (e.g. rear legs with a larger thigh angle) start slightly above the floor.
    """
    q = xp.reshape(q12, q12.shape[:-1] + (4, 3))
    side = np.array([-1.0, 1.0, -1.0, 1.0])  # FR, FL, RR, RL
    z = foot_z(q, xp.asarray(hip_to_thigh)[..., None], xp.asarray(thigh)[..., None],
               xp.asarray(calf)[..., None], side, xp)
    return -xp.min(z, axis=-1) + foot_radius


def pd_gains(kp, kd, strength, xp):
    """(gain, bias_q, bias_qd) of the PD position actuator: (Kp s, -Kp s, -Kd s)."""
    return kp * strength, -kp * strength, -kd * strength
