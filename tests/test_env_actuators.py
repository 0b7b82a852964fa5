"""The actuator / joint factors (damping, dry friction, armature scales, action latency) and the
pushes against MuJoCo C: the env's MJX step with fixed factor values equals ``mj_step`` on the
same MJCF whose joint arrays were scaled by hand, whose PD target is held for the latency and
whose base velocity gets the env's push at the push steps.

Each factor's range is set to a single value (low == high), so sampling returns exactly it.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl import systems
from mcarl.envs import JoystickEnv, default_config

SCALES = {"damping": (0.5, 1.5, 0.25), "frictionloss": (2.0, 0.5, 1.0),
          "armature": (1.0, 2.5, 0.3)}
LATENCY = 0.01  # s: 2 of the 4 physics steps of a policy step keep the previous target
PUSH_S = 0.04   # a push every 2 policy steps (episode steps 2 and 4 of the 6 stepped)


def _config():
    c = default_config()
    c.morph_mode = "fixed"
    c.robot = "go1"
    c.obs.add_noise = False
    c.history_len = 2
    for name, v in (("friction", 1.0), ("restitution", 0.0), ("payload", 0.0),
                    ("com_displacement", 0.0), ("motor_strength", 1.0),
                    ("latency", LATENCY), ("contact_softness", 0.0)):
        c.factors[name] = (v, v)
    for name in SCALES:  # one range for the three joint types: set per type below
        c.factors[name] = (0.0, 2.5)
    c.push.interval_s = PUSH_S
    c.push.max_vel_xy = 0.3  # (1 m/s shoves make feet slip: float32 vs 64 part at the slips)
    return c


def _reset_with_scales(env):
    """A reset state of ``env`` whose joint-type scales are SCALES (drawn per episode, so
    overwritten the way the env's reset writes them: factors.apply on the base leaves),
    committed to the device as step's own outputs are (one compile of step: an uncommitted
    first input compiles it a second time for the second call)."""
    from mcarl.envs import factors as faclib

    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    fac = dict(state.info["factors"])
    for name, v in SCALES.items():
        fac[name] = jnp.asarray(v, jnp.float32)
    fields = faclib.apply(env.sysb.base_fields(), fac, trunk=env.trunk_body,
                          contact_geoms=env.contact_param_geoms, actuators=env.actuators,
                          leg_dofs=env.leg_dofs, leg_bodies=env.leg_bodies,
                          hip_side=env.hip_side)
    info = dict(state.info, factors=fac, sys=fields)
    return jax.device_put(state.replace(info=info), jax.devices()[0])


def _step_six(env, state):
    """(the 7 states of 6 steps of random actions from ``state``, the actions [6, 12])."""
    actions = 0.8 * jax.random.normal(jax.random.PRNGKey(4), (6, 12))
    step = jax.jit(env.step)
    states = [state]
    for a in actions:
        states.append(step(states[-1], a))
    assert not any(float(s.done) for s in states)
    return states, np.asarray(actions)


def _c_start(m, env, state):
    """(MjData of ``m`` at ``state``'s qpos / qvel in float64, the default pose, the PD target
    scale per joint of the robot's control vector): MuJoCo C set up as the env's step."""
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos, np.float64)
    d.qvel[:] = np.asarray(state.pipeline_state.qvel, np.float64)
    ctrl = np.asarray(env.true_ctrl, np.float64)
    scale = ctrl[2] * np.where(np.arange(12) % 3 == 0, ctrl[3], 1.0)
    return d, np.asarray(env.q_default, np.float64), scale


@pytest.fixture(scope="module")
def stepped():
    env = JoystickEnv(_config())
    states, actions = _step_six(env, _reset_with_scales(env))
    pushes = np.asarray([jax.jit(env.push_velocity)(s.info) for s in states[:-1]], np.float64)
    return env, states, actions, pushes


def test_joint_arrays_scaled(stepped):
    env, states, _, _ = stepped
    sys = env.system(states[0])
    spec = systems.get_spec("go1")
    d = np.asarray(env.leg_dofs)
    for name, leaf in (("damping", "dof_damping"), ("frictionloss", "dof_frictionloss"),
                       ("armature", "dof_armature")):
        want = np.tile(np.asarray(getattr(spec, name)) * np.asarray(SCALES[name]), 4)
        np.testing.assert_allclose(np.asarray(getattr(sys, leaf))[d], want, rtol=1e-6)


def test_step_matches_mujoco_c_with_latency_and_pushes(stepped):
    env, states, actions, pushes = stepped
    # pushes before the physics of episode steps 2 and 4 only, within +-max_vel_xy
    hit = np.abs(pushes).max(axis=1) > 0
    np.testing.assert_array_equal(hit, [False, False, True, False, True, False])
    assert 0.05 < np.abs(pushes).max() <= 0.3
    m = systems.load_mj_model("go1")
    spec = systems.get_spec("go1")
    for name, leaf in (("damping", "dof_damping"), ("frictionloss", "dof_frictionloss"),
                       ("armature", "dof_armature")):
        getattr(m, leaf)[6:] = np.tile(np.asarray(getattr(spec, name)) * SCALES[name], 4)
    d, q0, scale = _c_start(m, env, states[0])
    hold = int(round(LATENCY / env.cfg.sim_dt))
    assert hold == 2
    prev = q0.copy()
    for t, a in enumerate(actions):
        target = q0 + scale * a
        d.qvel[0:2] += pushes[t]
        for i in range(env.cfg.decimation):
            d.ctrl[:] = prev if i < hold else target
            mujoco.mj_step(m, d)
        prev = target
        got = np.asarray(states[t + 1].pipeline_state.qpos)
        # dry-friction stick / slip switches amplify float32 round-off: 1e-4-1e-3 rad between
        # MJX and C within a few steps even on an unedited model (measured)
        np.testing.assert_allclose(got, d.qpos, atol=3e-3, err_msg=f"policy step {t}")
    # without the latency the trajectory differs (the test can tell the two apart)
    d2 = _c_start(m, env, states[0])[0]
    for t, a in enumerate(actions):
        d2.qvel[0:2] += pushes[t]
        d2.ctrl[:] = q0 + scale * a
        mujoco.mj_step(m, d2, env.cfg.decimation)
    assert np.max(np.abs(d2.qpos - d.qpos)) > 3e-2
    # without the pushes too
    d3 = _c_start(m, env, states[0])[0]
    prev = q0.copy()
    for t, a in enumerate(actions):
        target = q0 + scale * a
        for i in range(env.cfg.decimation):
            d3.ctrl[:] = prev if i < hold else target
            mujoco.mj_step(m, d3)
        prev = target
    assert np.max(np.abs(d3.qpos[:3] - d.qpos[:3])) > 1e-2, np.abs(d3.qpos[:3] - d.qpos[:3])


def test_latency_range_validated():
    from mcarl.envs import config as cfglib

    c = default_config()
    c.factors.latency = (0.0, 0.03)
    with pytest.raises(ValueError, match="factors.latency"):
        cfglib.validate(c)
    c = default_config()
    c.factors.damping = (-0.1, 1.0)
    with pytest.raises(ValueError, match="factors.damping"):
        cfglib.validate(c)
    c = default_config()
    c.push.interval_s = 0.01  # shorter than a policy step
    with pytest.raises(ValueError, match="push.interval_s"):
        cfglib.validate(c)
    c = default_config()
    c.push.max_vel_xy = -1.0
    with pytest.raises(ValueError, match="push.max_vel_xy"):
        cfglib.validate(c)


def test_friction_as_damping_matches_mujoco_c_and_has_no_rows():
    """``frictionloss_model = "damping"``: the MJX System has no friction-loss rows, and the
    env's step equals ``mj_step`` on the MJCF without dry friction whose leg damping is set,
    before every physics step, to the scaled damping + the scaled dry friction
    mu / max(|qdot|, frictionloss_delta) (the documented law, config.py)."""
    c = _config()
    c.frictionloss_model = "damping"
    c.factors.latency = (0.0, 0.0)
    c.push.interval_s = 0.0
    env = JoystickEnv(c)
    rows = JoystickEnv(_config())
    n_rows = lambda e: int(mujoco.mjx.make_data(e.base_sys)._impl.efc_J.shape[0])  # noqa: E731
    assert n_rows(rows) - n_rows(env) == 12  # the 12 leg dofs' friction rows are gone
    states, actions = _step_six(env, _reset_with_scales(env))

    spec = systems.get_spec("go1")
    m = systems.load_mj_model("go1", frictionloss=False)
    damp = np.tile(np.asarray(spec.damping) * SCALES["damping"], 4)
    mu = np.tile(np.asarray(spec.frictionloss) * SCALES["frictionloss"], 4)
    m.dof_armature[6:] = np.tile(np.asarray(spec.armature) * SCALES["armature"], 4)
    d, q0, scale = _c_start(m, env, states[0])
    df = _c_start(m, env, states[0])[0]  # the same motion without any dry friction, for scale
    for t, a in enumerate(actions):
        d.ctrl[:] = df.ctrl[:] = q0 + scale * a
        for _ in range(env.cfg.decimation):
            m.dof_damping[6:] = damp + mu / np.maximum(np.abs(d.qvel[6:]), c.frictionloss_delta)
            mujoco.mj_step(m, d)
            m.dof_damping[6:] = damp
            mujoco.mj_step(m, df)
        got = np.asarray(states[t + 1].pipeline_state.qpos)
        # no stick / slip switches without the rows: MJX and C agree to ~1e-6 rad (measured)
        np.testing.assert_allclose(got, d.qpos, atol=1e-4, err_msg=f"policy step {t}")
    # the friction term is visible at this tolerance (the test can tell it from no friction:
    # 0.02-0.03 rad apart, measured)
    assert np.max(np.abs(df.qpos[7:] - d.qpos[7:])) > 3e-3, np.abs(df.qpos[7:] - d.qpos[7:]).max()



def test_damping_zero_prob_reaches_the_system():
    """The env passes ``factors.damping_zero_prob`` to the draw: at 1 every episode's leg dofs
    are undamped in the System it steps (and the teacher's factor reads 0)."""
    c = _config()
    c.factors.damping = (0.5, 2.0)
    c.factors.damping_zero_prob = 1.0
    env = JoystickEnv(c)
    _, _, fields, fac, *_ = env._episode_params(jax.random.PRNGKey(0))
    assert float(jnp.abs(fac["damping"]).max()) == 0.0
    assert float(jnp.abs(fields["dof_damping"][np.asarray(env.leg_dofs)]).max()) == 0.0
