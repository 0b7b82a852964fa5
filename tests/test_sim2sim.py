"""Sim-to-sim in MuJoCo C (mcarl/sim2sim.py) against the MJX env, on a real tiny trained policy.

* MuJoCo C and the MJX env (``api.rollout``) agree for the same robot, commands and initial
  state (joint-angle and base-velocity noise drawn by the env, passed to sim2sim as
  ``init_qpos`` / ``init_qvel``): forward speed within 0.05 m/s, the same fall flags, and the
  qpos trajectories within 0.02 rad (joints) / 5 mm (base) over 2 s.
* The observation sim2sim builds at step 0 equals the env's at reset (state, history, clock,
  morph, ctrl, robot_id) for those states.
* Bad input fails before any rollout, naming what is wrong: unmappable joints, no floor, 11
  joints, unknown joint-map keys, a timestep the policy step is no multiple of.
* A user MJCF with other joint names, flipped knee axes and motor actuators runs through a
  joint map and reproduces the project's model.
* Divergence (exploding PD gains, NaN actions) is a fall, not a crash.
* Ground: ``rough_terrain``'s heights and start over the bumps; ``slope`` (gravity turned)
  moves the robot as a real ramp does under upright gravity (MuJoCo C, to rounding), with the
  IMU's gravity input and the floor's tilt test.
* Deployment effects: with the env's action latency pinned at 0 or 10 ms, MuJoCo C with the
  same ``latency`` reproduces the MJX trajectory (the comparison above, run for both) and with
  another of 0 / 10 / 20 ms departs more than twice as far; the same for the env's
  ``action_filter`` (0.5 in both, vs none in MuJoCo C); ``obs_noise`` adds k x the
  training amplitudes to ``state`` (and the history) on the IMU and encoder entries only, the
  same draws for every model of a batch, other draws for another seed; bad values fail before
  any rollout, naming the field.
* ``contact_bodies`` (the env's trunk / hip termination in MuJoCo C): its geometric test equals
  ``mj_geomDistance`` < 0 per env; a robot started upside down falls with it, not without;
  without it the default ``watch_bodies`` still record the touch (time, rate) and the tilt
  test names itself as the fall's cause.
* Smoothness and torque saturation: known signals, and a rollout's readings against its
  ``trace`` (the saturation counted again by replaying the targets one ``mj_step`` at a time).

One MJX rollout and batches of 4 envs (one jitted policy step) are shared by all tests.
"""
import copy
import json
import re

import jax
import mujoco
import numpy as np
import pytest

import mcarl
from mcarl import api, systems
from mcarl import evaluate as ev
from mcarl import sim2sim as s2s

from test_api import tiny_workdir  # noqa: E402  (shared 3-iteration training run)

COMMANDS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.3, 0.0], [0.0, 0.0, 1.0]],
                    np.float32)
SECONDS, SETTLE, DT = 2.0, 0.5, 0.02
HOLD = 1.0  # the MJX vs MuJoCo C comparison runs with an operator's heading loop in both
LATENCY = 0.01  # ... and with the PD targets 10 ms (2 of 4 physics steps) late in both
FILTER = 0.5  # ... and (another rollout) with the env's action low-pass in both
OBS_KEYS = ("state", "history", "clock", "morph", "ctrl", "robot_id", "privileged")


@pytest.fixture(scope="module")
def policy():
    return api.load_policy(tiny_workdir())


def _mjx_rollout(policy, latency):
    """MJX rollout of Go1 (feet-only collisions, the env's options), one env per command, with
    the env's initial joint noise and a base-velocity noise (a non-trivial first state) and an
    action latency of ``latency`` (the env factor's range pinned: its nominal value is clipped
    into it)."""
    cfg = copy.deepcopy(policy.config.env)
    cfg.init.base_vel_noise = 0.3
    cfg.factors.latency = (latency, latency)
    steps = int(round(SECONDS / DT))
    tr = jax.device_get(api.rollout(policy, robot="go1", commands=COMMANDS, num_envs=4,
                                    steps=steps, env_config=cfg, obs_keys=OBS_KEYS,
                                    key=jax.random.PRNGKey(3), heading_hold=HOLD))
    # the reset's velocities: level base, so world = body frame; obs noise is off
    obs_cfg = cfg.obs
    qvel0 = np.zeros((4, 18))
    from mcarl.envs.observations import PRIVILEGED_LAYOUT
    qvel0[:, 0:3] = tr.obs["privileged"][0, :, PRIVILEGED_LAYOUT["lin_vel"]] / obs_cfg.lin_vel_scale
    qvel0[:, 3:6] = tr.obs["state"][0, :, 0:3] / obs_cfg.ang_vel_scale
    assert np.abs(qvel0[:, :6]).max() > 0.05 and np.abs(tr.qpos0[:, 7:19] - tr.qpos0[0, 7:19]
                                                        ).max() > 1e-3
    return tr, np.asarray(tr.qpos0, np.float64), qvel0


@pytest.fixture(scope="module")
def mjx(policy):
    """The MJX rollout with the PD targets LATENCY late (the heading-hold and reset tests)."""
    return _mjx_rollout(policy, LATENCY)


@pytest.fixture(scope="module")
def mjx0(policy):
    """The MJX rollout without latency: the default path every evaluation runs."""
    return _mjx_rollout(policy, 0.0)


def _filtered(policy, alpha):
    """The policy with its training config's ``env.action_filter`` (the PD-target low-pass)."""
    cfg = policy.config
    cfg.env.action_filter = alpha
    return policy.replace(config_json=json.dumps(cfg.to_dict()))


@pytest.fixture(scope="module")
def mjxf(policy):
    """The MJX rollout of the policy with ``env.action_filter`` = FILTER, no latency."""
    return _mjx_rollout(_filtered(policy, FILTER), 0.0)


@pytest.mark.parametrize("rollout, latency", [("mjx0", 0.0), ("mjx", LATENCY), ("mjxf", 0.0)])
def test_matches_mjx_env(policy, request, rollout, latency):
    tr, qpos0, qvel0 = request.getfixturevalue(rollout)
    plain = policy
    if rollout == "mjxf":  # the env's action filter, in sim2sim from the policy's config
        policy = _filtered(policy, FILTER)
    fl = bool(policy.config.env.get("frictionloss", True))  # the env's joint model
    kw = dict(collisions="feet", frictionloss=fl, commands=COMMANDS, num_envs=1,
              seconds=SECONDS, settle_seconds=SETTLE, joint_noise=0.0, init_qpos=qpos0[:, None],
              init_qvel=qvel0[:, None], record=True, heading_hold=HOLD)
    res = s2s.sim2sim(policy, "go1", latency=latency, **kw)
    assert res.settings["heading_hold"] == HOLD
    assert res.settings["latency"] == latency
    assert res.settings["latency_substeps"] == round(latency / 0.005)
    want = ev.per_env_stats(tr.base_lin_vel[..., 0], tr.dones, tr.terminated, COMMANDS[:, 0],
                            DT, SETTLE, vy=tr.base_lin_vel[..., 1], wz=tr.base_ang_vel[..., 2],
                            cmd_wz=COMMANDS[:, 2], quat=tr.qpos[..., 3:7])
    got = {k: np.array([c.per_env[k][0] for c in res.commands])
           for k in ("speed", "vy", "heading_change_deg", "fell")}
    np.testing.assert_allclose(got["speed"], want["speed"], atol=0.05)
    np.testing.assert_allclose(got["vy"], want["vy"], atol=0.05)
    np.testing.assert_allclose(got["heading_change_deg"], want["heading_change_deg"], atol=2.0)
    np.testing.assert_array_equal(got["fell"], want["fell"])
    # the whole trajectory: float32 MJX vs float64 C depart mostly at the joints' dry-friction
    # (frictionloss) stick-slip transitions, ~1e-4 rad each (measured: <= 4e-3 rad, 0.7 mm)
    q = res.qpos[1:, :, 0]
    assert q.shape == tr.qpos.shape
    assert np.abs(q[..., 7:] - tr.qpos[..., 7:]).max() < 0.02
    assert np.abs(q[..., :3] - tr.qpos[..., :3]).max() < 0.005
    assert res.settings["substeps"] == 4 and res.settings["cone"] == "pyramidal"
    # the latency is what makes them agree: with another one MuJoCo C departs further (on
    # this tiny policy: 0.0034 rad matched at 0 ms, 0.0098 at 20 ms; on a quickstart policy at
    # 10 ms: 0.004 matched, 0.13-0.15 rad at 0 / 20 ms)
    matched = np.abs(q[..., 7:] - tr.qpos[..., 7:]).max()
    for other in (0.0, 0.02):
        if other != latency:
            q_o = s2s.sim2sim(policy, "go1", latency=other, **kw).qpos[1:, :, 0]
            far = np.abs(q_o[..., 7:] - tr.qpos[..., 7:]).max()
            assert far > 2 * matched, (other, far, matched)
    if plain is not policy:  # ... and so is the filter: without it MuJoCo C departs further
        q_o = s2s.sim2sim(plain, "go1", latency=latency, **kw).qpos[1:, :, 0]
        far = np.abs(q_o[..., 7:] - tr.qpos[..., 7:]).max()
        assert far > 2 * matched, (far, matched)
    d = res.to_dict()
    json.dumps(d, allow_nan=False)
    assert [c["command"] for c in d["commands"]] == COMMANDS.tolist()
    assert res.markdown().count("\n| (") == 4


def test_mjx_heading_hold_observes_the_numpy_commands(mjx):
    """The commands the MJX rollout wrote before each step are sim2sim.heading_hold_commands
    (numpy) of the heading after the previous step; the trajectory keeps the given ones."""
    tr, qpos0, _ = mjx
    qpos = np.concatenate([qpos0[None], tr.qpos[:-1]])  # the state before each step
    yaw = np.arctan2(2 * (qpos[..., 3] * qpos[..., 6] + qpos[..., 4] * qpos[..., 5]),
                     1 - 2 * (qpos[..., 5] ** 2 + qpos[..., 6] ** 2))
    seen = tr.obs["state"][..., 6:9] / np.array([2.0, 2.0, 0.25])
    moved = 0.0
    for t in range(len(tr.commands)):  # (an auto-reset's state is the next step's, in both)
        want = s2s.heading_hold_commands(COMMANDS, yaw[t], yaw[0], t * DT, HOLD)
        np.testing.assert_allclose(seen[t], want, atol=1e-4, err_msg=f"step {t}")
        moved = max(moved, float(np.abs(want[:, 2] - COMMANDS[:, 2]).max()))
    assert moved > 0.01  # the loop did correct
    np.testing.assert_array_equal(tr.commands[0], COMMANDS)


def test_initial_obs_equals_env_reset(policy, mjx):
    tr, qpos0, qvel0 = mjx
    model = s2s.prepare_model("go1", collisions="feet")  # obs do not depend on frictionloss
    for e in range(4):
        got = s2s.initial_obs(policy, model, qpos0[e], qvel0[e], COMMANDS[e])
        assert set(got) >= {"state", "history", "clock", "morph", "ctrl", "robot_id"}
        for k in ("state", "history", "clock", "morph", "ctrl", "robot_id"):
            np.testing.assert_allclose(got[k], tr.obs[k][0, e], atol=2e-6, err_msg=k)
    assert np.abs(got["state"][:3]).max() > 0  # a moving first state was compared


def test_standing_height_from_the_model():
    for robot in ("go1", "mini_cheetah"):
        m = s2s.prepare_model(robot)
        home = systems.load_mj_model(robot).key_qpos[0]
        assert m.standing_qpos[2] == pytest.approx(home[2] + s2s.CLEARANCE, abs=1e-9)
        np.testing.assert_allclose(m.standing_qpos[7:], home[7:], atol=1e-12)


# ------------------------------------------------------------------------------ user MJCFs
def _renamed_go2(flip_calf=True, motors=True):
    """systems' Go2 with joints renamed "fr_hip", ..., optionally knee axes flipped (-y, range
    negated) and position actuators replaced by motors."""
    xml = systems.to_mjcf("go2")

    def joint(mt):
        leg, j, rest = mt.group(1), mt.group(2), mt.group(3)
        if flip_calf and j == "calf":
            lo, hi = map(float, re.search(r'range="(\S+) (\S+)"', rest).groups())
            rest = re.sub(r'range="[^"]*"', f'range="{-hi!r} {-lo!r}"', rest)
            rest = rest.replace('axis="0 1 0"', 'axis="0 -1 0"')
        return f'<joint name="{leg.lower()}_{j}"{rest}'

    xml = re.sub(r'<joint name="(FR|FL|RR|RL)_(hip|thigh|calf)_joint"([^>]*)', joint, xml)
    if motors:
        xml = re.sub(r"<actuator>.*</actuator>", "<actuator>" + "".join(
            f'<motor name="m_{leg}_{j}" joint="{leg.lower()}_{j}" gear="1"/>'
            for leg in systems.LEGS for j in systems.JOINTS) + "</actuator>", xml, flags=re.S)
    else:
        xml = re.sub(r"<actuator>.*</actuator>", "", xml, flags=re.S)
    return xml


def _map(flip_calf=True):
    return {f"{leg}_{j}_joint": ("-" if flip_calf and j == "calf" else "") + f"{leg.lower()}_{j}"
            for leg in systems.LEGS for j in systems.JOINTS}


def test_user_mjcf_with_joint_map_matches_own_model(policy, tmp_path):
    path = tmp_path / "go2_renamed.xml"
    path.write_text(_renamed_go2())
    jmap = tmp_path / "map.json"
    jmap.write_text(json.dumps(_map()))
    user = s2s.prepare_model("go2", mjcf=str(path), joint_map=str(jmap))
    own = s2s.prepare_model("go2")
    assert user.model.nu == 12 and user.model.actuator(0).name == "mcarl_pd_FR_hip"
    np.testing.assert_array_equal(user.signs, [1, 1, -1] * 4)
    want = own.standing_qpos.copy()
    want[7:] *= np.tile([1, 1, -1], 4)  # the model's knee angles are the policy's negated
    np.testing.assert_allclose(user.standing_qpos, want, atol=1e-9)
    own_r, user_r = s2s.evaluate(policy, [own, user], COMMANDS[:2], num_envs=1, seconds=SECONDS,
                                 settle_seconds=SETTLE)
    for a, b in zip(own_r.commands, user_r.commands):
        assert b.speed_mean == pytest.approx(a.speed_mean, abs=1e-4)
        assert b.heading_change_deg == pytest.approx(a.heading_change_deg, abs=1e-2)
        assert b.fall_rate == a.fall_rate
    assert user_r.source == str(path)


def test_bad_models_raise_before_any_rollout():
    renamed = _renamed_go2(flip_calf=False, motors=False)
    with pytest.raises(ValueError, match=r"FR_hip_joint.*fr_hip") as err:
        s2s.prepare_model("go2", mjcf=renamed)
    assert "12 hinge joints" in str(err.value)
    with pytest.raises(ValueError, match=r"FR_calf_joint -> fr_knee"):
        s2s.prepare_model("go2", mjcf=renamed, joint_map=dict(_map(False), FR_calf_joint="fr_knee"))
    with pytest.raises(ValueError, match="unknown policy joints"):
        s2s.prepare_model("go2", joint_map={"FR_knee_joint": "x"})
    no_floor = re.sub(r'<geom name="floor"[^>]*/>', "", systems.to_mjcf("go2"))
    with pytest.raises(ValueError, match="no floor"):
        s2s.prepare_model("go2", mjcf=no_floor)
    eleven = re.sub(r'<joint name="RL_calf_joint"[^>]*/>', "", systems.to_mjcf("go2"))
    with pytest.raises(ValueError, match=r"RL_calf_joint.*11 hinge joints"):
        s2s.prepare_model("go2", mjcf=eleven)


def test_timestep_must_divide_the_policy_step(policy):
    m = s2s.prepare_model("go1", options={"timestep": 0.003})
    with pytest.raises(ValueError, match="not an integer multiple"):
        s2s.evaluate(policy, [m], num_envs=1, seconds=1.0, settle_seconds=0.5)
    assert s2s.prepare_model("go1", options={"timestep": 0.002}).substeps(DT) == 10


# ------------------------------------------------------------------------------ terrain
def _floor_heights(mm, xs, ys):
    """The floor's height at each (x, y): a ray cast down onto the world's floor geoms."""
    m, d = mm.model, mujoco.MjData(mm.model)
    mujoco.mj_kinematics(m, d)
    floors, _ = s2s._contact_geoms(m, mm.base_body)
    out = np.empty((len(ys), len(xs)))
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            dist = min(s2s._ray_geom(m, d, f, np.array([x, y, 1.0]), np.array([0.0, 0, -1]))
                       for f in floors)
            out[i, j] = 1.0 - dist
    return out


def test_rough_terrain_heights_and_standing_start():
    amp, grid = 0.02, np.arange(-2.0, 2.01, 0.2)
    flat = s2s.prepare_model("go1")
    rough = s2s.prepare_model("go1", model_edit=s2s.rough_terrain(amp, seed=3))
    assert rough.model.nhfield == 1 and rough.model.geom_type[0] == mujoco.mjtGeom.mjGEOM_HFIELD
    h = _floor_heights(rough, grid, grid)
    patch = np.outer(np.abs(grid) <= 0.5 + 1e-9, np.abs(grid) <= 0.5 + 1e-9)
    np.testing.assert_allclose(h[patch], 0.0, atol=1e-9)  # the start patch
    out = h[~patch]
    assert np.all(np.abs(out) <= amp + 1e-9)
    assert np.std(out) == pytest.approx(amp / np.sqrt(3), rel=0.15)  # uniform in +-amp
    # linear between the grid points (MuJoCo's height field): a midpoint of an edge
    mid = _floor_heights(rough, [1.1], [1.0])[0, 0]
    assert mid == pytest.approx(0.5 * (h[15, 15] + h[15, 16]), abs=1e-9)
    # the same ground for a seed, another for another seed
    np.testing.assert_array_equal(
        _floor_heights(s2s.prepare_model("mini_cheetah", model_edit=s2s.rough_terrain(
            amp, seed=3)), grid, grid), h)
    other = _floor_heights(s2s.prepare_model("go1", model_edit=s2s.rough_terrain(
        amp, seed=4)), grid, grid)
    assert np.abs(other - h).max() > amp / 2
    # on the flat start patch the robot stands as on the plane: 1 mm up, MuJoCo's contacts
    # agree (2 mm lower it penetrates by 1 mm)
    assert rough.floor_z == 0.0
    np.testing.assert_allclose(rough.standing_qpos, flat.standing_qpos, atol=1e-9)
    m, d = rough.model, mujoco.MjData(rough.model)
    for dz, depth in ((0.0, None), (-2 * s2s.CLEARANCE, -s2s.CLEARANCE)):
        d.qpos[:] = rough.standing_qpos
        d.qpos[2] += dz
        mujoco.mj_forward(m, d)
        floor_d = [d.contact[i].dist for i in range(d.ncon) if 0 in d.contact[i].geom]
        if depth is None:
            assert all(x > 0 for x in floor_d)
        else:
            assert min(floor_d) == pytest.approx(depth, abs=1e-6)


def test_rough_terrain_start_over_bumps_and_bad_input(policy):
    """Without the flat patch the start height comes from the bumps under the feet: the
    lowest foot 1 mm above the ground there (MuJoCo's contacts agree), and a rollout runs on
    it; bad arguments and a model without a level plane fail naming the field."""
    rough = s2s.prepare_model("go1", model_edit=s2s.rough_terrain(0.03, flat_half_width=0.0,
                                                                  seed=1))
    m, d = rough.model, mujoco.MjData(rough.model)
    d.qpos[:] = rough.standing_qpos
    d.qpos[2] -= 0.005
    mujoco.mj_forward(m, d)
    assert min(d.contact[i].dist for i in range(d.ncon) if 0 in d.contact[i].geom) < -0.003
    flat = s2s.prepare_model("go1")
    assert abs(rough.standing_qpos[2] - flat.standing_qpos[2]) > 1e-3
    res = s2s.evaluate(policy, [rough], COMMANDS, num_envs=1, seconds=0.5,
                       settle_seconds=0.2)[0]  # (the batch size of the module's other tests)
    assert all(np.isfinite(c.speed_mean) for c in res.commands)
    for kw, field in ((dict(amplitude=0.0), "amplitude"), (dict(amplitude=0.01, spacing=-1),
                                                          "spacing"),
                      (dict(amplitude=0.01, flat_half_width=20.0), "flat_half_width")):
        with pytest.raises(ValueError, match=field):
            s2s.rough_terrain(**kw)
    boxed = re.sub(r'(<geom name="floor" type=)"plane"([^>]*) size="0 0 0.05"',
                   r'\1"box"\2 size="20 20 0.05" pos="0 0 -0.05"', systems.to_mjcf("go1"))
    assert '<geom name="floor" type="box"' in boxed
    with pytest.raises(ValueError, match="no collidable level plane"):
        s2s.prepare_model("go1", mjcf=boxed, model_edit=s2s.rough_terrain(0.01))


def test_slope_is_a_ramp_under_upright_gravity(policy):
    """``slope(deg)`` (gravity turned, the floor kept) against a real ramp in MuJoCo C: the
    floor plane rotated by -deg about y under upright gravity, the robot placed on it by the
    same rotation. Holding its default pose the robot slides and settles the same way in both
    (positions mapped by the rotation, joints equal) for 1 s, uphill and downhill. The policy's
    gravity input is the IMU's (the turned gravity in the base frame), the tilt test is
    against the floor (a robot on a 20 deg ramp under a 15 deg limit has not fallen), and bad
    input fails."""
    for deg in (10.0, -20.0):
        a = np.radians(deg)
        turned = s2s.prepare_model("go1", model_edit=s2s.slope(deg))
        np.testing.assert_allclose(turned.model.opt.gravity,
                                   9.81 * np.array([-np.sin(a), 0.0, -np.cos(a)]), atol=1e-9)
        spec = turned.spec.copy()  # the same model (PD actuators, options), gravity upright
        spec.option.gravity = [0.0, 0.0, -9.81]
        floor = [g for g in spec.worldbody.geoms if g.name == "floor"][0]
        q_rot = np.array([np.cos(-a / 2), 0.0, np.sin(-a / 2), 0.0])  # -deg about y
        floor.quat = q_rot
        m_ramp = spec.compile()
        R = np.array([[np.cos(a), 0.0, -np.sin(a)], [0.0, 1.0, 0.0], [np.sin(a), 0.0, np.cos(a)]])
        np.testing.assert_allclose(R @ np.array([0, 0, 1.0]), [-np.sin(a), 0, np.cos(a)])
        d_t, d_r = mujoco.MjData(turned.model), mujoco.MjData(m_ramp)
        q0 = turned.standing_qpos.copy()
        d_t.qpos[:] = q0
        d_r.qpos[:] = q0
        d_r.qpos[0:3] = R @ q0[0:3]
        mujoco.mju_mulQuat(d_r.qpos[3:7], q_rot, q0[3:7].copy())
        # the PD actuators (prepare_model's) hold the default pose
        ctrl = turned.joint_qpos(turned.q_default)
        d_t.ctrl[turned.actuators] = ctrl
        d_r.ctrl[turned.actuators] = ctrl
        moved = 0.0
        for _ in range(10):
            mujoco.mj_step(turned.model, d_t, nstep=20)
            mujoco.mj_step(m_ramp, d_r, nstep=20)
            # the same physics in two frames: equal to rounding (measured 1e-15)
            np.testing.assert_allclose(d_r.qpos[0:3], R @ d_t.qpos[0:3], atol=1e-9)
            np.testing.assert_allclose(d_r.qpos[7:], d_t.qpos[7:], atol=1e-9)
            moved = max(moved, float(np.abs(d_t.qpos[0] - q0[0])))
        assert moved > 0.05  # it moves along the ramp (9 / 50 cm): not a trivial agreement
        # the IMU reading at the start (base level on the floor): the turned gravity
        obs = s2s.initial_obs(policy, turned)
        np.testing.assert_allclose(obs["state"][3:6], [-np.sin(a), 0.0, -np.cos(a)], atol=1e-6)
    # the tilt test reads the floor: 20 deg from gravity, level on the ramp, under a 15 deg
    # limit the robot has not fallen
    res = s2s.evaluate(policy, [turned], COMMANDS, num_envs=1, seconds=0.5,
                       settle_seconds=0.2, max_tilt_deg=15.0)[0]
    assert all(c.fall_rate == 0.0 for c in res.commands)
    for bad in (45.0, -50.0, float("nan")):
        with pytest.raises(ValueError, match="degrees"):
            s2s.slope(bad)
    spec = mujoco.MjSpec.from_string(systems.to_mjcf("go1"))
    spec.option.gravity = [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="no gravity"):
        s2s.prepare_model("go1", mjcf=spec, model_edit=s2s.slope(5.0))


# ------------------------------------------------------------------------------ divergence
def _explode(spec):
    for a in spec.actuators:
        a.gainprm[0] = 1e9
        a.biasprm[1] = -1e9
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE


def test_divergence_is_a_fall(policy):
    res = mcarl.sim2sim(policy, "go1", model_edit=_explode, commands=COMMANDS, num_envs=1,
                        seconds=1.0, settle_seconds=0.5)
    assert all(c.fall_rate == 1.0 and all(c.per_env["diverged"]) for c in res.commands)
    assert all(c.fall_causes == {"diverged": 1} and c.per_env["fall_cause"] == ["diverged"]
               for c in res.commands)
    assert all(c.time_to_fall_s <= 0.2 for c in res.commands)
    nan_policy = policy.replace(params=jax.tree.map(lambda x: x * np.nan, policy.params))
    res = s2s.sim2sim(nan_policy, "go1", commands=COMMANDS, num_envs=1, seconds=1.0,
                      settle_seconds=0.5)
    for c in res.commands:
        assert c.fall_rate == 1.0 and c.time_to_fall_s == pytest.approx(DT)
        assert c.speed_mean == 0.0 and c.per_env["diverged"] == [True]
    json.dumps(res.to_dict(), allow_nan=False)


# ------------------------------------------------------------------------------ pushes
def test_push_adds_the_velocity_in_the_heading_frame(policy):
    m = s2s.prepare_model("go1")
    io = s2s._PolicyIO(policy)
    qpos = m.standing_qpos.copy()
    yaw = 0.7
    qpos[3:7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    B = s2s._Batch(io, [m], s2s.parse_commands([0.0]), 2, 0, 0.0, init_qpos=qpos)
    v0 = B.datas[1].qvel[:3].copy()
    B.push(1, np.pi / 2, 0.8)  # to the robot's left
    np.testing.assert_allclose(B.datas[1].qvel[:3] - v0,
                               [0.8 * np.cos(yaw + np.pi / 2), 0.8 * np.sin(yaw + np.pi / 2), 0],
                               atol=1e-12)
    np.testing.assert_allclose(s2s.Push(1.0, 0.5).angles(4), [0, np.pi / 2, np.pi, 1.5 * np.pi])
    np.testing.assert_allclose(s2s.Push(1.0, 0.5, 90.0).angles(3), np.pi / 2)


def test_push_in_a_rollout(policy):
    m = s2s.prepare_model("go1")
    cmds = COMMANDS[:1]
    none, zero, hard = s2s.evaluate(policy, [m, m, m], cmds, num_envs=4, seconds=SECONDS,
                                    settle_seconds=SETTLE,
                                    push=[None, s2s.Push(1.0, 0.0), s2s.Push(1.0, 8.0)])
    a, b, c = none.commands[0], zero.commands[0], hard.commands[0]
    assert b.per_env == a.per_env  # a zero push changes nothing
    assert a.fall_rate == 0.0  # (the tiny policy stands for 2 s)
    assert c.fall_rate == 1.0 and min(c.per_env["fall_time_s"]) > 1.0  # falls after the shove
    assert hard.settings["push"] == dict(time_s=1.0, speed=8.0, angle_deg=None)
    assert none.settings["push"] is None
    with pytest.raises(ValueError, match=r"push.time_s must be in \(0, seconds=2\)"):
        s2s.evaluate(policy, [m], cmds, num_envs=1, seconds=SECONDS, settle_seconds=SETTLE,
                     push=s2s.Push(2.5, 1.0))
    with pytest.raises(ValueError, match="one Push or None per model"):
        s2s.evaluate(policy, [m], cmds, num_envs=1, seconds=SECONDS, settle_seconds=SETTLE,
                     push=[None, None])
    with pytest.raises(ValueError, match="push.speed must be >= 0"):
        s2s.Push(1.0, -1.0).check(2.0)


# ------------------------------------------------------------------- latency, sensor noise
def test_obs_noise_enters_the_state_and_the_history(policy):
    """The noise sim2sim draws is added to ``state`` (and so to the history) at k x the
    training amplitudes: angular velocity, gravity, joint positions and velocities only."""
    from mcarl.envs import observations as obslib

    io = s2s._PolicyIO(policy)
    on = copy.deepcopy(policy.config.env.obs)
    on.add_noise = True
    want_amp = obslib.noise_amplitudes(on)
    np.testing.assert_array_equal(io.noise_amp, want_amp)
    L = obslib.STATE_LAYOUT
    for k in ("ang_vel", "gravity", "dof_pos", "dof_vel"):
        assert np.all(io.noise_amp[L[k]] > 0), k
    for k in ("command", "last_action"):
        assert not np.any(io.noise_amp[L[k]]), k
    m = s2s.prepare_model("go1")
    B = s2s._Batch(io, [m], s2s.parse_commands([0.5]), 2, 0, 0.0)
    raw = B.raw_obs(np.zeros((2, 12)))
    hist = np.zeros((2, io.history_len, io.state_size), np.float32)
    phase = np.zeros(2, np.float32)
    zero = np.zeros((2, io.state_size), np.float32)
    clean, a0 = io.fn(policy, raw, hist, True, phase, B.fixed, zero)
    u = np.random.default_rng(0).uniform(-1, 1, (2, io.state_size)).astype(np.float32)
    noisy, a1 = io.fn(policy, raw, hist, True, phase, B.fixed, u * io.noise_amp)
    np.testing.assert_allclose(noisy["state"], np.asarray(clean["state"]) + u * io.noise_amp,
                               atol=1e-6)
    np.testing.assert_allclose(noisy["history"][:, -1], noisy["state"], atol=0)
    assert np.abs(np.asarray(a1) - np.asarray(a0)).max() > 0  # the policy sees it
    # the next step: the history keeps the noisy observation and appends the new noisy one
    u2 = np.random.default_rng(1).uniform(-1, 1, (2, io.state_size)).astype(np.float32)
    nxt, _ = io.fn(policy, raw, noisy["history"], False, phase, B.fixed, 2 * u2 * io.noise_amp)
    np.testing.assert_allclose(nxt["history"][:, -2], noisy["state"], atol=0)
    np.testing.assert_allclose(nxt["state"], np.asarray(clean["state"]) + 2 * u2 * io.noise_amp,
                               atol=1e-6)
    np.testing.assert_allclose(nxt["history"][:, -1], nxt["state"], atol=0)


def test_latency_and_noise_in_a_rollout(policy):
    m = s2s.prepare_model("go1")
    # no initial joint noise: the seed then draws the observation noise only
    kw = dict(num_envs=2, seconds=1.0, settle_seconds=0.5, seed=4, joint_noise=0.0)
    base, zero, noisy, again, late = s2s.evaluate(
        policy, [m] * 5, COMMANDS[1:2], **kw, latency=[0.0, 0.0, 0.0, 0.0, 0.02],
        obs_noise=[0.0, 0.0, 1.0, 1.0, 0.0])
    assert zero.commands[0].per_env == base.commands[0].per_env
    # the same draws for every model of a batch: the two noisy models are one rollout twice
    assert noisy.commands[0].per_env == again.commands[0].per_env
    assert noisy.commands[0].per_env["speed"] != base.commands[0].per_env["speed"]
    assert late.commands[0].per_env["speed"] != base.commands[0].per_env["speed"]
    assert (noisy.settings["obs_noise"], late.settings["latency"],
            late.settings["latency_substeps"]) == (1.0, 0.02, 4)
    assert base.settings["latency"] == 0.0 and base.settings["obs_noise"] == 0.0
    # another seed draws other noise
    other = s2s.evaluate(policy, [m], COMMANDS[1:2], **dict(kw, seed=5), obs_noise=1.0)[0]
    assert other.commands[0].per_env["speed"] != noisy.commands[0].per_env["speed"]
    assert "latency 20 ms" in late.markdown() and "obs noise x1" in noisy.markdown()


def test_noise_sensors_pick_entries_of_the_same_draws(policy):
    """``noise_sensors``: the mask covers exactly the sensors' STATE_LAYOUT entries; a rollout
    with gravity noise only departs from the noiseless one and from the all-sensor one, and
    the four sensors named in another order are the all-sensor rollout (per model, in one
    batch); the settings and the markdown name the sensors."""
    from mcarl.envs import observations as obslib

    L = obslib.STATE_LAYOUT
    np.testing.assert_array_equal(s2s.noise_mask(), s2s.noise_mask(s2s.NOISE_SENSORS))
    for x in s2s.NOISE_SENSORS:
        m = s2s.noise_mask((x,))
        assert m[L[x]].min() == 1.0 and m.sum() == np.ones(obslib.STATE_SIZE)[L[x]].sum(), x
    assert not s2s.noise_mask()[L["command"]].any() and not s2s.noise_mask()[
        L["last_action"]].any()
    m = s2s.prepare_model("go1")
    kw = dict(num_envs=2, seconds=1.0, settle_seconds=0.5, seed=4, joint_noise=0.0)
    base, every = s2s.evaluate(policy, [m] * 2, COMMANDS[1:2], **kw, obs_noise=[0.0, 1.0])
    # one sequence per model: gravity only, and the four named in another order
    grav, named = s2s.evaluate(policy, [m] * 2, COMMANDS[1:2], **kw, obs_noise=1.0,
                               noise_sensors=[("gravity",),
                                              ("dof_vel", "dof_pos", "gravity", "ang_vel")])
    sp = lambda r: r.commands[0].per_env["speed"]  # noqa: E731
    assert sp(grav) != sp(base) and sp(grav) != sp(every)
    assert named.commands[0].per_env == every.commands[0].per_env
    assert grav.settings["noise_sensors"] == ["gravity"]
    assert every.settings["noise_sensors"] == list(s2s.NOISE_SENSORS)
    assert "obs noise x1 (gravity)" in grav.markdown()
    assert "obs noise x1)" in every.markdown()


def test_bad_latency_and_noise_raise_before_any_rollout(policy):
    m = s2s.prepare_model("go1")
    run = dict(num_envs=1, seconds=1.0, settle_seconds=0.5)
    for kw, msg in ((dict(latency=-0.01), r"latency must be >= 0 \(s\)"),
                    (dict(latency=0.03), r"latency: 0.03 s for go1; allowed 0 to the policy "
                                         r"step 0.02 s"),
                    (dict(latency=[0.0, 0.01]), r"latency: a list needs one finite number "
                                                r"\(s\) per model \(1\), got 2"),
                    (dict(obs_noise=[1.0, None]), r"obs_noise: a list needs one"),
                    (dict(obs_noise=[None]), r"obs_noise: expected a finite number"),
                    (dict(latency="10ms"), "latency must be a finite number"),
                    (dict(obs_noise=-1.0), r"obs_noise must be >= 0"),
                    (dict(obs_noise=float("nan")), "obs_noise must be a finite number"),
                    (dict(noise_sensors="gravity"), r"noise_sensors: 'gravity' is a string"),
                    (dict(noise_sensors=("imu",)), r"noise_sensors: unknown \['imu'\]; "
                                                   r"allowed a non-empty sequence of"),
                    (dict(noise_sensors=()), r"noise_sensors: empty"),
                    (dict(noise_sensors=[("gravity",), ("ang_vel",)]),
                     r"noise_sensors: a sequence of .* or a list of one such sequence per "
                     r"model \(1\)")):
        with pytest.raises(ValueError, match=msg):
            s2s.evaluate(policy, [m], COMMANDS[:1], **run, **kw)


# ------------------------------------------------------------------------------ body contacts
def test_body_contact_test_matches_mujoco_geom_distance(policy, tmp_path):
    """``contact_bodies``' geometric test on MuJoCo C data equals ``mj_geomDistance`` < 0 to
    the floor, per env, for random base poses and joint angles; the bodies are found through
    the joint map (a renamed user MJCF gets the same geoms)."""
    m = s2s.prepare_model("go1")
    user = s2s.prepare_model("go2", mjcf=_renamed_go2(), joint_map=_map())
    own = s2s.prepare_model("go2")
    for kind in s2s.CONTACT_BODIES:
        got = [(t, ids.tolist()) for t, ids in user.body_geoms[kind]]
        assert got == [(t, ids.tolist()) for t, ids in own.body_geoms[kind]] and got, kind
    n = 64
    batch = s2s._Batch(s2s._PolicyIO(policy), [m, own], COMMANDS[:1], n, 0, 0.0)
    rng = np.random.default_rng(0)
    floor = m.model.geom("floor").id
    for i, d in enumerate(batch.datas):
        mm = batch.models[batch.model_of[i]]
        d.qpos[2] = rng.uniform(0.02, 0.35)
        quat = rng.normal(size=4)
        d.qpos[3:7] = quat / np.linalg.norm(quat)
        d.qpos[7:19] += rng.uniform(-1.0, 1.0, 12)
        mujoco.mj_kinematics(mm.model, d)
    for kinds in (("trunk",), ("trunk", "hip"), ("thigh", "calf")):
        groups = [tuple(g for k in kinds for g in mm.body_geoms[k]) for mm in batch.models]
        got = batch.touching(groups, np.zeros(batch.N))
        want = np.array([min(mujoco.mj_geomDistance(mm.model, d, floor, int(g), 1.0, None)
                             for _, ids in groups[batch.model_of[i]] for g in ids) < 0
                         for i, d in enumerate(batch.datas)
                         for mm in [batch.models[batch.model_of[i]]]])
        np.testing.assert_array_equal(got, want, err_msg=str(kinds))
        assert 0 < want.sum() < batch.N, kinds  # both outcomes occur


def test_trunk_contact_is_a_fall_only_when_asked(policy):
    """Upside down with the tilt and height tests off: the trunk lands on the floor, a fall
    with ``contact_bodies=("trunk",)``, none without."""
    m = s2s.prepare_model("go1")
    q = m.standing_qpos.copy()
    q[3:7] = (0.0, 1.0, 0.0, 0.0)  # 180 deg about x: the legs point up
    kw = dict(num_envs=1, seconds=1.0, settle_seconds=0.5, joint_noise=0.0, init_qpos=q,
              min_height=0.0, max_tilt_deg=180.0)
    (off,) = s2s.evaluate(policy, [m], COMMANDS[:1], **kw)
    on = s2s.sim2sim(policy, "go1", commands=COMMANDS[:1], contact_bodies=("trunk",), **kw)
    (blind,) = s2s.evaluate(policy, [m], COMMANDS[:1], watch_bodies=(), **kw)
    (tilt,) = s2s.evaluate(policy, [m], COMMANDS[:1], **dict(kw, max_tilt_deg=60.0))
    assert off.commands[0].fall_rate == 0.0
    assert on.commands[0].fall_rate == 1.0 and 0.05 < on.commands[0].time_to_fall_s < 0.6
    assert on.commands[0].fall_causes == {"contact": 1}
    # not a fall without contact_bodies, but the default watch (trunk, hips) records the
    # touch, at the step the contact test ends the episode with contact_bodies
    c = off.commands[0]
    assert c.fall_causes == {} and c.per_env["fall_cause"] == [None]
    assert c.touch_rate == 1.0 and c.per_env["touched"] == [True]
    (both,) = s2s.evaluate(policy, [m], COMMANDS[:1], contact_bodies=s2s.WATCH_BODIES, **kw)
    assert c.per_env["touch_time_s"][0] == pytest.approx(both.commands[0].time_to_fall_s)
    assert c.per_env["touch_time_s"][0] <= on.commands[0].time_to_fall_s
    assert on.commands[0].touch_rate == 1.0 and both.commands[0].fall_causes == {"contact": 1}
    assert blind.commands[0].touch_rate is None and blind.commands[0].per_env["touched"] is None
    # upside down from the start: the tilt test fires first (no contact yet)
    assert tilt.commands[0].fall_causes == {"tilt": 1}
    assert tilt.commands[0].time_to_fall_s == pytest.approx(DT)
    # fell before touching; then the smoothness and saturation columns: too few valid steps
    assert tilt.markdown().rstrip().endswith("| tilt 1 | 0.00 | - | - | - |")
    assert off.markdown().rstrip().endswith("| - | - | 1.00 | - | - | - |")
    assert "| trunk / hip on floor |" in off.markdown()  # the column names the watched kinds
    assert "| body on floor |" in blind.markdown() and "trunk / hip" not in blind.markdown()
    for field in ("contact_bodies", "watch_bodies"):
        for bad, msg in ((("foot",), r"unknown \['foot'\]"), ("trunk", "'trunk' is a string")):
            with pytest.raises(ValueError, match=field + ": " + msg + ".*allowed"):
                s2s.evaluate(policy, [m], COMMANDS[:1], **{field: bad}, **kw)


def test_smoothness_of_known_signals():
    """A 3 Hz trot-like joint motion has no vibration, a 25 Hz alternation (the policy step's
    Nyquist) is all vibration; the PD-target rate is the RMS step change; fewer valid steps
    than SMOOTH_MIN_S give None."""
    T, dt = 300, DT
    t = np.arange(T) * dt
    slow = 0.3 * np.sin(2 * np.pi * 3.0 * t)[:, None, None] * np.ones((1, 2, 12))
    fast = 0.2 * (-1.0) ** np.arange(T)[:, None, None] * np.ones((1, 2, 12))
    rate, vib = s2s.smoothness(slow, np.gradient(slow, dt, axis=0), 50, [T, T], dt)
    d = np.diff(slow[50:, 0, 0])
    assert rate[0] == pytest.approx(float(np.sqrt(np.mean(d ** 2))), rel=1e-6)
    assert max(vib) < 0.02
    rate, vib = s2s.smoothness(fast, fast / dt, 50, [T, 50 + int(0.5 / dt)], dt)
    assert rate[0] == pytest.approx(0.4) and vib[0] > 0.98
    assert rate[1] is None and vib[1] is None  # 0.5 s of valid steps: too few


def test_smoothness_of_a_rollout_matches_its_trace(policy):
    """``evaluate``'s per-env PD-target rate and vibration are ``smoothness`` of the targets and
    joint velocities ``trace`` records for the same rollout (seed, joint noise, no latency)."""
    own = s2s.prepare_model("go1")
    res, = s2s.evaluate(policy, [own], COMMANDS[1:2], num_envs=1, seconds=SECONDS,
                        settle_seconds=SETTLE)
    c = res.commands[0]
    T = int(round(SECONDS / DT))
    tr = s2s.trace(policy, own, COMMANDS[1:2], seconds=SECONDS + DT)
    fall = c.per_env["fall_time_s"][0]
    end = T if fall is None else int(round(fall / DT)) - 1
    # trace's qd is read before a step: the one after step t is its row t + 1
    rate, vib = s2s.smoothness(np.swapaxes(tr["q_target"][:, :T], 0, 1),
                               np.swapaxes(tr["qd"][:, 1:T + 1], 0, 1),
                               int(round(SETTLE / DT)), [end], DT)
    assert rate[0] is not None and rate[0] > 0
    assert c.per_env["target_rate"][0] == pytest.approx(rate[0], rel=1e-4)
    assert c.per_env["vibration"][0] == pytest.approx(vib[0], abs=1e-4)
    assert c.target_rate == c.per_env["target_rate"][0]
    assert "PD-target rate" in res.markdown()


def _replay(mm, q_target, end):
    """The actuator forces [steps, 12] of every physics step of replaying the PD targets
    ``q_target`` [T, 12] (policy convention) on a fresh MjData of ``mm`` for ``end`` policy
    steps from its standing state (``evaluate``'s start with no joint noise)."""
    m, d = mm.model, mujoco.MjData(mm.model)
    d.qpos[:] = mm.standing_qpos
    d.ctrl[mm.actuators] = mm.joint_qpos(mm.q_default)
    mujoco.mj_forward(m, d)
    forces = []
    for t in range(end):
        d.ctrl[mm.actuators] = mm.joint_qpos(q_target[t])
        for _ in range(mm.substeps(DT)):
            mujoco.mj_step(m, d)
            forces.append(d.actuator_force[mm.actuators].copy())
    return np.array(forces)


def test_torque_saturation_counts_every_physics_step(policy):
    """``evaluate``'s torque saturation (the worst motor's share of the valid time at its
    force limit, and which joint) equals a count made by replaying the rollout's PD targets
    (``trace``: the same rollout) one ``mj_step`` at a time on a fresh MjData, reading
    ``actuator_force`` against ``actuator_forcerange``. The torque limits are cut to the 60th
    percentile of the forces the policy uses on the model's own limits, and made asymmetric
    (twice that upward, by ``model_edit``: a force past the low bound's magnitude but below the
    high bound is not saturated), so some motor saturates part of the time; on the own limits
    none does."""
    kw = dict(num_envs=1, seconds=SECONDS, settle_seconds=SETTLE, joint_noise=0.0)
    T, settle = int(round(SECONDS / DT)), int(round(SETTLE / DT))
    own = s2s.prepare_model("go1")
    tr = s2s.trace(policy, own, COMMANDS[1:2], seconds=SECONDS, joint_noise=0.0)
    n = own.substeps(DT)
    used = np.abs(_replay(own, tr["q_target"][0], T)[settle * n:]).reshape(-1, 4, 3)
    ctrl = systems.robot_vectors("go1")[1].copy()
    ctrl[5:8] = np.percentile(used, 60, axis=(0, 1))  # hip, thigh, calf (LEG_JOINTS order)

    def asymmetric(spec):
        for a in spec.actuators:
            if a.name.startswith(s2s.PD_PREFIX):
                a.forcerange = [a.forcerange[0], -2.0 * a.forcerange[0]]

    weak = s2s.prepare_model("go1", ctrl=ctrl, model_edit=asymmetric)
    lo, hi = weak.model.actuator_forcerange[weak.actuators].T
    np.testing.assert_allclose(hi, -2.0 * lo)
    res_weak, res_own = s2s.evaluate(policy, [weak, own], COMMANDS[1:2], **kw)
    c = res_weak.commands[0]
    fall = c.per_env["fall_time_s"][0]
    end = T if fall is None else int(round(fall / DT)) - 1
    assert (end - settle) * DT >= s2s.SMOOTH_MIN_S, "the weak Go1 fell too early to measure"
    tr = s2s.trace(policy, weak, COMMANDS[1:2], seconds=SECONDS, joint_noise=0.0)
    forces = _replay(weak, tr["q_target"][0], end)[settle * n:]
    share = np.mean((forces <= lo) | (forces >= hi), axis=0)
    assert share.max() > 0.02
    # the bounds are read apart: |f| against the low bound's magnitude would count more
    assert np.mean(np.abs(forces) >= -lo, axis=0).sum() > share.sum()
    assert c.per_env["torque_saturation"][0] == pytest.approx(share.max(), abs=1e-9)
    assert c.per_env["saturated_joint"][0] == s2s.LEG_JOINTS[int(np.argmax(share))]
    assert c.torque_saturation == c.per_env["torque_saturation"][0]
    assert res_own.commands[0].torque_saturation == 0.0
    assert res_own.commands[0].per_env["saturated_joint"] == [None]
    assert "torque at limit" in res_weak.markdown()
    # too few valid steps: no reading
    assert s2s.torque_saturation(np.ones((1, 12)), [10], DT) == ([None], [None])
