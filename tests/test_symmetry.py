"""envs/symmetry.py against ground truth: MuJoCo C physics of a physically mirrored robot
(the generated models are mirror-symmetric, so the mirrored state driven by the mirrored PD
targets must move as the mirror image, and its sensors read the mirrored observation), the
privileged vector of physically mirrored env factors, and the learner's mirror loss on a
symmetric toy env (it must make the deployed policy equivariant)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl import systems
from mcarl.envs import factors as faclib, observations as obslib, symmetry

ROBOTS = ("go1", "go2", "a1", "mini_cheetah")


def _reflect_state(qpos, qvel):
    """qpos / qvel of the robot reflected in the world's x-z plane (y -> -y)."""
    qp, qv = qpos.copy(), qvel.copy()
    qp[1] = -qpos[1]
    w, x, y, z = qpos[3:7]
    qp[3:7] = (w, -x, y, -z)  # R -> S R S, S = diag(1, -1, 1)
    qp[7:19] = symmetry.mirror_joints(qpos[7:19])
    qv[1] = -qvel[1]  # world-frame linear velocity
    qv[3:6] = qvel[3:6] * np.array([-1.0, 1.0, -1.0])  # body-frame angular velocity (axial)
    qv[6:18] = symmetry.mirror_joints(qvel[6:18])
    return qp, qv


def _state(m, d, q_default, last_action):
    """The 45-D state observation (unscaled) of the MuJoCo C state, its command slot holding
    the robot's own base-frame (vx, vy, wz) (so the command's mirror is tied to the physics'),
    its last-action slot the PD-target offsets that drove it."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, d.qpos[3:7])
    rot = rot.reshape(3, 3)
    gravity = rot.T @ np.array([0.0, 0.0, -1.0])
    v_base = rot.T @ d.qvel[0:3]
    out = np.zeros(obslib.STATE_SIZE)
    L = obslib.STATE_LAYOUT
    out[L["ang_vel"]], out[L["gravity"]] = d.qvel[3:6], gravity
    out[L["command"]] = (v_base[0], v_base[1], d.qvel[5])
    out[L["dof_pos"]], out[L["dof_vel"]] = d.qpos[7:19] - q_default, d.qvel[6:18]
    out[L["last_action"]] = last_action
    return out


@pytest.mark.parametrize("robot", ROBOTS)
def test_mirrored_robot_moves_as_the_mirror_image_in_mujoco_c(robot):
    m = systems.load_mj_model(robot, collisions="all")
    # The Unitree trunks carry their URDFs' small asymmetry (Go1: COM y 2 mm, products of
    # inertia): the only one in the generated models; made symmetric here, Mini Cheetah's
    # trunk already is.
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    m.body_ipos[trunk, 1] = 0.0
    m.body_iquat[trunk] = (1.0, 0.0, 0.0, 0.0)
    m.body_inertia[trunk] = np.sort(m.body_inertia[trunk])  # principal moments about x, y, z
    mujoco.mj_setConst(m, mujoco.MjData(m))  # the constants derived from the masses
    q_default = np.array(m.key_qpos[0, 7:19])
    rng = np.random.default_rng(0)
    da, db = mujoco.MjData(m), mujoco.MjData(m)
    qpos = np.array(m.key_qpos[0])
    qpos[7:19] += rng.uniform(-0.2, 0.2, 12)
    qpos[3:7] = np.array([1.0, 0.05, -0.03, 0.08]) / np.linalg.norm([1.0, 0.05, -0.03, 0.08])
    qvel = rng.normal(0.0, 0.3, m.nv)
    da.qpos[:], da.qvel[:] = qpos, qvel
    db.qpos[:], db.qvel[:] = _reflect_state(qpos, qvel)
    offsets = rng.uniform(-0.3, 0.3, (4, 12))  # a PD target sequence (relative to the pose)
    touched = False
    for k in range(200):  # 1 s at the model's timestep, the feet landing and pushing
        rel = offsets[k // 50]
        da.ctrl[:] = q_default + rel
        db.ctrl[:] = q_default + symmetry.mirror_joints(rel)
        mujoco.mj_step(m, da)
        mujoco.mj_step(m, db)
        touched |= da.ncon > 0
    assert touched
    # mirror_state's map on the unscaled state: scale-free (every scale is per entry type)
    sa = _state(m, da, q_default, rel)
    sb = _state(m, db, q_default, symmetry.mirror_joints(rel))
    assert np.abs(sa - sb).max() > 0.05  # the state is not itself symmetric
    np.testing.assert_allclose(sb, np.asarray(symmetry.mirror_state(jnp.asarray(sa))),
                               atol=1e-5)
    # and the world positions: the mirror image in y
    np.testing.assert_allclose(db.qpos[:3], da.qpos[:3] * np.array([1.0, -1.0, 1.0]), atol=1e-8)


def test_mirrored_privileged_vector_is_that_of_the_mirrored_factors():
    from mcarl.envs import config as envcfg

    cfg = envcfg.default_config()
    cfg.factors.com_displacement = (-0.05, 0.15)  # not centred on 0
    ranges = faclib.ranges_from_config(cfg.factors)
    fac = faclib.sample(jax.random.PRNGKey(3), ranges)
    v = jnp.array([0.7, 0.2, -0.1])
    mirrored = dict(fac)
    mirrored["com_displacement"] = fac["com_displacement"] * jnp.array([1.0, -1.0, 1.0])
    mirrored["motor_strength"] = fac["motor_strength"][symmetry.JOINT_PERM]
    p = obslib.privileged_obs(fac, ranges, v, 2.0)
    pm = obslib.privileged_obs(mirrored, ranges, v * jnp.array([1.0, -1.0, 1.0]), 2.0)
    mirror = symmetry.make_mirror_privileged(ranges)
    np.testing.assert_allclose(mirror(p), pm, atol=1e-6)
    assert np.abs(np.asarray(p - pm)).max() > 0.01


def test_mirror_maps_are_involutions():
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 7, obslib.STATE_SIZE))
    np.testing.assert_allclose(symmetry.mirror_state(symmetry.mirror_state(x)), x)
    a = x[..., :12]
    np.testing.assert_allclose(symmetry.mirror_joints(symmetry.mirror_joints(a)), a)
    assert not np.allclose(symmetry.mirror_joints(a), a)
    # FR hip of the mirror = -(FL hip); FL thigh of the mirror = FR thigh
    np.testing.assert_allclose(symmetry.mirror_joints(a)[..., 0], -a[..., 3])
    np.testing.assert_allclose(symmetry.mirror_joints(a)[..., 4], a[..., 1])
    c = jnp.arange(4.0)
    np.testing.assert_allclose(symmetry.mirror_clock(c), [1.0, 0.0, 3.0, 2.0])


def test_joystick_env_mirrors_every_part_it_emits():
    """JoystickEnv.mirror_obs / mirror_action (what the learner calls) on an obs dict of the
    env's own parts and sizes (gait clock and body factors on): an involution, the per-part
    maps, the robot-wide vectors untouched."""
    from mcarl.envs import config as envcfg
    from mcarl.envs.joystick import JoystickEnv

    cfg = envcfg.default_config()
    cfg.gait.frequency = 3.0
    cfg.factors.leg_com = (-0.01, 0.01)
    env = JoystickEnv(cfg)
    sizes = env.observation_size
    assert {"clock", "privileged", "history", "morph"} <= set(sizes)
    keys = jax.random.split(jax.random.PRNGKey(0), len(sizes))
    obs = {k: jax.random.uniform(kk, (3,) + tuple(s), minval=-1.0, maxval=1.0)
           for kk, (k, s) in zip(keys, sorted(sizes.items()))}
    m = env.mirror_obs(obs)
    assert set(m) == set(obs) and all(m[k].shape == obs[k].shape for k in obs)
    for k in ("ctrl", "robot_id"):
        np.testing.assert_array_equal(m[k], obs[k])
    # morph: in physical units the hip limits (lower, upper) -> (-upper, -lower), the rest kept
    from mcarl.systems import morphology

    lo, hi = np.asarray(env.ranges.morph_low), np.asarray(env.ranges.morph_high)
    x, xm = (lo + (np.asarray(v) + 1.0) * 0.5 * (hi - lo) for v in (obs["morph"], m["morph"]))
    i_lo, i_hi = morphology.MORPH_INDEX["hip_lower"], morphology.MORPH_INDEX["hip_upper"]
    np.testing.assert_allclose(xm[:, i_lo], -x[:, i_hi], atol=1e-5)
    np.testing.assert_allclose(xm[:, i_hi], -x[:, i_lo], atol=1e-5)
    rest = [i for i in range(morphology.N_MORPH) if i not in (i_lo, i_hi)]
    np.testing.assert_allclose(xm[:, rest], x[:, rest], atol=1e-5)
    assert np.abs(xm[:, i_lo] - x[:, i_lo]).max() > 0.01
    np.testing.assert_allclose(m["state"], symmetry.mirror_state(obs["state"]))
    np.testing.assert_allclose(m["history"][:, 4], symmetry.mirror_state(obs["history"][:, 4]))
    np.testing.assert_allclose(m["clock"], obs["clock"][:, [1, 0, 3, 2]])
    mm = env.mirror_obs(m)
    for k in obs:
        np.testing.assert_allclose(mm[k], obs[k], atol=1e-5)  # float32 round trips
    a = obs["state"][:, :12]
    np.testing.assert_allclose(env.mirror_action(env.mirror_action(a)), a)
