"""The pure morphology/control edit: (base System, morph[14], ctrl[8]) -> System.

``apply(base, morph, ctrl)`` works for any base built by ``load_system(robot, ...)`` (any robot,
any collision mode, itself possibly morphed): everything it needs is read from the base's arrays
and its static (NumPy) name tables, so the robot need not be passed. Static index maps (which
body / geom / joint / actuator is which) are built with NumPy from the names at trace time; the
numeric edit is jnp only, so ``apply`` jits and vmaps over batches of vectors (one System per
env): ``jax.vmap(lambda m, c: apply(base, m, c))(morphs, ctrls)``. ``make_editor(base)`` returns
that closure.

What is edited (rules.py states the formulas, shared with mjcf.py):
* body_pos (thigh y = +-hip_to_thigh, calf z = -thigh_to_calf, foot z = -calf_to_foot),
  body_mass, body_ipos (COM along the link scaled with its length), body_inertia (mass ratio +
  link stretch; foot = solid sphere; trunk = mass ratio);
* link geoms: capsule centres and half-lengths, geom_rbound, geom_aabb;
* jnt_range; actuator gainprm / biasprm (Kp, Kd x strength) and forcerange (torque limits);
* the derived constants MJX reads, recomputed in JAX exactly as MuJoCo's engine_setconst.c
  (set0 / setStat) does at qpos0: body_subtreemass (sum over the subtree), dof_M0 = diag(M),
  stat.meaninertia = mean diag(M), body_invweight0 = (tr A_pos / 3, tr A_rot / 3) with
  A = J M^-1 J^T for the 6 x nv Jacobian at the body COM, dof_invweight0 = diag(M^-1) (free
  joint: the mean over its 3 translational / 3 rotational dofs), actuator_acc0 = |M^-1 e_dof|.
  M (with armature) comes from MJX's own kinematics + com_pos + crb at qpos0, so the constants
  are those of the dynamics MJX integrates;
* the brax-only mirror fields (sys.link, sys.dof, sys.actuator) for consistency.

Not edited: ``sys.mj_model`` (static, still the base MjModel), key_qpos (static; use
``home_qpos``), stat.extent / meansize / center (unused by MJX).
"""
from __future__ import annotations

import functools
from typing import Dict

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mcarl.systems import rules
from mcarl.systems.specs import JOINTS, LEG_SIGNS, LEGS

_FREE = 0  # mjJNT_FREE


def _names(base, adr) -> list:
    raw = base.names
    return [raw[a:raw.index(b"\0", a)].decode() for a in np.asarray(adr)]


@functools.lru_cache(maxsize=32)
def _index_maps_cached(names: bytes, bodyadr: tuple, geomadr: tuple, jntadr: tuple, actadr: tuple,
                       parent: tuple, jnt_dofadr: tuple, jnt_type: tuple, dof_bodyid: tuple,
                       dof_jntid: tuple, nbody: int, nv: int) -> Dict[str, np.ndarray]:
    def lookup(adrs, prefix_names):
        table = {}
        for i, a in enumerate(adrs):
            table[names[a:names.index(b"\0", a)].decode()] = i
        out = []
        for n in prefix_names:
            if n not in table:
                raise ValueError(f"base model has no element named {n!r}; build it with "
                                 "mcarl.systems.load_system")
            out.append(table[n])
        return np.array(out)

    maps = {}
    for link in ("hip", "thigh", "calf", "foot"):
        maps[f"{link}_body"] = lookup(bodyadr, [f"{leg}_{link}" for leg in LEGS])
        maps[f"{link}_geom"] = lookup(geomadr, [f"{leg}_{link}" for leg in LEGS])
    maps["trunk_body"] = lookup(bodyadr, ["trunk"])
    maps["jnt"] = lookup(jntadr, [f"{leg}_{j}_joint" for leg in LEGS for j in JOINTS]).reshape(4, 3)
    maps["act"] = lookup(actadr, [f"{leg}_{j}" for leg in LEGS for j in JOINTS]).reshape(4, 3)
    maps["dof"] = np.asarray(jnt_dofadr)[maps["jnt"]]
    maps["side_y"] = np.array([LEG_SIGNS[leg][1] for leg in LEGS])
    # subtree matrix S[i, j] = 1 if body j is in the subtree of body i (incl. i)
    S = np.eye(nbody)
    for j in range(nbody - 1, 0, -1):
        S[parent[j]] += S[j]
    maps["subtree"] = (S > 0).astype(np.float64)
    # dof groups for dof_invweight0 (free joint: mean over 3 + 3 dofs)
    avg = np.zeros((nv, nv))
    for i in range(nv):
        j = dof_jntid[i]
        if jnt_type[j] == _FREE:
            first = jnt_dofadr[j] + (0 if i - jnt_dofadr[j] < 3 else 3)
            avg[i, first:first + 3] = 1.0 / 3.0
        else:
            avg[i, i] = 1.0
    maps["dof_avg"] = avg
    return maps


def index_maps(base) -> Dict[str, np.ndarray]:
    """Static NumPy index maps of a base System (cached by its name tables)."""
    t = lambda a: tuple(int(x) for x in np.asarray(a))  # noqa: E731
    return _index_maps_cached(
        base.names, t(base.name_bodyadr), t(base.name_geomadr), t(base.name_jntadr),
        t(base.name_actuatoradr), t(base.body_parentid), t(base.jnt_dofadr), t(base.jnt_type),
        t(base.dof_bodyid), t(base.dof_jntid), int(base.nbody), int(base.nv))


def derived_constants(m, maps=None) -> dict:
    """The qpos0 constants of engine_setconst.c that MJX uses, from an mjx.Model's arrays (JAX)."""
    maps = index_maps(m) if maps is None else maps
    d = mjx.make_data(m)
    d = d.replace(qpos=m.qpos0)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.crb(m, d)
    M = mjx.full_m(m, d)
    Minv = jnp.linalg.inv(M)
    Minv = 0.5 * (Minv + Minv.T)

    def body_w(b):
        jacp, jacr = mjx.jac(m, d, d.xipos[b], b)  # [nv, 3] each
        J = jnp.concatenate([jacp.T, jacr.T], axis=0)  # [6, nv]
        A = J @ Minv @ J.T
        return jnp.stack([jnp.trace(A[:3, :3]) / 3.0, jnp.trace(A[3:, 3:]) / 3.0])

    bodies = jnp.arange(1, m.nbody)
    w = jax.vmap(body_w)(bodies)
    body_invweight0 = jnp.concatenate([jnp.zeros((1, 2), w.dtype), w], axis=0)
    dof_invweight0 = jnp.asarray(maps["dof_avg"]) @ jnp.diag(Minv)
    diag_m = jnp.diag(M)
    act_dof = jnp.asarray(maps["dof"]).reshape(-1)
    acc0 = jnp.linalg.norm(Minv[:, act_dof], axis=0)
    return {
        "body_subtreemass": jnp.asarray(maps["subtree"]) @ m.body_mass,
        "body_invweight0": body_invweight0,
        "dof_invweight0": dof_invweight0,
        "dof_M0": diag_m,
        "meaninertia": jnp.mean(diag_m),
        "actuator_acc0": acc0,  # ordered as maps["act"] (flattened)
    }


def apply(base, morph, ctrl, *, recompute: bool = True):
    """Edited System: ``base`` with the morphology ``morph[14]`` and control ``ctrl[8]``.

    Pure; jit and vmap over (morph, ctrl). ``recompute=False`` skips the derived constants
    (only for measuring the stale-constant error; never use it for simulation).
    """
    mp = index_maps(base)
    morph = jnp.asarray(morph)
    ctrl = jnp.asarray(ctrl)
    dt = base.body_pos.dtype
    morph = morph.astype(dt)
    ctrl = ctrl.astype(dt)
    hb, tb, cb, fb = mp["hip_body"], mp["thigh_body"], mp["calf_body"], mp["foot_body"]
    hg, tg, cg, fg = mp["hip_geom"], mp["thigh_geom"], mp["calf_geom"], mp["foot_geom"]
    trunk = mp["trunk_body"]
    sy = jnp.asarray(mp["side_y"], dt)
    lh, lt, lc = morph[0], morph[1], morph[2]

    # current lengths of the base (per leg), stretch factors
    old_lh = jnp.abs(base.body_pos[tb, 1])
    old_lt = -base.body_pos[cb, 2]
    old_lc = -base.body_pos[fb, 2]
    s_h = rules.safe_ratio(lh, old_lh, jnp)
    s_t = rules.safe_ratio(lt, old_lt, jnp)
    s_c = rules.safe_ratio(lc, old_lc, jnp)

    body_pos = base.body_pos
    body_pos = body_pos.at[tb, 1].set(sy * lh)
    body_pos = body_pos.at[cb, 2].set(-lt)
    body_pos = body_pos.at[fb, 2].set(-lc)

    mass = base.body_mass
    new = {"thigh": morph[3], "calf": morph[4], "hip": morph[5], "foot": morph[6]}
    ipos, inertia = base.body_ipos, base.body_inertia
    for ids, name, s, axis in ((hb, "hip", s_h, 1), (tb, "thigh", s_t, 2), (cb, "calf", s_c, 2)):
        ratio = rules.safe_ratio(new[name], mass[ids], jnp)
        inertia = inertia.at[ids].set(rules.stretch_inertia(base.body_inertia[ids], ratio, s, axis, jnp))
        ipos = ipos.at[ids].set(rules.stretch_com(base.body_ipos[ids], s, axis, jnp))
    foot_r = base.geom_size[fg, 0]
    inertia = inertia.at[fb].set(rules.sphere_inertia(jnp.broadcast_to(new["foot"], (4,)), foot_r, jnp))
    trunk_ratio = rules.safe_ratio(morph[7], mass[trunk], jnp)
    inertia = inertia.at[trunk].set(base.body_inertia[trunk] * trunk_ratio[:, None])
    mass = mass.at[hb].set(new["hip"]).at[tb].set(new["thigh"]).at[cb].set(new["calf"])
    mass = mass.at[fb].set(new["foot"]).at[trunk].set(morph[7])

    # link geoms: capsule centre and half-length follow the link length
    size, gpos, rbound, aabb = base.geom_size, base.geom_pos, base.geom_rbound, base.geom_aabb
    calf_centre, calf_half = rules.calf_capsule(lc, foot_r, jnp)
    for g, centre, half, comp, sign in (
            (hg, lh / 2, rules.capsule_half_length(lh, jnp), 1, sy),
            (tg, lt / 2, rules.capsule_half_length(lt, jnp), 2, -1.0),
            (cg, calf_centre, calf_half, 2, -1.0)):
        gpos = gpos.at[g, comp].set(sign * centre)
        size = size.at[g, 1].set(half)
        rbound = rbound.at[g].set(size[g, 0] + half)
        aabb = aabb.at[g, 5].set(size[g, 0] + half)

    # joint limits
    jnt = mp["jnt"]
    lim = morph[8:14].reshape(3, 2)
    jnt_range = base.jnt_range.at[jnt].set(jnp.broadcast_to(lim, (4, 3, 2)))

    # PD actuators
    act = mp["act"]
    gain, bq, bqd = rules.pd_gains(ctrl[0], ctrl[1], ctrl[4], jnp)
    gainprm = base.actuator_gainprm.at[act, 0].set(gain)
    biasprm = base.actuator_biasprm.at[act, 1].set(bq).at[act, 2].set(bqd)
    torque = jnp.broadcast_to(ctrl[5:8], (4, 3))
    forcerange = base.actuator_forcerange.at[act].set(jnp.stack([-torque, torque], axis=-1))

    # the free trunk starts at the standing height of the new legs (as mjcf.py writes it)
    qpos0 = base.qpos0.at[2].set(home_qpos(base, morph)[2].astype(base.qpos0.dtype))
    body_pos = body_pos.at[trunk, 2].set(qpos0[2])

    sys = base.replace(
        qpos0=qpos0, body_pos=body_pos, body_mass=mass, body_ipos=ipos, body_inertia=inertia,
        geom_size=size, geom_pos=gpos, geom_rbound=rbound, geom_aabb=aabb,
        jnt_range=jnt_range, actuator_gainprm=gainprm, actuator_biasprm=biasprm,
        actuator_forcerange=forcerange,
    )
    if recompute:
        c = derived_constants(sys, mp)
        acc0 = sys.actuator_acc0.at[act.reshape(-1)].set(c["actuator_acc0"])
        sys = sys.replace(
            body_subtreemass=c["body_subtreemass"], body_invweight0=c["body_invweight0"],
            dof_invweight0=c["dof_invweight0"], dof_M0=c["dof_M0"], actuator_acc0=acc0,
            stat=sys.stat.replace(meaninertia=c["meaninertia"]),
        )
    return _sync_brax_fields(sys, mp)


def _sync_brax_fields(sys, mp):
    """Mirror the edit into the brax-only fields (used by brax's own pipelines, not by MJX)."""
    if not hasattr(sys, "link") or sys.link is None:
        return sys
    link = sys.link
    edited = np.concatenate([mp["thigh_body"], mp["calf_body"], mp["foot_body"]])
    pos = link.transform.pos.at[edited - 1].set(sys.body_pos[edited])
    eye = jnp.eye(3, dtype=sys.body_inertia.dtype)
    link = link.replace(
        transform=link.transform.replace(pos=pos),
        inertia=link.inertia.replace(
            mass=sys.body_mass[1:], i=sys.body_inertia[1:, :, None] * eye,
            transform=link.inertia.transform.replace(pos=sys.body_ipos[1:])),
        invweight=sys.body_invweight0[1:, 0],
    )
    dof = sys.dof.replace(invweight=sys.dof_invweight0)
    if dof.limit is not None:
        dofs = mp["dof"].reshape(-1)
        jnt = mp["jnt"].reshape(-1)
        lo = dof.limit[0].at[dofs].set(sys.jnt_range[jnt, 0])
        hi = dof.limit[1].at[dofs].set(sys.jnt_range[jnt, 1])
        dof = dof.replace(limit=(lo, hi))
    a = sys.actuator
    order = mp["act"].reshape(-1)  # brax's actuator arrays follow the MuJoCo actuator order
    actuator = a.replace(
        gain=a.gain.at[order].set(sys.actuator_gainprm[order, 0]),
        bias_q=a.bias_q.at[order].set(sys.actuator_biasprm[order, 1]),
        bias_qd=a.bias_qd.at[order].set(sys.actuator_biasprm[order, 2]),
        force_range=a.force_range.at[order].set(sys.actuator_forcerange[order]),
    )
    return sys.replace(link=link, dof=dof, actuator=actuator)


def make_editor(base):
    """``edit(morph, ctrl) -> System`` closed over ``base`` (jit / vmap it over the vectors)."""
    def edit(morph, ctrl):
        return apply(base, morph, ctrl)
    return edit


def home_qpos(base, morph, q12=None) -> jax.Array:
    """Standing qpos [19] of ``base`` edited with ``morph``: the joint pose ``q12`` (default:
    the base's "home" key) with the trunk level at the FK height where the lowest foot touches
    z = 0."""
    mp = index_maps(base)
    key = np.asarray(base.key_qpos)
    if key.shape[0] < 1:
        raise ValueError("base model has no 'home' keyframe; build it with load_system")
    q12 = jnp.asarray(key[0, 7:19] if q12 is None else q12, dtype=base.body_pos.dtype)
    morph = jnp.asarray(morph, dtype=base.body_pos.dtype)
    r = base.geom_size[mp["foot_geom"][0], 0]
    h = rules.standing_height(q12, morph[0], morph[1], morph[2], r, jnp)
    head = jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h,
                      jnp.ones_like(h), jnp.zeros_like(h), jnp.zeros_like(h), jnp.zeros_like(h)])
    return jnp.concatenate([head, q12])
