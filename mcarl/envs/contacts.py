"""Cheap contact reads from MJX data: foot contact forces and geometric "contacts" of bodies.

Foot forces. With feet-only collisions the MJX contact list holds exactly the foot-floor pairs,
at fixed (static) positions, and each contact's constraint rows sit at a static ``efc_address``.
The 3-D contact force of a pyramidal-cone contact of dimension ``dim`` is decoded from its
``2 (dim - 1)`` pyramid rows as MuJoCo's ``mju_decodePyramid`` does (normal = sum of the rows,
tangent_i = (f_{2i} - f_{2i+1}) mu_i); for an elliptic cone the rows are the force itself. The
force (normal, tangent1, tangent2) is turned into the world frame with the contact frame. This is
a handful of static slices: no search over contacts, no gathers over the efc arrays.
(mujoco_playground's Go1 joystick reads foot contact from the contact distance of the same
fixed foot-floor pairs; the force gives legged_gym's ``F_z > 1 N`` test and the force terms.)

Body "contacts". Trunk, thigh and calf geoms do not collide by default, so a touch of the floor
is detected geometrically: the lowest point of the geom (sphere, capsule, cylinder, box,
ellipsoid, from its world pose and size) is below the floor plane z = 0.
"""
from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import mujoco
import numpy as np

_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
SUPPORTED_GEOMS = (_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX)


def foot_contact_layout(data, floor_geom, foot_geoms: Sequence[int]):
    """Static (contact index, efc address, dim, sign) of each foot-floor contact, from a concrete
    Data. ``sign`` is +1 when the foot is the contact's geom2 (MuJoCo's contact force acts on
    geom2, its normal points from geom1 to geom2), -1 when it is geom1. ``floor_geom``: the
    floor's geom id, or one per foot (to_mjcf foot_floors: each foot on its own plane).

    MJX (3.17) has no public accessor of its contact list or constraint forces (its own
    ``contact_force`` sits in ``mujoco.mjx._src.support``), so this reads ``data._impl``.
    Raises ValueError if a foot has no contact slot with the floor (e.g. it does not collide).
    """
    geom = np.asarray(data._impl.contact.geom)
    adr = np.asarray(data._impl.contact.efc_address)
    dim = np.asarray(data._impl.contact.dim)
    floors = ([int(floor_geom)] * len(foot_geoms) if np.ndim(floor_geom) == 0
              else [int(f) for f in floor_geom])
    out = []
    for g, floor in zip(foot_geoms, floors):
        hit = np.flatnonzero(((geom[:, 0] == floor) & (geom[:, 1] == g))
                             | ((geom[:, 0] == g) & (geom[:, 1] == floor)))
        if hit.size != 1:
            raise ValueError(f"foot geom {g}: expected one contact slot with the floor, found "
                             f"{hit.size}")
        c = int(hit[0])
        out.append((c, int(adr[c]), int(dim[c]), 1.0 if geom[c, 1] == g else -1.0))
    return tuple(out)


def foot_forces(data, layout, pyramidal: bool):
    """World-frame contact force on each foot (n_feet, 3) from the constraint forces: the
    decoding of MuJoCo C's ``mj_contactForce`` (pyramidal: normal = sum of the 2(dim-1) edge
    forces, tangent_i = (f_2i - f_2i+1) mu_i; elliptic: the first 3 rows), rotated from the
    contact frame to the world. Checked against ``mj_contactForce`` (tests/test_env_contacts.py).
    """
    efc_force = data._impl.efc_force
    con = data._impl.contact
    forces = []
    for c, adr, dim, sign in layout:
        if adr < 0:
            forces.append(jnp.zeros(3, efc_force.dtype))
            continue
        if dim == 1:
            local = jnp.stack([efc_force[adr], 0.0 * efc_force[adr], 0.0 * efc_force[adr]])
        elif pyramidal:
            rows = efc_force[adr:adr + 2 * (dim - 1)]
            fn = jnp.sum(rows)
            mu = con.friction[c]
            t1 = (rows[0] - rows[1]) * mu[0]
            t2 = (rows[2] - rows[3]) * mu[1]
            local = jnp.stack([fn, t1, t2])
        else:
            local = efc_force[adr:adr + 3]
        forces.append(sign * (local @ con.frame[c]))
    return jnp.stack(forces)


def lowest_point_z(geom_xpos, geom_xmat, geom_size, geom_type: int, xp=jnp):
    """z of the lowest point of geoms of one type given their world positions [..., 3],
    rotations [..., 3, 3] and sizes [..., 3] (one geom, or any batch of them).

    ``xp``: the array module, ``jnp`` (the env, traced) or ``np`` (``mcarl.sim2sim``: the same
    test on MuJoCo C data). Checked against ``mj_geomDistance`` (tests/test_env_contacts.py).
    """
    zrow = geom_xmat[..., 2, :]  # world-z components of the geom's local axes
    z = geom_xpos[..., 2]
    if geom_type == _SPHERE:
        return z - geom_size[..., 0]
    if geom_type == _CAPSULE:
        return z - xp.abs(zrow[..., 2]) * geom_size[..., 1] - geom_size[..., 0]
    if geom_type == _CYLINDER:
        return (z - xp.abs(zrow[..., 2]) * geom_size[..., 1]
                - geom_size[..., 0] * xp.sqrt(xp.maximum(1.0 - zrow[..., 2] ** 2, 0.0)))
    if geom_type == _BOX:
        return z - xp.sum(xp.abs(zrow) * geom_size, axis=-1)
    if geom_type == _ELLIPSOID:
        return z - xp.sqrt(xp.sum((zrow * geom_size) ** 2, axis=-1))
    raise ValueError(f"lowest_point_z: unsupported geom type {geom_type}")


def geoms_below_floor(data, geom_size, geoms: Sequence[int], geom_types: Sequence[int]):
    """Bool (len(geoms),): lowest point of each geom below z = 0."""
    if len(geoms) == 0:
        return jnp.zeros((0,), bool)
    zs = [lowest_point_z(data.geom_xpos[g], data.geom_xmat[g], geom_size[g], t)
          for g, t in zip(geoms, geom_types)]
    return jnp.stack(zs) < 0.0
