"""Specs, MJCF generation and the morphology vectors, checked against MuJoCo C and the fact sheet."""
import json
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl import systems as S
from mcarl.systems import morphology as M

# The project's sourced robot fact sheet (a copy of the team's shared/robots/robots.json; each
# value carries its source), kept in the tests so that a fresh clone checks against it.
FACTS = os.path.join(os.path.dirname(__file__), "data", "robots_facts.json")


@pytest.fixture(scope="module")
def models():
    return {r: S.load_mj_model(r) for r in S.ROBOTS}


def test_names_order_and_axes(models):
    for robot, m in models.items():
        assert m.nq == 19 and m.nv == 18 and m.nu == 12
        assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
        assert m.body(m.jnt_bodyid[0]).name == "trunk"
        assert m.site("imu").bodyid == m.body("trunk").id
        assert m.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
        for leg_i, leg in enumerate(S.LEGS):
            for j_i, j in enumerate(S.JOINTS):
                k = 3 * leg_i + j_i
                jid = m.joint(f"{leg}_{j}_joint").id
                assert m.jnt_qposadr[jid] == 7 + k and m.jnt_dofadr[jid] == 6 + k
                assert m.actuator_trnid[k, 0] == jid  # actuator k drives joint k
                axis = [1, 0, 0] if j == "hip" else [0, 1, 0]  # Unitree signs for all robots
                np.testing.assert_array_equal(m.jnt_axis[jid], axis)
            for b in ("hip", "thigh", "calf", "foot"):
                assert m.body(f"{leg}_{b}").id > 0
            assert m.geom(f"{leg}_foot").type == mujoco.mjtGeom.mjGEOM_SPHERE
            assert m.body(f"{leg}_foot").parentid == m.body(f"{leg}_calf").id
            # foot body welded to the calf (no joint), own mass = the spec's foot mass
            assert m.body_jntnum[m.body(f"{leg}_foot").id] == 0


def test_values_follow_fact_sheet(models):
    with open(FACTS) as f:
        facts = json.load(f)
    go1 = facts["go1"]
    m = models["go1"]
    np.testing.assert_allclose(m.body("FL_hip").pos, [0.1881, 0.04675, 0])
    np.testing.assert_allclose(m.body("RR_thigh").pos, [0, -go1["summary"]["hip_to_thigh_lateral"]["value"], 0])
    np.testing.assert_allclose(m.body("FL_calf").pos, [0, 0, -go1["summary"]["thigh_length"]["value"]])
    np.testing.assert_allclose(m.body_mass[m.body("trunk").id], go1["base"]["unitree_ros_urdf"]["mass"]["value"])
    lim = go1["joint_limits"]["unitree_ros_menagerie_playground"]["value"]
    np.testing.assert_allclose(m.jnt_range[m.joint("FR_thigh_joint").id], lim["thigh"])
    tl = go1["torque_limits"]["unitree_ros"]["value"]
    np.testing.assert_allclose(m.actuator_forcerange[2], [-tl["calf"], tl["calf"]])
    a1 = facts["a1"]["links_FR_legged_gym_urdf"]
    ma1 = models["a1"]
    np.testing.assert_allclose(ma1.body_ipos[ma1.body("FR_thigh").id], a1["thigh"]["value"]["com"])
    np.testing.assert_allclose(ma1.body_mass[ma1.body("FR_calf").id], a1["calf"]["value"]["mass"])
    # Mini Cheetah converted to Unitree signs: stance thigh > 0, knee < 0 (RLR: (0.1, -0.8, 1.62))
    mc = models["mini_cheetah"]
    np.testing.assert_allclose(mc.key_qpos[0, 7:10], [-0.1, 0.8, -1.62])
    np.testing.assert_allclose(mc.key_qpos[0, 10:13], [0.1, 0.8, -1.62])


def test_rotor_merge_matches_menagerie():
    """Go1's thigh / calf rotors merged into hip / thigh by the parallel-axis rule reproduce the
    independently published merged links of menagerie's Go1 (MEN_GO1, FR leg, robots.md):
    hip 0.68 kg at (-0.0049166, 0.00762615, -8.865e-05), thigh 1.009 kg at (-0.00304722,
    0.019315, -0.0305004). The spec holds FL values (y mirrored)."""
    go1 = S.get_spec("go1")
    np.testing.assert_allclose(go1.hip.mass, 0.68, rtol=1e-12)
    np.testing.assert_allclose(go1.thigh.mass, 1.009, rtol=1e-12)
    np.testing.assert_allclose(go1.hip.com, [-0.0049166, -0.00762615, -8.865e-05], atol=2e-8)
    np.testing.assert_allclose(go1.thigh.com, [-0.00304722, -0.019315, -0.0305004], atol=2e-8)
    # a rotor at the COM adds only its own inertia; one off the COM adds m d^2 across the offset
    link = S.specs.Link(1.0, (0.0, 0.0, 0.0), (1.0, 2.0, 3.0))
    merged = S.specs.with_rotor(link, 1.0, (0.0, 0.0, 0.0), (0.1, 0.2, 0.3))
    np.testing.assert_allclose(merged.inertia, [1.1, 2.2, 3.3])
    merged = S.specs.with_rotor(link, 1.0, (0.0, 2.0, 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(merged.com, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(merged.inertia, [1.0 + 2.0, 2.0, 3.0 + 2.0])  # 2 x 1 kg x 1 m^2


def test_mirroring(models):
    m = models["go1"]
    fl, fr = m.body("FL_thigh").id, m.body("FR_thigh").id
    np.testing.assert_allclose(m.body_ipos[fr], m.body_ipos[fl] * [1, -1, 1])
    rl, flh = m.body("RL_hip").id, m.body("FL_hip").id
    np.testing.assert_allclose(m.body_ipos[rl], m.body_ipos[flh] * [-1, 1, 1])


def test_pd_actuators(models):
    for robot, m in models.items():
        morph, ctrl = S.robot_vectors(robot)
        kp, kd, strength = ctrl[0], ctrl[1], ctrl[4]
        np.testing.assert_allclose(m.actuator_gainprm[:, 0], kp * strength)
        np.testing.assert_allclose(m.actuator_biasprm[:, :3], np.tile([0, -kp * strength, -kd * strength], (12, 1)))
        assert np.all(m.actuator_forcelimited == 1) and np.all(m.actuator_ctrllimited == 0)
        np.testing.assert_allclose(m.actuator_forcerange[:, 1], np.tile(ctrl[5:8], 4))
        # PD law as MuJoCo evaluates it: force = Kp s (target - q) - Kd s qd
        d = mujoco.MjData(m)
        d.qpos[7:] = 0.1
        d.qvel[6:] = 0.2
        d.ctrl[:] = 0.15
        mujoco.mj_forward(m, d)
        want = np.clip(kp * strength * 0.05 - kd * strength * 0.2, -ctrl[5], ctrl[5])
        np.testing.assert_allclose(d.actuator_force[0], want, rtol=1e-9)


def test_options_mjx_friendly(models):
    for m in models.values():
        assert m.opt.timestep == 0.005
        assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
        assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
        assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
        assert 1 <= m.opt.iterations <= 4 and 5 <= m.opt.ls_iterations <= 8
    # the vendor-grade joint model is the default: damping, armature and dry friction written
    for robot, m in models.items():
        spec = S.get_spec(robot)
        np.testing.assert_allclose(m.dof_frictionloss[6:], np.tile(spec.frictionloss, 4))
        np.testing.assert_allclose(m.dof_damping[6:], np.tile(spec.damping, 4))
        np.testing.assert_allclose(m.dof_armature[6:], np.tile(spec.armature, 4))
    assert np.all(S.load_mj_model("go1", frictionloss=False).dof_frictionloss == 0)
    np.testing.assert_allclose(S.load_mj_model("go1").dof_damping[6:9], [1.0, 2.0, 2.0])


def test_home_keyframe_feet_touch_floor(models):
    for robot, m in models.items():
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        mujoco.mj_forward(m, d)
        r = S.get_spec(robot).foot_radius
        bottoms = np.array([d.geom_xpos[m.geom(f"{leg}_foot").id][2] - r for leg in S.LEGS])
        assert abs(bottoms.min()) < 1e-9, (robot, bottoms)  # lowest foot exactly on the floor
        assert bottoms.max() < 0.015  # the others at most 1.5 cm above (rear thigh 1.0 vs 0.8)
        np.testing.assert_allclose(m.key_ctrl[0], m.key_qpos[0, 7:])


def _contacts(m, qpos):
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    return {(m.geom(d.contact.geom1[i]).name, m.geom(d.contact.geom2[i]).name) for i in range(d.ncon)}


def test_collision_modes():
    q = S.load_mj_model("go1").key_qpos[0].copy()
    q[2] = 0.03  # trunk low: legs, trunk and floor interpenetrate
    feet = S.load_mj_model("go1", collisions="feet")
    allc = S.load_mj_model("go1", collisions="all")
    names_feet = {n for pair in _contacts(feet, q) for n in pair}
    names_all = {n for pair in _contacts(allc, q) for n in pair}
    assert names_feet <= {"floor"} | {f"{leg}_foot" for leg in S.LEGS}
    assert "trunk" in names_all and any(n.endswith("_calf") or n.endswith("_thigh") for n in names_all)
    assert any(n.endswith("_hip") for n in names_all)  # full-body: the hip capsules too
    for pair in _contacts(allc, q):  # only floor-robot pairs, no self-collisions
        assert "floor" in pair


def test_bad_inputs():
    with pytest.raises(ValueError, match="robot must be one of"):
        S.to_mjcf("spot")
    with pytest.raises(ValueError, match="collisions must be one of"):
        S.to_mjcf("go1", collisions="none")
    with pytest.raises(ValueError, match=r"morph must have shape \(14,\)"):
        S.to_mjcf("go1", morph=np.zeros(3))
    with pytest.raises(ValueError, match="ctrl must be finite"):
        S.to_mjcf("go1", ctrl=np.full(8, np.nan))
    m, _ = S.robot_vectors("go1")
    m = m.copy(); m[8], m[9] = 1.0, -1.0
    with pytest.raises(ValueError, match="hip_lower"):
        S.to_mjcf("go1", morph=m)
    with pytest.raises(ValueError, match="preset must be one of"):
        M.ranges("wide")
    lo, hi = M.ranges("paper").morph_low, M.ranges("paper").morph_high
    bad_hi = np.asarray(hi).copy(); bad_hi[3] = -1.0
    with pytest.raises(ValueError, match="thigh_mass"):
        M.make_ranges(lo, bad_hi, M.ranges().ctrl_low, M.ranges().ctrl_high)
    with pytest.raises(ValueError, match=r"morph_low must have shape \(14,\)"):
        M.make_ranges(np.zeros(13), hi, M.ranges().ctrl_low, M.ranges().ctrl_high)


def test_robot_vectors_match_models(models):
    for robot, m in models.items():
        morph, ctrl = S.robot_vectors(robot)
        assert morph.shape == (14,) and ctrl.shape == (8,)
        np.testing.assert_allclose(abs(m.body("FL_thigh").pos[1]), morph[0])
        np.testing.assert_allclose(-m.body("FL_calf").pos[2], morph[1])
        np.testing.assert_allclose(-m.body("FL_foot").pos[2], morph[2])
        masses = [m.body_mass[m.body(f"RL_{b}").id] for b in ("thigh", "calf", "hip", "foot")]
        np.testing.assert_allclose(masses + [m.body_mass[m.body("trunk").id]], morph[3:8])
        np.testing.assert_allclose(m.jnt_range[1:4].reshape(-1), morph[8:14])


def test_presets_and_outside():
    paper = M.ranges("paper")
    np.testing.assert_allclose(np.asarray(paper.morph_low)[[0, 2, 6]], 0.0)  # the degenerate paper lows
    np.testing.assert_allclose(paper.ctrl_high[7], 46.0)
    span = M.ranges("span")
    for robot in S.ROBOTS:
        assert M.outside_preset(robot, "span") == {}
    out = {r: M.outside_preset(r, "paper") for r in S.ROBOTS}
    assert "hip_to_thigh_length" in out["go2"] and out["go2"]["hip_to_thigh_length"][0] == 0.0955
    assert {"thigh_lower", "thigh_upper", "calf_lower"} <= set(out["go1"])
    assert "hip_lower" in out["a1"]  # -0.80285 > -0.803: a rounding artefact of Table 1
    # the action scale 0.5 (mujoco_playground; specs.py) is above Table 1's [0.2, 0.45] for all
    for robot in S.ROBOTS:
        assert out[robot]["action_scale"] == pytest.approx((0.5, 0.2, 0.45))
    assert set(out["mini_cheetah"]) == {"action_scale"}
    assert np.all(np.asarray(span.morph_low) <= np.asarray(span.morph_high))


def test_sample_and_normalise():
    r = M.ranges("paper")
    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    morph, ctrl = jax.jit(jax.vmap(lambda k: M.sample(k, r)))(keys)
    assert morph.shape == (512, 14) and ctrl.shape == (512, 8)
    assert np.all(morph >= r.morph_low) and np.all(morph <= r.morph_high)
    assert np.all(ctrl >= r.ctrl_low) and np.all(ctrl <= r.ctrl_high)
    # spread over the whole box, and distinct per env
    assert np.all(np.asarray(morph).max(0) - np.asarray(morph).min(0) > 0.9 * np.asarray(r.morph_high - r.morph_low))
    assert len(np.unique(np.asarray(morph[:, 7]))) > 500  # float32 draws in [3.3, 6.921]
    m2, c2 = jax.vmap(lambda k: M.sample(k, r))(keys)
    np.testing.assert_array_equal(morph, m2)  # deterministic in the key
    # normalise: [low, high] -> [-1, 1], degenerate field -> 0
    lo, hi = jnp.array([0.0, 1.0]), jnp.array([2.0, 1.0])
    np.testing.assert_allclose(M.normalise(jnp.array([0.0, 1.0]), lo, hi), [-1.0, 0.0])
    np.testing.assert_allclose(M.normalise(jnp.array([2.0, 1.0]), lo, hi), [1.0, 0.0])
    z = M.normalise(morph, r.morph_low, r.morph_high)
    assert np.all(np.abs(z) <= 1 + 1e-5)
    assert len(M.MORPH_FIELDS) == 14 and len(M.CTRL_FIELDS) == 8
