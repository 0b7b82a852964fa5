"""The joystick env: layout, history, per-episode resampling, MuJoCo C ground truth, episode-end
metrics, determinism, NaN guard, jit + vmap without recompiles, set_commands, fixed mode.

One compiled batched reset/step (4 envs, 5-step episodes) is shared through module fixtures.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl import systems
from mcarl.envs import JoystickEnv, STATE_LAYOUT, default_config
from mcarl.envs.observations import PRIVILEGED_LAYOUT
from mcarl.envs import config as cfglib
from mcarl.systems import morphology

N = 4
EP_STEPS = 5
SEG_STEPS = 2  # command.resample_s: segments of 2, 2 and 1 steps in an episode


@pytest.fixture(scope="module")
def rand():
    cfg = default_config()
    cfg.episode_length_s = EP_STEPS * 0.02
    cfg.history_len = 4
    cfg.obs.add_noise = False
    cfg.command.resample_s = SEG_STEPS * 0.02
    env = JoystickEnv(cfg)
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    s0 = reset(jax.random.split(jax.random.PRNGKey(0), N))
    actions = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (3 * EP_STEPS, N, 12))
    traj = [s0]
    for a in actions:
        traj.append(step(traj[-1], a))
    return env, reset, step, traj, actions


def _env_i(tree, i):
    return jax.tree.map(lambda x: np.asarray(x[i]), tree)


def test_observation_sizes(rand):
    env, _, _, traj, _ = rand
    s = traj[0]
    for k, shape in env.observation_size.items():
        assert s.obs[k].shape == (N,) + tuple(shape), k
    assert env.observation_size["state"] == (45,)
    assert env.observation_size["privileged"] == (32,)
    assert env.observation_size["morph"] == (14,) and env.observation_size["ctrl"] == (8,)
    assert JoystickEnv.observation_size.fget  # property
    assert env.action_size == 12
    np.testing.assert_array_equal(s.obs["robot_id"], np.tile([1.0, 0, 0, 0], (N, 1)))
    for k, v in s.obs.items():
        assert np.all(np.isfinite(np.asarray(v))), k


def test_state_obs_layout_matches_physics(rand):
    env, _, _, traj, actions = rand
    s = traj[1]  # after one step
    for i in range(N):
        qpos = np.asarray(s.pipeline_state.qpos[i], np.float64)
        qvel = np.asarray(s.pipeline_state.qvel[i], np.float64)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, qpos[3:7])
        R = R.reshape(3, 3)
        o = np.asarray(s.obs["state"][i], np.float64)
        np.testing.assert_allclose(o[STATE_LAYOUT["gravity"]], R.T @ [0, 0, -1], atol=1e-5)
        np.testing.assert_allclose(o[STATE_LAYOUT["ang_vel"]], 0.25 * qvel[3:6], atol=1e-5)
        cmd = np.asarray(s.info["command"][i])
        np.testing.assert_allclose(o[STATE_LAYOUT["command"]], cmd * [2.0, 2.0, 0.25], atol=1e-6)
        q0 = np.asarray(systems.get_spec("go1").default_qpos())
        np.testing.assert_allclose(o[STATE_LAYOUT["dof_pos"]], qpos[7:19] - q0, atol=1e-5)
        np.testing.assert_allclose(o[STATE_LAYOUT["dof_vel"]], 0.05 * qvel[6:18], atol=1e-5)
        np.testing.assert_allclose(o[STATE_LAYOUT["last_action"]], actions[0][i], atol=1e-6)
        # the base velocity is not measured by a robot: only the teacher's privileged input has it
        p = np.asarray(s.obs["privileged"][i], np.float64)
        np.testing.assert_allclose(p[PRIVILEGED_LAYOUT["lin_vel"]], 2.0 * R.T @ qvel[0:3],
                                   atol=1e-5)


def test_history_shift(rand):
    _, _, _, traj, _ = rand
    h0 = np.asarray(traj[0].obs["history"])
    assert np.all(h0 == np.asarray(traj[0].obs["state"])[:, None])
    for t in (1, 2, 3):
        h, hp = np.asarray(traj[t].obs["history"]), np.asarray(traj[t - 1].obs["history"])
        np.testing.assert_array_equal(h[:, -1], np.asarray(traj[t].obs["state"]))
        np.testing.assert_array_equal(h[:, :-1], hp[:, 1:])


def _mj_model_of(env, info_i):
    """MuJoCo C model of one env: compiled from its vectors, then its env factors applied
    by hand in NumPy (factor semantics of mcarl/envs/factors.py)."""
    mj = systems.load_mj_model("go1", info_i["morph"].astype(np.float64),
                               info_i["ctrl"].astype(np.float64))
    f = info_i["factors"]
    for g in env.contact_param_geoms:
        mj.geom_friction[g, 0] = f["friction"]
        e = float(f["restitution"])
        mj.geom_solref[g, 1] = 1.0 if e <= 0 else -np.log(e) / np.sqrt(np.pi ** 2 + np.log(e) ** 2)
    mj.body_mass[env.trunk_body] += f["payload"]
    mj.body_ipos[env.trunk_body] += f["com_displacement"]
    mj.actuator_gainprm[list(env.actuators), 0] *= f["motor_strength"]
    mj.actuator_biasprm[list(env.actuators), 1] *= f["motor_strength"]
    mj.actuator_biasprm[list(env.actuators), 2] *= f["motor_strength"]
    s = float(f["contact_softness"])  # solimp (dmin, dmax, width): default -> menagerie's foot
    for g in env.contact_param_geoms:
        mj.geom_solimp[g, :3] = (1 - s) * np.array([0.9, 0.95, 0.001]) + s * np.array(
            [0.015, 1.0, 0.031])
    spec = systems.get_spec("go1")
    for name in ("damping", "frictionloss", "armature"):  # per joint type, the same on 4 legs
        getattr(mj, f"dof_{name}")[6:] = np.tile(np.asarray(getattr(spec, name)) * f[name], 4)
    return mj


def test_per_env_system_matches_mujoco_c(rand):
    env, _, _, traj, _ = rand
    s = traj[0]
    masses = np.asarray(s.info["sys"]["body_mass"])
    assert len({tuple(m.round(6)) for m in masses}) == N  # every env has its own System
    for i in range(2):
        info = _env_i(s.info, i)
        mj = _mj_model_of(env, info)
        sys_i = env.sysb.build(jax.tree.map(jnp.asarray, info["sys"]))
        for name in ("body_pos", "body_mass", "body_ipos", "body_inertia", "jnt_range",
                     "geom_size", "geom_pos", "geom_friction", "actuator_gainprm",
                     "actuator_biasprm", "actuator_forcerange", "dof_damping",
                     "dof_frictionloss", "dof_armature", "geom_solimp"):
            a, b = np.asarray(getattr(sys_i, name)), getattr(mj, name)
            if name == "jnt_range":  # brax writes (-inf, inf) for the free joint
                a, b = a[1:], b[1:]
            np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(np.asarray(sys_i.geom_solref), mj.geom_solref, rtol=1e-4)


def test_step_matches_mujoco_c(rand):
    """One policy step of env 0 against 4 mj_step of MuJoCo C on the same model and target."""
    env, _, _, traj, actions = rand
    s0, s1 = traj[0], traj[1]
    for i in range(N):
        if float(s1.done[i]):
            continue
        info = _env_i(s0.info, i)
        mj = _mj_model_of(env, info)
        d = mujoco.MjData(mj)
        d.qpos[:] = np.asarray(s0.pipeline_state.qpos[i])
        d.qvel[:] = np.asarray(s0.pipeline_state.qvel[i])
        ctrl = info["ctrl"]
        hip = np.array([ctrl[3], 1.0, 1.0] * 4)
        q0 = np.asarray(systems.get_spec("go1").default_qpos())
        target = q0 + ctrl[2] * hip * np.asarray(actions[0][i], np.float64)
        # action latency: the previous target (the default pose at an episode start) holds
        hold = int(round(float(info["factors"]["latency"]) / env.cfg.sim_dt))
        for k in range(4):
            d.ctrl[:] = q0 if k < hold else target
            mujoco.mj_step(mj, d)
        np.testing.assert_allclose(np.asarray(s1.pipeline_state.qpos[i]), d.qpos, atol=2e-3)
        np.testing.assert_allclose(np.asarray(s1.pipeline_state.ctrl[i]), d.ctrl, atol=1e-5)
        # the torque penalty reads the actuator force of the last substep
        tau = np.asarray(s1.pipeline_state.actuator_force[i])
        np.testing.assert_allclose(tau, d.actuator_force, atol=0.5)
        np.testing.assert_allclose(float(s1.metrics["torques"][i]),
                                   -1e-4 * 0.02 * np.sum(tau.astype(np.float64) ** 2), rtol=1e-4)


def test_episode_end_resamples_and_reports(rand):
    """Episode ends (new vectors, System, counters) and, with command.resample_s, command
    segments: at each segment's end info['resample'] = 1, a new command from the env's
    sampler, r_lin / r_ang = the segment's tracking sums over the full length it was to have
    (2, 2, then the 1 step the 5-step episode has left: fall-aware, an early fall scores low),
    episode_bin_id = the ended segment's bin; the sums restart with the next segment."""
    env, _, _, traj, _ = rand
    steps_done = np.zeros(N, int)
    seg_sum = np.zeros(N)
    seg_ends = 0
    for t in range(1, len(traj)):
        s, sp = traj[t], traj[t - 1]
        seg_sum += np.asarray(s.metrics["tracking_lin_vel"]) / (3.0 * 0.02)
        steps_done += 1
        for i in range(N):
            seg_start = (steps_done[i] - 1) // SEG_STEPS * SEG_STEPS
            planned = min(SEG_STEPS, EP_STEPS - seg_start)
            if not float(s.done[i]):
                assert float(s.info["first"][i]) == 0.0
                np.testing.assert_array_equal(s.info["morph"][i], sp.info["morph"][i])
                boundary = steps_done[i] % SEG_STEPS == 0
                assert float(s.info["resample"][i]) == float(boundary)
                if boundary:  # a segment ended mid-episode
                    seg_ends += 1
                    assert int(s.info["episode_bin_id"][i]) == int(sp.info["bin_id"][i])
                    assert not np.allclose(s.info["command"][i], sp.info["command"][i])
                    np.testing.assert_allclose(float(s.metrics["r_lin"][i]),
                                               seg_sum[i] / planned, rtol=1e-4)
                    assert 0.0 <= float(s.metrics["r_ang"][i]) <= 1.0
                    assert float(s.info["ep_sums"]["raw_lin"][i]) == 0.0
                    seg_sum[i] = 0.0
                else:
                    np.testing.assert_array_equal(s.info["command"][i], sp.info["command"][i])
                    assert float(s.metrics["r_lin"][i]) == 0.0
                continue
            # a new episode: first flag, fresh counters, new vectors and System
            assert float(s.info["first"][i]) == 1.0 and int(s.info["step"][i]) == 0
            assert float(s.info["resample"][i]) == 0.0
            assert not np.allclose(s.info["morph"][i], sp.info["morph"][i])
            assert not np.allclose(s.info["sys"]["body_pos"][i], sp.info["sys"]["body_pos"][i])
            assert int(s.info["episode_bin_id"][i]) == int(sp.info["bin_id"][i])
            n = float(s.metrics["episode_length"][i])
            assert n == steps_done[i]
            trunc, term = float(s.info["truncation"][i]), float(s.metrics["terminated"][i])
            assert trunc + term == 1.0  # a failure on the last step is a termination
            if n < EP_STEPS:
                assert term == 1.0
            # fall-aware: divided by the segment's full length, so an early fall scores low
            np.testing.assert_allclose(float(s.metrics["r_lin"][i]), seg_sum[i] / planned,
                                       rtol=1e-4)
            assert 0.0 <= float(s.metrics["r_ang"][i]) <= 1.0
            np.testing.assert_array_equal(np.asarray(s.obs["history"][i]),
                                          np.tile(np.asarray(s.obs["state"][i]), (4, 1)))
            steps_done[i] = 0
            seg_sum[i] = 0.0
    assert seg_ends > 0


def test_heading_and_drift_errors_integrate_the_physics_velocities(rand):
    """info['heading_error'] / ['drift_error'] are the clipped sums of (w_z - cmd_wz) dt and
    (v_xy - cmd_xy) dt over the episode so far, with the velocities read from the physics state
    (numpy reference); 0 at every episode start."""
    env, _, _, traj, _ = rand
    dt, clip = 0.02, float(env.cfg.rewards.heading_clip)
    acc, peak, drift = np.zeros(N), 0.0, np.zeros((N, 2))
    dclip = float(env.cfg.rewards.drift_clip)
    for t in range(1, len(traj)):
        s, sp = traj[t], traj[t - 1]
        peak = max(peak, float(np.max(np.abs(acc))))
        for i in range(N):
            if float(s.done[i]):  # the state is the new episode's; the metric the finished step's
                assert float(s.info["heading_error"][i]) == 0.0
                np.testing.assert_array_equal(s.info["drift_error"][i], 0.0)
                acc[i] = 0.0
                drift[i] = 0.0
                continue
            wz = float(np.asarray(s.pipeline_state.qvel[i, 5], np.float64))
            acc[i] = np.clip(acc[i] + (wz - float(sp.info["command"][i, 2])) * dt, -clip, clip)
            np.testing.assert_allclose(float(s.info["heading_error"][i]), acc[i], atol=1e-5)
            np.testing.assert_allclose(float(s.metrics["heading_error"][i]), abs(acc[i]),
                                       atol=1e-5)
            # drift: the body-frame base velocity (the rotated physics qvel)
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, np.asarray(s.pipeline_state.qpos[i, 3:7], np.float64))
            v = R.reshape(3, 3).T @ np.asarray(s.pipeline_state.qvel[i, 0:3], np.float64)
            drift[i] = np.clip(drift[i] + (v[:2] - np.asarray(sp.info["command"][i, :2])) * dt,
                               -dclip, dclip)
            np.testing.assert_allclose(np.asarray(s.info["drift_error"][i]), drift[i], atol=1e-5)
    assert peak > 1e-3  # random actions do turn the robots


def test_determinism(rand):
    _, reset, step, traj, actions = rand
    s = reset(jax.random.split(jax.random.PRNGKey(0), N))
    for a in actions[:6]:
        s = step(s, a)
    ref = traj[6]
    for x, y in zip(jax.tree.leaves(s), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    s2 = reset(jax.random.split(jax.random.PRNGKey(7), N))
    assert not np.allclose(s2.info["morph"], traj[0].info["morph"])


def test_nan_guard(rand):
    _, _, step, traj, actions = rand
    s = traj[1]
    bad_qvel = s.pipeline_state.qvel.at[1, 7].set(jnp.nan)
    s_bad = s.replace(pipeline_state=s.pipeline_state.replace(qvel=bad_qvel))
    out = step(s_bad, actions[1])
    ref = step(s, actions[1])
    assert float(out.done[1]) == 1.0 and float(out.metrics["nan_resets"][1]) == 1.0
    assert float(out.info["first"][1]) == 1.0 and float(out.info["truncation"][1]) == 0.0
    assert float(out.reward[1]) == 0.0
    for tree in (out.obs, out.metrics, out.info["ep_sums"]):
        for v in jax.tree.leaves(tree):
            assert np.all(np.isfinite(np.asarray(v)))
    assert np.all(np.isfinite(np.asarray(out.pipeline_state.qpos)))
    assert np.all(np.isfinite(np.asarray(out.pipeline_state.qvel)))
    # other envs unaffected
    for k in (0, 2, 3):
        np.testing.assert_array_equal(np.asarray(out.pipeline_state.qpos[k]),
                                      np.asarray(ref.pipeline_state.qpos[k]))
    assert float(ref.metrics["nan_resets"].sum()) == 0.0
    # and the reset env keeps running
    nxt = step(out, actions[2])
    assert np.all(np.isfinite(np.asarray(nxt.pipeline_state.qpos)))


def test_no_recompilation(rand):
    env, reset, step, traj, actions = rand
    n_step, n_reset = step._cache_size(), reset._cache_size()
    s = reset(jax.random.split(jax.random.PRNGKey(3), N))
    for a in actions[:4]:
        s = step(s, a)
    assert step._cache_size() == n_step == 1
    assert reset._cache_size() == n_reset == 1
    setc = jax.jit(jax.vmap(env.set_commands))
    cmds = jnp.ones((N, 3))
    s = setc(s, cmds, jnp.arange(N, dtype=jnp.int32), jnp.ones(N, bool))
    s = step(s, actions[4])
    s = setc(s, cmds, jnp.arange(N, dtype=jnp.int32), jnp.ones(N, bool))
    assert setc._cache_size() == 1 and step._cache_size() == 1


def test_set_commands(rand):
    env, _, step, traj, _ = rand
    setc = jax.jit(jax.vmap(env.set_commands))
    s = traj[EP_STEPS]  # some envs just started an episode (first = 1)
    first = np.asarray(s.info["first"]) > 0
    mask = jnp.array([True, False, True, True])
    cmd = jnp.array([[1.5, -0.2, 0.4]] * N)
    out = setc(s, cmd, jnp.full(N, 7, jnp.int32), mask)
    sl = STATE_LAYOUT["command"]
    for i in range(N):
        if bool(mask[i]):
            np.testing.assert_allclose(out.info["command"][i], cmd[i])
            assert int(out.info["bin_id"][i]) == 7
            np.testing.assert_allclose(out.obs["state"][i, sl], cmd[i] * np.array([2, 2, 0.25]))
            rows = slice(None) if first[i] else slice(-1, None)
            np.testing.assert_allclose(out.obs["history"][i, rows, sl],
                                       np.broadcast_to(cmd[i] * np.array([2, 2, 0.25]),
                                                       out.obs["history"][i, rows, sl].shape))
        else:
            for a, b in zip(jax.tree.leaves((out.obs, out.info)), jax.tree.leaves((s.obs, s.info))):
                np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)[i])
    assert first.any()


def test_fixed_mode_keeps_system():
    cfg = default_config()
    cfg.morph_mode = "fixed"
    cfg.robot = "go2"
    cfg.factors.randomize = False
    env = JoystickEnv(cfg)
    base = env.base_sys
    new_ep = jax.jit(jax.vmap(env._new_episode))
    for seed in (0, 1):
        _, obs, info = new_ep(jax.random.split(jax.random.PRNGKey(seed), 3))
        for name, v in info["sys"].items():
            ref = np.asarray(jax.tree_util.tree_leaves(base)[
                env.sysb._index[env.sysb.names.index(name)]])
            for i in range(3):
                np.testing.assert_allclose(np.asarray(v[i]), ref, rtol=1e-6, err_msg=name)
        m, c = morphology.robot_vectors("go2")
        r = morphology.ranges("paper")
        np.testing.assert_allclose(obs["morph"][0], morphology.normalise(m, r.morph_low,
                                                                         r.morph_high), atol=1e-5)
        np.testing.assert_allclose(obs["ctrl"][1], morphology.normalise(c, r.ctrl_low,
                                                                        r.ctrl_high), atol=1e-5)
        np.testing.assert_array_equal(obs["robot_id"][2], np.eye(4)[cfglib.ROBOTS.index("go2")])
    # the per-env leaves are only the factor fields in fixed mode
    assert set(env.sysb.names) == {"geom_friction", "geom_solref", "body_mass", "body_ipos",
                                   "actuator_gainprm", "actuator_biasprm", "dof_damping",
                                   "dof_frictionloss", "dof_armature", "geom_solimp",
                                   "body_inertia"}


def test_batch_step_equals_vmapped_step(rand):
    """batch_step (compacted resets; every branch: none / some / all envs done) == vmap(step)."""
    env, _, step, traj, actions = rand
    bstep = jax.jit(env.batch_step)
    seen = set()
    for t in range(len(actions)):
        s = traj[t]
        # force the "some done" and "all done" branches by pushing envs to their last step
        if t in (1, 2):
            last = jnp.full(N, EP_STEPS - 1, jnp.int32)
            last = last if t == 2 else jnp.where(jnp.arange(N) == 0, last, s.info["step"])
            s = s.replace(info=dict(s.info, step=last))
        ref = step(s, actions[t])
        out = bstep(s, actions[t])
        seen.add(int(np.asarray(ref.done).sum()))
        for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(ref)):
            np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64),
                                       rtol=1e-5, atol=1e-6)
    assert 0 in seen and N in seen and (seen - {0, N})
    assert bstep._cache_size() == 1


def test_gait_clock_and_feet_phase():
    """gait.frequency > 0: obs['clock'] = sin(2 pi (phi + offset_i)), phi advancing f * dt per
    step; foot heights of a standing robot are ~0, so feet_phase = 1 without a command and
    exp(-2 h^2 / sigma) with the diagonal pair mid-swing (checked against MuJoCo C's foot
    positions)."""
    cfg = default_config()
    cfg.morph_mode = "fixed"
    cfg.factors.randomize = False
    cfg.obs.add_noise = False
    cfg.gait.frequency = 2.5
    cfg.rewards.scales.feet_phase = 1.0
    env = JoystickEnv(cfg)
    assert env.observation_size["clock"] == (4,)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    setc = jax.jit(env.set_commands)
    s = reset(jax.random.PRNGKey(0))
    s = setc(s, jnp.zeros(3), jnp.int32(0), True)
    offs = np.asarray(cfg.gait.offsets)
    for t in range(1, 11):
        s = step(s, jnp.zeros(12))
        phi = (t * 2.5 * env.dt) % 1.0
        np.testing.assert_allclose(float(s.info["gait_phase"]), phi, atol=1e-5)
        np.testing.assert_allclose(s.obs["clock"], np.sin(2 * np.pi * ((phi + offs) % 1.0)),
                                   atol=1e-5)
    # standing, no command: targets 0 and feet on the floor -> term ~1 (metric = scale dt term)
    np.testing.assert_allclose(float(s.metrics["feet_phase"]) / env.dt, 1.0, atol=0.02)
    # foot heights vs MuJoCo C at this state
    mj = env.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = np.asarray(s.pipeline_state.qpos)
    mujoco.mj_forward(mj, d)
    z_c = np.array([d.geom_xpos[g, 2] - mj.geom_size[g, 0] for g in env.foot_geoms])
    assert np.all(np.abs(z_c) < 0.01), z_c
    # a forward command at phi = 0.75: FR and RL (offset 0) mid-swing, target h each
    s = s.replace(info=dict(s.info, gait_phase=jnp.float32(0.75)))
    s = setc(s, jnp.array([1.0, 0.0, 0.0]), jnp.int32(0), True)
    s2 = step(s, jnp.zeros(12))
    h, sig = cfg.gait.swing_height, cfg.gait.sigma
    want = np.exp(-(np.sum(np.square(z_c - np.array([h, 0.0, 0.0, h])))) / sig)
    np.testing.assert_allclose(float(s2.metrics["feet_phase"]) / env.dt, want, rtol=0.1)


def test_stand_still_episodes():
    """command.zero_prob: that fraction of episodes gets command 0 and bin id -1 (STAND_BIN),
    and a curriculum's set_commands leaves them standing; evaluation configs switch it off."""
    from mcarl import api
    from mcarl.envs.joystick import STAND_BIN

    cfg = default_config()
    cfg.history_len = 4
    cfg.morph_mode = "fixed"  # no morphology edit in the reset: a cheaper compile
    cfg.command.zero_prob = 0.5
    env = JoystickEnv(cfg)
    n = 64
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), n))
    stand = np.asarray(s.info["bin_id"]) == STAND_BIN
    assert 0.25 < stand.mean() < 0.75
    cmd = np.asarray(s.info["command"])
    np.testing.assert_array_equal(cmd[stand], 0.0)
    assert np.all(np.abs(cmd[~stand]).sum(-1) > 0) and np.all(np.asarray(s.info["bin_id"])[~stand] >= 0)
    new = jnp.tile(jnp.array([0.7, 0.0, 0.2]), (n, 1))
    s2 = jax.jit(jax.vmap(env.set_commands))(s, new, jnp.full((n,), 5, jnp.int32),
                                              jnp.ones((n,), bool))
    cmd2, bin2 = np.asarray(s2.info["command"]), np.asarray(s2.info["bin_id"])
    np.testing.assert_array_equal(cmd2[stand], 0.0)
    np.testing.assert_array_equal(bin2[stand], STAND_BIN)
    np.testing.assert_allclose(cmd2[~stand], np.tile([0.7, 0.0, 0.2], ((~stand).sum(), 1)))
    assert np.all(bin2[~stand] == 5)
    # the state observation carries the command actually in force
    sl = STATE_LAYOUT["command"]
    np.testing.assert_array_equal(np.asarray(s2.obs["state"])[stand][:, sl], 0.0)
    assert api.env_config_for("go1", cfg).command.zero_prob == 0.0


def test_model_analysis_disk_cache(tmp_path, monkeypatch):
    """The per-model analysis (per-env System leaves, foot-contact layout) is kept on disk
    (mcarl/_diskcache.py): a new process -- here an emptied in-process memo -- reads the entry
    instead of tracing mjx.step again and gets exactly what the analysis computed; another
    model is another key; a malformed entry is computed again; MCARL_CACHE_DIR=0 writes nothing."""
    import glob
    import json

    from mcarl import _diskcache
    from mcarl.envs import joystick

    monkeypatch.setenv("MCARL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(joystick, "_MODEL_ANALYSIS", {})
    cfg = default_config()
    cfg.morph_mode = "fixed"  # no morphology edit to trace: the cheaper analysis
    fresh = JoystickEnv(cfg)
    entries = glob.glob(str(tmp_path / "model-analysis" / "*.json"))
    assert len(entries) == 1
    computed = (fresh.sysb.names, fresh.foot_layout)

    calls = []

    def counted(self, base, data0):
        calls.append(1)
        return computed[0], computed[1]

    monkeypatch.setattr(JoystickEnv, "_analyse_model", counted)
    monkeypatch.setattr(joystick, "_MODEL_ANALYSIS", {})
    again = JoystickEnv(cfg)
    assert not calls  # read from disk
    assert (again.sysb.names, again.foot_layout) == computed
    assert all(type(x) is int for c in again.foot_layout for x in c[:3])
    # a malformed entry: computed again and rewritten
    with open(entries[0], "w") as f:
        json.dump({"per_env": 3}, f)
    monkeypatch.setattr(joystick, "_MODEL_ANALYSIS", {})
    JoystickEnv(cfg)
    assert len(calls) == 1
    with open(entries[0]) as f:
        assert json.load(f)["per_env"] == list(computed[0])
    # another model (full-body collisions): another key
    monkeypatch.setattr(joystick, "_MODEL_ANALYSIS", {})
    cfg2 = default_config()
    cfg2.morph_mode = "fixed"
    cfg2.collisions = "all"
    JoystickEnv(cfg2)
    assert len(calls) == 2 and len(glob.glob(str(tmp_path / "model-analysis" / "*.json"))) == 2
    # cache off: nothing read or written
    monkeypatch.setenv("MCARL_CACHE_DIR", "0")
    monkeypatch.setattr(joystick, "_MODEL_ANALYSIS", {})
    JoystickEnv(cfg)
    assert len(calls) == 3 and _diskcache.cache_dir() is None
