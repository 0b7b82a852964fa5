"""The training ground (mcarl/envs/terrain.py) against MuJoCo C's height field.

* ``surface(x, y)`` equals MuJoCo's own height field built from the same lattice
  (``hfield_window``, as ``sim2sim.rough_terrain`` builds it): the height ``mj_rayHfield``
  finds at random points (1e-6 m), and the normal of the triangle there (MuJoCo's contact
  normal of a sphere resting on it).
* JAX and NumPy give the same heights; the heights are uniform in +-amplitude, 0 on the start
  patch, another seed another ground.
* The env on it (one jitted step shared): a Go1 dropped onto the bumps moves as in MuJoCo C on
  the height field; on a ramp (``terrain.slope``: gravity turned) as in MuJoCo C under the
  same gravity, with the IMU's gravity input and the floor's tilt test.
"""
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl.envs import terrain

AMP, SPACING, FLAT, HALF, SEED = 0.03, 0.2, 0.5, 3.0, 11


def _hfield_model(seed=SEED, sphere=None):
    n, data, elevation, z0 = terrain.hfield_window(HALF, seed, AMP, SPACING, FLAT)
    spec = mujoco.MjSpec()
    spec.add_hfield(name="t", size=[HALF, HALF, elevation, 0.1], nrow=n, ncol=n,
                    userdata=data.tolist())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="t", pos=[0, 0, z0])
    if sphere is not None:
        b = spec.worldbody.add_body(pos=sphere)
        b.add_freejoint()
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0, 0], mass=1.0)
    return spec.compile()


def test_surface_is_mujocos_height_field():
    m = _hfield_model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-HALF + 0.3, HALF - 0.3, (400, 2))
    z, normal = terrain.surface(xy[:, 0], xy[:, 1], SEED, AMP, SPACING, FLAT, xp=np)
    ray = np.array([5.0 - mujoco.mj_rayHfield(m, d, 0, np.array([x, y, 5.0]),
                                              np.array([0.0, 0.0, -1.0])) for x, y in xy])
    np.testing.assert_allclose(z, ray, atol=1e-6)
    assert np.ptp(z) > AMP  # not flat
    # the normal: a sphere touching a triangle at its centre (farther than the radius from
    # its edges) gets MuJoCo's contact normal there
    cells = rng.integers(-12, 12, (20, 2))
    for (ci, cj), lower in zip(cells, rng.integers(0, 2, 20)):
        u, v = (2 / 3, 1 / 3) if lower else (1 / 3, 2 / 3)
        x, y = (ci + u) * SPACING, (cj + v) * SPACING
        zz, nn = terrain.surface(np.array(x), np.array(y), SEED, AMP, SPACING, FLAT, xp=np)
        centre = np.array([x, y, float(zz)]) + (0.02 - 1e-4) * nn  # 0.1 mm into the ground
        ms = _hfield_model(sphere=centre)
        ds = mujoco.MjData(ms)
        mujoco.mj_forward(ms, ds)
        assert ds.ncon >= 1
        for c in ds.contact[:ds.ncon]:
            np.testing.assert_allclose(c.frame[:3], nn, atol=1e-6)
            assert c.dist == pytest.approx(-1e-4, abs=1e-6)


def test_heights_in_jax_and_numpy_and_their_distribution():
    i, j = np.meshgrid(np.arange(-60, 61), np.arange(-60, 61))
    h_np = terrain.heights(i, j, SEED, AMP, SPACING, FLAT, xp=np)
    h_jx = np.asarray(terrain.heights(jnp.asarray(i), jnp.asarray(j), SEED, AMP, SPACING, FLAT))
    np.testing.assert_array_equal(h_np, h_jx)
    patch = (np.abs(i) * SPACING <= FLAT) & (np.abs(j) * SPACING <= FLAT)
    assert np.all(h_np[patch] == 0.0) and np.all(np.abs(h_np) <= AMP)
    rest = h_np[~patch]
    assert np.mean(rest) == pytest.approx(0.0, abs=0.05 * AMP)
    assert np.std(rest) == pytest.approx(AMP / np.sqrt(3), rel=0.03)  # uniform in +-AMP
    # neighbours independent: correlation of adjacent points ~ 0
    assert abs(np.corrcoef(h_np[:, :-1][~patch[:, :-1]], h_np[:, 1:][~patch[:, :-1]])[0, 1]) \
        < 0.05
    other = terrain.heights(i, j, SEED + 1, AMP, SPACING, FLAT, xp=np)
    assert np.mean(np.abs(other - h_np)[~patch]) > 0.5 * AMP
    xs = np.array([0.1, -0.39, 0.3])  # inside the lattice points within FLAT (+-0.4)
    z, n = terrain.surface(xs, xs[::-1], SEED, AMP, SPACING, FLAT, xp=np)
    np.testing.assert_array_equal(z, 0.0)
    np.testing.assert_allclose(n, [[0, 0, 1]] * 3, atol=0)


# ------------------------------------------------------------------------------ the env on it
START_XY = (2.3, 0.7)
DROP_STEPS = 40  # 0.8 s of policy steps: landing on the bumps and settling


@pytest.fixture(scope="module")
def ground_env():
    """(config, env, jitted reset state, jitted step, jitted mjx.forward) of Go1's evaluation
    env with uneven ground and ramps on (each test sets the episode's ground in its info; a
    level ``gravity_dir`` is the model's own gravity, exactly: the slope-off env's physics).
    The tilt limit is 0.17 rad (9.7 deg; the drop onto the bumps tilts the base 3.6 deg at
    most): on the 15 deg ramp only a tilt test against the floor's normal keeps it alive."""
    import jax
    from mujoco import mjx

    from mcarl import api
    from mcarl.envs import JoystickEnv

    cfg = api.env_config_for("go1")
    cfg.terrain.amplitude = 0.05  # > 0: the foot floors (the episode's own draw replaced)
    cfg.terrain.slope = 20.0      # > 0: the turned gravity (the episode's own draw replaced)
    cfg.termination.max_tilt = 0.17
    env = JoystickEnv(cfg)
    # jitted: MJX run op by op compiles each primitive on its own (~40 s on 2 cores)
    return (cfg, env, jax.jit(env.reset)(jax.random.PRNGKey(0)), jax.jit(env.step),
            jax.jit(mjx.forward))


def test_env_feet_on_uneven_ground_match_mujoco_c_on_the_height_field(ground_env):
    """A Go1 holding its default pose (zero action) dropped 4 cm onto the bumps away from the
    start patch: the MJX env with the foot planes and MuJoCo C with the real height field
    (sim2sim.rough_terrain of the same lattice) land and settle alike; on the flat floor
    (the same env, the episode's amplitude 0) it does not; on the mirrored lattice
    (``terrain_flip`` -1) the mirrored robot moves as the mirror image."""
    from mcarl import sim2sim as s2s
    from mcarl import systems

    amp = 0.04
    cfg, env, state0, step, forward = ground_env
    level = jnp.array([0.0, 0.0, -1.0])  # no ramp
    qpos = state0.pipeline_state.qpos.at[0:2].set(jnp.array(START_XY)).at[2].add(0.04)
    # fresh geom positions, not the first step of an episode (whose feet are on the patch)
    data0 = forward(env.system(state0), state0.pipeline_state.replace(qpos=qpos))
    # the mirrored episode (terrain_flip -1): the robot's mirror image at (x, -y)
    from mcarl.envs import symmetry
    q_m = qpos.at[1].multiply(-1.0).at[4].multiply(-1.0).at[6].multiply(-1.0)
    q_m = q_m.at[7:].set(symmetry.mirror_joints(qpos[7:]))
    data0_m = forward(env.system(state0), state0.pipeline_state.replace(qpos=q_m))
    traj = {}
    for name, a, flip, d0 in (("rough", amp, 1.0, data0), ("flat", 0.0, 1.0, data0),
                              ("mirror", amp, -1.0, data0_m)):
        info = dict(state0.info, terrain_seed=jnp.uint32(SEED), terrain_amp=jnp.float32(a),
                    terrain_flip=jnp.float32(flip), step=jnp.int32(1), gravity_dir=level)
        state = state0.replace(pipeline_state=d0, info=info)
        qs = []
        for _ in range(DROP_STEPS):
            state = step(state, jnp.zeros(12))
            qs.append(np.asarray(state.pipeline_state.qpos))
        assert not bool(state.done)
        traj[name] = np.array(qs)
    def mujoco_c(edit):
        spec = mujoco.MjSpec.from_string(systems.to_mjcf("go1"))
        if edit is not None:
            edit(spec)
        m = spec.compile()
        m.opt.timestep = float(cfg.sim_dt)
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(qpos, np.float64)
        d.ctrl[:] = np.asarray(env.q_default)
        out = []
        for _ in range(DROP_STEPS):
            mujoco.mj_step(m, d, nstep=int(cfg.decimation))
            out.append(d.qpos.copy())
        return np.array(out)

    ref = mujoco_c(s2s.rough_terrain(amp, seed=SEED, half_size=HALF, spacing=SPACING,
                                     flat_half_width=FLAT))
    # the episode's amplitude 0: the flat floor, as MuJoCo C's plane
    np.testing.assert_allclose(traj["flat"][:, :3], mujoco_c(None)[:, :3], atol=4e-3)

    def tilt_deg(q):
        x, y = q[:, 4], q[:, 5]
        return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))

    err = np.abs(traj["rough"][:, :3] - ref[:, :3]).max()
    err_flat = np.abs(traj["flat"][:, :3] - ref[:, :3]).max()
    assert err < 4e-3, err  # base position, every policy step
    assert np.abs(tilt_deg(traj["rough"]) - tilt_deg(ref)).max() < 1.0
    assert np.abs(traj["rough"][:, 7:] - ref[:, 7:]).max() < 0.03  # joints (rad)
    assert err_flat > 3 * err and tilt_deg(ref)[-1] > 1.0, (err_flat, tilt_deg(ref)[-1])
    # on the mirrored ground the mirrored robot moves as the mirror image (to Go1's trunk
    # asymmetry: a 2 mm COM offset in y, tests/test_symmetry.py)
    mirrored = traj["mirror"][:, :3] * np.array([1.0, -1.0, 1.0])
    assert np.abs(mirrored - traj["rough"][:, :3]).max() < 4e-3
    assert np.abs(tilt_deg(traj["mirror"]) - tilt_deg(traj["rough"])).max() < 1.0
    # an episode's first step after a blown-up one: a reset rewrites qpos, not the geom
    # positions, which hold NaN; the foot planes must not take them on
    fg = np.asarray(env.foot_geoms)
    stale = state0.pipeline_state.replace(
        geom_xpos=state0.pipeline_state.geom_xpos.at[fg].set(jnp.nan))
    info = dict(state0.info, terrain_seed=jnp.uint32(SEED), terrain_amp=jnp.float32(amp),
                terrain_flip=jnp.float32(1.0), step=jnp.int32(0), gravity_dir=level)
    nxt = step(state0.replace(pipeline_state=stale, info=info), jnp.zeros(12))
    assert np.all(np.isfinite(np.asarray(nxt.pipeline_state.qpos)))
    assert float(nxt.metrics["nan_resets"]) == 0.0


def test_env_on_a_ramp_matches_mujoco_c_under_the_turned_gravity(ground_env):
    """An episode on a 15 deg ramp rising towards azimuth 2 rad (terrain.slope: gravity
    turned): the robot holding its default pose slides and settles as in MuJoCo C under the
    same gravity (sim2sim.slope's construction, which tests/test_sim2sim.py checks against a
    rotated floor), the state's gravity entries are the IMU's (R^T of the turned gravity), a
    robot standing on the ramp has not fallen (the tilt test reads the floor), and the
    episode's draws span the configured range."""
    import jax

    from mcarl import systems
    from mcarl.envs.joystick import ramp_gravity_direction
    from mcarl.envs.observations import STATE_LAYOUT

    from mcarl import sim2sim as s2s
    from mcarl.envs.joystick import _quat_to_mat

    cfg, env, state0, step, forward = ground_env
    # ascent towards +x (azimuth 0) is sim2sim.slope's ramp, which tests/test_sim2sim.py
    # checks against a rotated floor
    ramp = s2s.prepare_model("go1", model_edit=s2s.slope(15.0)).model.opt.gravity
    np.testing.assert_allclose(np.asarray(ramp_gravity_direction(jnp.float32(np.radians(15.0)),
                                                                 jnp.float32(0.0))),
                               ramp / np.linalg.norm(ramp), atol=1e-6)
    # the reset's gravity input: R^T of the episode's own turned gravity
    R0 = np.asarray(_quat_to_mat(state0.pipeline_state.qpos[3:7]))
    down0 = np.asarray(state0.info["gravity_dir"])
    assert down0[2] > -0.9999  # a ramp was drawn
    np.testing.assert_allclose(np.asarray(state0.obs["state"][STATE_LAYOUT["gravity"]]),
                               R0.T @ down0, atol=1e-6)
    angle, azimuth = np.radians(15.0), 2.0
    down = ramp_gravity_direction(jnp.float32(angle), jnp.float32(azimuth))
    np.testing.assert_allclose(np.asarray(down), [-np.sin(angle) * np.cos(azimuth),
                                                  -np.sin(angle) * np.sin(azimuth),
                                                  -np.cos(angle)], atol=1e-7)
    info = dict(state0.info, terrain_amp=jnp.float32(0.0), step=jnp.int32(1), gravity_dir=down)
    state = state0.replace(info=info)
    qs, gs = [], []
    for _ in range(DROP_STEPS):
        state = step(state, jnp.zeros(12))
        assert not bool(state.done)  # 15 deg from gravity, level on the floor: no tilt fall
        qs.append(np.asarray(state.pipeline_state.qpos))
        gs.append(np.asarray(state.obs["state"][STATE_LAYOUT["gravity"]]))
    qs = np.array(qs)
    m = systems.load_mj_model("go1")
    m.opt.timestep = float(cfg.sim_dt)
    m.opt.gravity[:] = np.linalg.norm(m.opt.gravity) * np.asarray(down, np.float64)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state0.pipeline_state.qpos, np.float64)
    d.ctrl[:] = np.asarray(env.q_default)
    ref = []
    for _ in range(DROP_STEPS):
        mujoco.mj_step(m, d, nstep=int(cfg.decimation))
        ref.append(d.qpos.copy())
    ref = np.array(ref)
    assert np.abs(ref[-1, :2] - ref[0, :2]).max() > 0.01  # it moves on the ramp
    np.testing.assert_allclose(qs[:, :3], ref[:, :3], atol=4e-3)
    assert np.abs(qs[:, 7:] - ref[:, 7:]).max() < 0.03  # joints (rad)
    # the IMU's gravity: R^T down of the base's orientation after each step
    for q, g in zip(qs[::8], gs[::8]):
        R = np.asarray(_quat_to_mat(jnp.asarray(q[3:7])))
        np.testing.assert_allclose(g, R.T @ np.asarray(down), atol=1e-5)
    # the episodes' own draws: ramp angles within [0, slope], ascents all round
    infos = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 256)).info
    tilt = np.degrees(np.arccos(-np.asarray(infos["gravity_dir"], np.float64)[:, 2]))
    assert tilt.min() >= 0.0 and tilt.max() <= 20.0 + 1e-4 and tilt.max() > 15.0
    g = np.asarray(infos["gravity_dir"])
    azi = np.arctan2(-g[:, 1], -g[:, 0])  # the direction of ascent
    assert np.histogram(azi, bins=4, range=(-np.pi, np.pi))[0].min() > 30


def test_foot_floors_at_rest_are_the_flat_floor():
    """to_mjcf(foot_floors=True) with the planes left at z = 0 (MuJoCo C) walks the same
    trajectory as the plain model under the same PD targets: each foot on its own plane is the
    flat floor."""
    from mcarl import systems

    out = []
    for ff in (False, True):
        m = systems.load_mj_model("go1", foot_floors=ff)
        d = mujoco.MjData(m)
        d.qpos[:] = m.key_qpos[0]
        rng = np.random.default_rng(0)
        qs = []
        for _ in range(100):
            d.ctrl[:] = m.key_qpos[0, 7:] + 0.3 * rng.standard_normal(12)
            mujoco.mj_step(m, d, nstep=4)
            qs.append(d.qpos.copy())
        out.append(np.array(qs))
        assert m.ngeom == systems.load_mj_model("go1").ngeom + 4 * ff
    np.testing.assert_allclose(out[1], out[0], atol=1e-9)
    assert np.ptp(out[0][:, 2]) > 0.01  # it moved
