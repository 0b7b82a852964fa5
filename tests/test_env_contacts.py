"""Contact reads against MuJoCo C: geom lowest points (mj_geomDistance to the floor) and foot
contact forces (mj_contactForce) of the MJX constraint solution."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mcarl import systems
from mcarl.envs import contacts


@pytest.fixture(scope="module")
def model():
    mj = systems.load_mj_model("go1")
    return mj, systems.load_system("go1")


def test_lowest_point_matches_geom_distance(model):
    mj, _ = model
    d = mujoco.MjData(mj)
    rng = np.random.default_rng(0)
    floor = mj.geom("floor").id
    names = ["trunk"] + [f"{leg}_{b}" for leg in systems.LEGS for b in ("hip", "thigh", "calf", "foot")]
    for _ in range(20):
        d.qpos[:] = mj.key_qpos[0]
        d.qpos[2] = rng.uniform(0.05, 0.4)
        quat = rng.normal(size=4)
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        d.qpos[7:] += rng.uniform(-0.8, 0.8, 12)
        mujoco.mj_kinematics(mj, d)
        for n in names:
            g = mj.geom(n).id
            fromto = np.zeros(6)
            ref = mujoco.mj_geomDistance(mj, d, floor, g, 10.0, fromto)
            z = contacts.lowest_point_z(jnp.asarray(d.geom_xpos[g]), jnp.asarray(d.geom_xmat[g].reshape(3, 3)),
                                        jnp.asarray(mj.geom_size[g]), int(mj.geom_type[g]))
            np.testing.assert_allclose(float(z), ref, atol=1e-5, err_msg=n)


@pytest.mark.parametrize("cone", ["pyramidal", "elliptic"])
def test_foot_forces_match_mujoco_c(cone):
    """The decoded MJX foot forces equal mj_contactForce on the same state, sliding feet.

    (This was a strict xfail, MJX ~6x MuJoCo C: the MJX data lacked the keyframe's ctrl, so its
    PD targets were 0 rad and the legs pushed on the floor. Same state, same forces.)"""
    # impratio 1: with elliptic cones, impratio >= 10 and the model's 4 solver iterations,
    # MuJoCo C's Go1 does not settle (seen: airborne / through the floor at 1 s)
    opts = systems.SimOptions(cone=cone, impratio=1.0)
    mj = systems.load_mj_model("go1", options=opts)
    base = systems.load_system("go1", options=opts)
    floor = mj.geom("floor").id
    feet = [mj.geom(f"{leg}_foot").id for leg in systems.LEGS]
    d = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, d, 0)
    for _ in range(200):  # settle into a PD stance (1 s)
        mujoco.mj_step(mj, d)
    d.qvel[:2] += [0.3, -0.2]  # sliding: tangential forces
    mujoco.mj_forward(mj, d)
    ref = np.zeros((4, 3))
    for i in range(d.ncon):
        c = d.contact[i]
        g = {c.geom1, c.geom2}
        if floor in g:
            foot = feet.index((g - {floor}).pop())
            f6 = np.zeros(6)
            mujoco.mj_contactForce(mj, d, i, f6)
            sign = 1.0 if c.geom2 == feet[foot] else -1.0  # the force acts on geom2
            ref[foot] = sign * f6[:3] @ c.frame.reshape(3, 3)
    dx = mjx.make_data(base).replace(qpos=jnp.asarray(d.qpos, jnp.float32),
                                     qvel=jnp.asarray(d.qvel, jnp.float32),
                                     ctrl=jnp.asarray(d.ctrl, jnp.float32),
                                     qacc_warmstart=jnp.asarray(d.qacc_warmstart, jnp.float32))
    dx = jax.jit(mjx.forward)(base, dx)
    layout = contacts.foot_contact_layout(dx, floor, feet)
    f = np.asarray(contacts.foot_forces(dx, layout, pyramidal=cone == "pyramidal"))
    assert np.sum(ref[:, 2] > 5.0) >= 3  # feet loaded (4 points on a plane: one may be light)
    assert np.all(np.abs(ref[:, :2]).sum(1)[ref[:, 2] > 5.0] > 1.0)  # and sliding
    np.testing.assert_allclose(f, ref, rtol=0.02, atol=0.2)


@pytest.mark.parametrize("robot", systems.ROBOTS)
def test_soft_feet_leave_the_calves_off_the_floor(robot):
    """Standing on the softest training foot (contact softness 1: the vendor-grade solimp), the
    feet sink 10-15 mm; the calf capsules must stay clear of the floor, both for the geometric
    test that scores the collision penalty (feet-only model) and as real contacts of the
    full-body model. (Calf capsules that ran to the foot centre touched under every stance
    foot: 4 phantom contacts per step in a third of the training envs.)"""
    from mcarl.envs import factors as faclib

    for collisions in ("feet", "all"):
        mj = systems.load_mj_model(robot, collisions=collisions)
        floor = mj.geom("floor").id
        feet = [mj.geom(f"{leg}_foot").id for leg in systems.LEGS]
        calves = [mj.geom(f"{leg}_calf").id for leg in systems.LEGS]
        for g in [floor] + feet:
            mj.geom_solimp[g, :3] = faclib.SOLIMP_SOFT
        d = mujoco.MjData(mj)
        mujoco.mj_resetDataKeyframe(mj, d, 0)
        for _ in range(int(1.5 / mj.opt.timestep)):  # settle into the PD stance
            mujoco.mj_step(mj, d)
        sink = [mj.geom_size[f, 0] - d.geom_xpos[f, 2] for f in feet]
        assert min(sink) > 0.005, (robot, collisions, sink)  # the feet really are soft
        low = [float(contacts.lowest_point_z(d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3),
                                             mj.geom_size[g], int(mj.geom_type[g])))
               for g in calves]
        assert min(low) > 0.0, (robot, collisions, low)
        touching = {int(g) for c in d.contact[:d.ncon] for g in (c.geom1, c.geom2)}
        assert not touching & set(calves), (robot, collisions)
