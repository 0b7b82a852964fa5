"""The body factors (trunk / leg-link inertia scales, leg-link COM shifts, default-pose offsets)
against MuJoCo C: the env's System arrays equal the MJCF's edited by hand in NumPy, and its MJX
steps from the offset standing pose equal ``mj_step`` on that hand-edited model with the PD
target about the offset pose.

Each factor's range is a single value (low == high), so sampling returns exactly it; the
privileged-layout test uses real ranges.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl import systems
from mcarl.envs import JoystickEnv, default_config
from mcarl.envs import factors as faclib
from mcarl.envs import observations as obslib

TRUNK = (0.8, 1.2, 1.1)
LEG = (1.5, 0.6, 2.0)        # hip, thigh, calf inertia scales
COM = (0.03, -0.02, 0.04)    # hip outward, thigh z, calf z (m)
POSE = (0.1, -0.2, -0.15)    # front thigh, rear thigh, calf (rad)


def _config():
    c = default_config()
    c.morph_mode = "fixed"
    c.robot = "go1"
    c.obs.add_noise = False
    c.history_len = 2
    for name in faclib.BASE_NAMES:
        v = faclib.NOMINAL[name]
        c.factors[name] = (v, v)
    c.factors.trunk_inertia = (0.5, 1.5)  # per component below
    c.factors.leg_inertia = (0.5, 2.0)
    c.factors.leg_com = (-0.05, 0.05)
    c.factors.default_pose = (-0.3, 0.3)
    c.push.interval_s = 0.0
    return c


def _set_body_factors(env, state):
    fac = dict(state.info["factors"], trunk_inertia=jnp.asarray(TRUNK, jnp.float32),
               leg_inertia=jnp.asarray(LEG, jnp.float32), leg_com=jnp.asarray(COM, jnp.float32),
               default_pose=jnp.asarray(POSE, jnp.float32))
    fields = faclib.apply(env.sysb.base_fields(), fac, trunk=env.trunk_body,
                          contact_geoms=env.contact_param_geoms, actuators=env.actuators,
                          leg_dofs=env.leg_dofs, leg_bodies=env.leg_bodies,
                          hip_side=env.hip_side)
    q = np.asarray(systems.home_qpos(env.base_sys, env.true_morph, env.default_pose(fac)))
    data = state.pipeline_state.replace(qpos=jnp.asarray(q, jnp.float32),
                                        ctrl=jnp.asarray(q[7:19], jnp.float32))
    info = dict(state.info, factors=fac, sys=fields)
    return jax.device_put(state.replace(pipeline_state=data, info=info), jax.devices()[0])


def _hand_model():
    """Go1's MJCF with the body factors written by hand (NumPy, by body name)."""
    m = systems.load_mj_model("go1")
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    m.body_inertia[bid("trunk")] *= np.asarray(TRUNK)
    for leg in systems.LEGS:
        side = systems.LEG_SIGNS[leg][1]
        for k, part in enumerate(systems.JOINTS):
            b = bid(f"{leg}_{part}")
            m.body_inertia[b] *= LEG[k]
            if part == "hip":
                m.body_ipos[b, 1] += side * COM[0]
            else:
                m.body_ipos[b, 2] += COM[k]
    return m


def _pose_offset12():
    out = []
    for leg in systems.LEGS:
        front = systems.LEG_SIGNS[leg][0] > 0
        out += [0.0, POSE[0] if front else POSE[1], POSE[2]]
    return np.asarray(out)


@pytest.fixture(scope="module")
def stepped():
    env = JoystickEnv(_config())
    state = _set_body_factors(env, jax.jit(env.reset)(jax.random.PRNGKey(5)))
    actions = 0.5 * jax.random.normal(jax.random.PRNGKey(6), (6, 12))
    step = jax.jit(env.step)
    states = [state]
    for a in actions:
        states.append(step(states[-1], a))
    assert not any(float(s.done) for s in states)
    return env, states, np.asarray(actions)


def test_body_arrays_match_hand_edit(stepped):
    env, states, _ = stepped
    sys = env.system(states[0])
    m = _hand_model()
    np.testing.assert_allclose(np.asarray(sys.body_inertia), m.body_inertia, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(np.asarray(sys.body_ipos), m.body_ipos, atol=1e-6)
    # the edit changed something on every leg link (the test can fail)
    assert np.abs(m.body_ipos - systems.load_mj_model("go1").body_ipos).max() > 0.02


def test_offset_pose_start_and_steps_match_mujoco_c(stepped):
    env, states, actions = stepped
    q_def = np.asarray(env.q_default, np.float64) + _pose_offset12()
    np.testing.assert_allclose(np.asarray(env.default_pose(states[0].info["factors"])), q_def,
                               atol=1e-6)
    m = _hand_model()
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(states[0].pipeline_state.qpos, np.float64)
    np.testing.assert_allclose(d.qpos[7:19], q_def, atol=1e-6)
    # standing: the lowest foot sphere touches the floor at the offset pose
    mujoco.mj_kinematics(m, d)
    feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in systems.LEGS]
    low = min(d.geom_xpos[g, 2] - m.geom_size[g, 0] for g in feet)
    assert abs(low) < 1e-4, low
    ctrl = np.asarray(env.true_ctrl, np.float64)
    scale = ctrl[2] * np.where(np.arange(12) % 3 == 0, ctrl[3], 1.0)
    for t, a in enumerate(actions):
        d.ctrl[:] = q_def + scale * a
        mujoco.mj_step(m, d, env.cfg.decimation)
        got = np.asarray(states[t + 1].pipeline_state.qpos)
        # (dry-friction stick / slip in float32 vs float64: tests/test_env_actuators.py)
        np.testing.assert_allclose(got, d.qpos, atol=3e-3, err_msg=f"policy step {t}")
    # the joint observation is relative to the offset pose
    s = np.asarray(states[-1].obs["state"])
    np.testing.assert_allclose(
        s[obslib.STATE_LAYOUT["dof_pos"]] / env.cfg.obs.dof_pos_scale,
        np.asarray(states[-1].pipeline_state.qpos[7:19]) - q_def, atol=1e-5)
    # about the model's own pose the same actions go elsewhere (the test can tell them apart)
    d2 = mujoco.MjData(m)
    d2.qpos[:] = np.asarray(states[0].pipeline_state.qpos, np.float64)
    for a in actions:
        d2.ctrl[:] = np.asarray(env.q_default) + scale * a
        mujoco.mj_step(m, d2, env.cfg.decimation)
    assert np.abs(d2.qpos[7:19] - d.qpos[7:19]).max() > 0.05


def test_privileged_layout_grows_only_with_randomised_body_factors():
    r = faclib.ranges_from_config(default_config().factors)
    layout, size = obslib.privileged_layout(r)
    assert size == obslib.PRIVILEGED_SIZE == 32 and layout == obslib.PRIVILEGED_LAYOUT
    r2 = faclib.ranges_from_config(_config().factors)
    layout2, size2 = obslib.privileged_layout(r2)
    assert size2 == 32 + 12
    assert layout2["leg_com"] == slice(38, 41) and layout2["default_pose"] == slice(41, 44)
    f = faclib.nominal(r2)
    f["leg_inertia"] = jnp.asarray([2.0, 0.5, 1.25])
    f["default_pose"] = jnp.asarray([0.3, -0.3, 0.0])
    p = np.asarray(obslib.privileged_obs(f, r2, jnp.zeros(3), 2.0))
    assert p.shape == (44,)
    np.testing.assert_allclose(p[layout2["leg_inertia"]], [1.0, -1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(p[layout2["default_pose"]], [1.0, -1.0, 0.0], atol=1e-6)
    # nominal 1 in [0.5, 1.5]
    np.testing.assert_allclose(p[layout2["trunk_inertia"]], 0.0, atol=1e-6)


def test_base_factor_draws_unchanged_by_the_body_factors():
    """The body factors come from their own key: the other factors' draws are those of a
    config without them (older runs' episodes)."""
    c = default_config()
    r1 = faclib.ranges_from_config(c.factors)
    r2 = dict(r1, **faclib.ranges_from_config(_config().factors))
    r2 = {n: (r1[n] if n in faclib.BASE_NAMES else r2[n]) for n in faclib.NAMES}
    k = jax.random.PRNGKey(11)
    a, b = faclib.sample(k, r1), faclib.sample(k, r2)
    for n in faclib.BASE_NAMES:
        np.testing.assert_array_equal(np.asarray(a[n]), np.asarray(b[n]))
    assert float(jnp.abs(b["leg_com"]).max()) > 0


def test_observation_size_without_an_env_counts_the_body_factors(stepped):
    """load_policy sizes the networks from the config alone (api._obs_sizes): it must see the
    randomised body factors the env puts in the privileged vector."""
    from mcarl import api

    env, states, _ = stepped
    assert api._obs_sizes(env.cfg)["privileged"] == states[0].obs["privileged"].shape == (44,)
    assert env.observation_size["privileged"] == (44,)
