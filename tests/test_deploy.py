"""Deploy bundles (mcarl/export.py) and the NumPy controller (mcarl/deploy.py), checked against
the JAX deployment path (sim2sim's observation functions and ``Policy.apply``) and MuJoCo C.

The policy is the shared tiny training run (tests/test_api.py: ``tiny_workdir``)."""
import json
import os
import shutil
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from mcarl import api, deploy, export, sim2sim, systems

from test_api import tiny_workdir  # noqa: E402  (shared 3-iteration training run)
from test_sim2sim import _filtered  # noqa: E402  (the policy with env.action_filter set)

# three open curriculum cells (vx, vy, wz): their union is not their bounding box
CELLS = dict(cell_centers=[[0.15, 0.0, 0.0], [0.45, 0.0, 0.0], [0.45, 0.0, 0.25]],
             cell_width=[0.3, 0.2, 0.5])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    policy = api.load_policy(tiny_workdir())
    out = str(tmp_path_factory.mktemp("deploy") / "go2")
    man = export.export_policy(policy, "go2", out, commands_trained=CELLS,
                               source=dict(run="tiny"))
    return policy, out, man


def _spec_scale(robot):
    """Per-joint action scale from the robot's spec: action_scale, x hip_scale on the hips."""
    spec = systems.get_spec(robot)
    return np.array([spec.action_scale * (spec.hip_scale if k % 3 == 0 else 1.0)
                     for k in range(12)])


def _sensors(mm, d):
    """What a robot's IMU and encoders give, read from MuJoCo: (gyro, quat, q, qd)."""
    fq, fd = mm.free_qpos, mm.free_dof
    return (d.qvel[fd + 3:fd + 6].copy(), d.qpos[fq + 3:fq + 7].copy(),
            mm.signs * (d.qpos[mm.qpos_adr] - mm.offsets), mm.signs * d.qvel[mm.dof_adr])


def _start(mm, b, io):
    """A closed loop's start: (MjData standing at the model's pose, the controller's carry
    after ``reset``, the JAX path's empty history and clock phase)."""
    d = mujoco.MjData(mm.model)
    d.qpos[:] = mm.standing_qpos
    mujoco.mj_forward(mm.model, d)
    return (d, deploy.reset(b), np.zeros((1, io.history_len, io.state_size), np.float32),
            np.zeros(1, np.float32))


def test_closed_loop_in_mujoco_c_matches_the_jax_path(exported):
    """The NumPy controller drives the project's Go2 in MuJoCo C for 1.5 s per command; at
    every step the JAX deployment path (sim2sim's jitted observation + Policy.apply, with its
    own history, clock and last action) gets the same sensor readings: the actions agree to
    float32 round-off, so do the PD targets against the spec's default pose and action scales,
    and the controller's gravity input is MuJoCo's R^T (0, 0, -1)."""
    policy, out, _ = exported
    b = deploy.load(out)
    mm = sim2sim.prepare_model("go2")
    io = sim2sim._PolicyIO(policy)
    fixed = {k: v[None] for k, v in sim2sim.initial_obs(policy, mm).items()
             if k in ("morph", "ctrl", "robot_id")}
    n_sub = mm.substeps(b.dt)
    scale = _spec_scale("go2")
    worst = worst_target = 0.0
    for cmd in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.5)):
        d, s, hist, phase = _start(mm, b, io)
        last = np.zeros((1, 12), np.float32)
        for t in range(75):
            gyro, quat, q, qd = _sensors(mm, d)
            grav = deploy.projected_gravity(quat)
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, quat / np.linalg.norm(quat))  # (d.xmat is a step old)
            np.testing.assert_allclose(grav, -R.reshape(3, 3)[2], atol=1e-12)
            s, a, q_target = deploy.step(b, s, gyro, grav, q, qd, cmd)
            raw = dict(w_base=gyro[None].astype(np.float32), gravity=grav[None].astype(np.float32),
                       command=np.asarray([cmd], np.float32),
                       q_rel=q[None].astype(np.float32) - mm.q_default.astype(np.float32),
                       qdot=qd[None].astype(np.float32), last_action=last)
            obs, ref = io.fn(policy, raw, hist, t == 0, phase, fixed,
                             np.zeros((1, io.state_size), np.float32))
            ref = np.clip(np.asarray(ref)[0], -io.clip_actions, io.clip_actions)
            worst = max(worst, float(np.max(np.abs(a - ref))))
            worst_target = max(worst_target, float(np.max(np.abs(
                q_target - (mm.q_default + scale * ref)))))
            hist, last = np.asarray(obs["history"]), ref[None].astype(np.float32)
            phase = np.mod(phase + np.float32(io.gait_frequency * io.dt), np.float32(1.0))
            d.ctrl[mm.actuators] = mm.signs * q_target.astype(np.float64) + mm.offsets
            mujoco.mj_step(mm.model, d, nstep=n_sub)
    assert worst < 1e-5 and worst_target < 1e-5, (worst, worst_target)


def test_pd_torque_is_mujocos_actuator_force(exported):
    """``pd_torque`` against the PD actuators MuJoCo C applies (the export's model), on random
    states with errors large enough to hit the torque limits."""
    _, out, _ = exported
    b = deploy.load(out)
    mm = sim2sim.prepare_model("go2")
    d = mujoco.MjData(mm.model)
    rng = np.random.default_rng(0)
    clipped = 0
    for _ in range(20):
        d.qpos[:] = mm.standing_qpos
        d.qpos[mm.qpos_adr] += rng.uniform(-0.3, 0.3, 12)
        d.qvel[mm.dof_adr] = rng.uniform(-10, 10, 12)
        q_target = b.q_default + rng.uniform(-1.5, 1.5, 12)
        d.ctrl[mm.actuators] = q_target
        mujoco.mj_forward(mm.model, d)
        _, _, q, qd = _sensors(mm, d)
        tau = deploy.pd_torque(b, q, qd, q_target)
        np.testing.assert_allclose(tau, d.actuator_force[mm.actuators], rtol=1e-9, atol=1e-9)
        clipped += int(np.sum(np.isclose(np.abs(tau), b.manifest["control"][
            "torque_limits_per_joint"])))
    assert clipped > 0  # the limits were exercised


def test_manifest_is_the_robots_spec_and_the_check_passed(exported):
    policy, out, man = exported
    assert sorted(os.listdir(out)) == ["check.npz", "controller.py", "policy.json",
                                       "weights.npz"]
    assert not [p for p in os.listdir(os.path.dirname(out)) if p.startswith(".")]
    assert os.stat(out).st_mode & 0o055  # a plain directory, not mkdtemp's 0700
    with open(os.path.join(out, "policy.json")) as f:
        assert json.load(f) == man
    spec = systems.get_spec("go2")
    assert [j["name"] for j in man["joints"]] == list(sim2sim.LEG_JOINTS)
    np.testing.assert_allclose([j["q_default"] for j in man["joints"]], spec.default_qpos())
    c = man["control"]
    assert (c["kp"], c["kd"], c["motor_strength"]) == (spec.kp, spec.kd, spec.motor_strength)
    assert c["torque_limits_per_joint"] == [float(x) for x in spec.torque_limits] * 4
    np.testing.assert_allclose([j["action_scale"] for j in man["joints"]], _spec_scale("go2"),
                               rtol=1e-6)
    assert [j["lower"] for j in man["joints"][:3]] == [spec.hip_range[0], spec.thigh_range[0],
                                                       spec.calf_range[0]]
    cfg = policy.config.env
    assert man["observation"]["history_len"] == cfg.history_len
    assert man["dt"] == pytest.approx(cfg.sim_dt * cfg.decimation)
    assert man["training"]["latency_s"] == list(cfg.factors.latency)
    tr = man["commands_trained"]
    assert tr["cell_centers"] == CELLS["cell_centers"]
    np.testing.assert_allclose(tr["low"], [0.0, -0.1, -0.25])
    np.testing.assert_allclose(tr["high"], [0.6, 0.1, 0.5])
    assert man["check"]["ok"] and man["check"]["steps"] == 4 * 100
    assert man["check"]["max_abs_error"] < 1e-5
    assert man["source"] == dict(run="tiny", checkpoint_step=policy.step)
    import mcarl
    assert mcarl.export_policy is export.export_policy
    b = deploy.load(out)
    np.testing.assert_allclose(deploy.clamp_command(b, [3.0, -1.0, 0.5]), [0.6, -0.1, 0.5])
    # inside the bounding box but in no open cell: moved to the nearest cell
    np.testing.assert_allclose(deploy.clamp_command(b, [0.1, 0.0, 0.5]), [0.3, 0.0, 0.5])
    np.testing.assert_allclose(deploy.clamp_command(b, [0.2, 0.05, 0.1]), [0.2, 0.05, 0.1])


def _run_without_jax(bundle_dir):
    """``controller.py --check`` from the bundle, with jax, mujoco and mcarl unimportable."""
    code = ("import sys, runpy; sys.modules.update(jax=None, mujoco=None, mcarl=None); "
            f"sys.argv = ['controller.py', '--check', {bundle_dir!r}]; "
            f"runpy.run_path({os.path.join(bundle_dir, 'controller.py')!r}, "
            "run_name='__main__')")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=bundle_dir, timeout=120)


def test_bundle_checks_itself_with_numpy_only_and_catches_a_changed_weight(exported, tmp_path):
    _, out, _ = exported
    r = _run_without_jax(out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert ": ok" in r.stdout
    bad = str(tmp_path / "bad")
    shutil.copytree(out, bad)
    with np.load(os.path.join(bad, "weights.npz")) as w:
        arrays = dict(w)
    last = max(int(k.split("/")[1]) for k in arrays if k.startswith("actor/"))
    arrays[f"actor/{last}/bias"] = arrays[f"actor/{last}/bias"] + np.float32(1e-3)
    np.savez(os.path.join(bad, "weights.npz"), **arrays)
    r = _run_without_jax(bad)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAILED" in r.stdout


def test_check_catches_a_wrong_action_scale_and_bad_records(exported, tmp_path):
    """``check`` compares the PD targets too (a bundle whose hip scale is lost fails), and a
    record with NaNs or no steps is a failure, not a pass."""
    _, out, _ = exported
    assert deploy.check(out)["ok"]
    wrong = tmp_path / "scale"
    shutil.copytree(out, wrong)
    man = json.loads((wrong / "policy.json").read_text())
    man["control"]["action_scale_per_joint"] = [0.5] * 12
    (wrong / "policy.json").write_text(json.dumps(man))
    assert not deploy.check(str(wrong))["ok"]
    for name, edit in (("nan", lambda r: r["action"].__setitem__((0, 0, 0), np.nan)),
                       ("empty", lambda r: r.update({k: v[:, :0] for k, v in r.items()}))):
        d = tmp_path / name
        shutil.copytree(out, d)
        with np.load(d / "check.npz") as c:
            rec = dict(c)
        edit(rec)
        np.savez(d / "check.npz", **rec)
        if name == "nan":
            assert not deploy.check(str(d))["ok"]
        else:
            with pytest.raises(ValueError, match="at least one step"):
                deploy.check(str(d))


def test_a_normalised_clock_is_exported(exported, tmp_path):
    """A policy whose normaliser has statistics for the gait clock (``normalize_keys`` with
    "clock"): the JAX path normalises it, so must the controller (export's check)."""
    policy, _, _ = exported
    n = policy.normalizer
    k = len(policy.config.env.gait.offsets)
    clocked = policy.replace(normalizer=n.replace(
        mean=dict(n.mean, clock=np.full(k, 0.2, np.float32)),
        var=dict(n.var, clock=np.full(k, 0.3, np.float32))))
    man = export.export_policy(clocked, "go2", str(tmp_path / "c"), check_seconds=0.4)
    assert "clock" in man["observation"]["normalized_parts"] and man["check"]["ok"]


def test_bad_input(exported, tmp_path):
    policy, out, _ = exported
    with pytest.raises(ValueError, match=r"robot 'spot': allowed values are \("):
        export.export_policy(policy, "spot", str(tmp_path / "x"))
    with pytest.raises(ValueError, match="exists"):
        export.export_policy(policy, "go2", out)
    other = tmp_path / "notes"
    other.mkdir()
    (other / "a.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a deploy bundle"):
        export.export_policy(policy, "go2", str(other), overwrite=True)
    assert (other / "a.txt").read_text() == "mine"
    teacher = api.load_policy(tiny_workdir(), policy_path="teacher")
    with pytest.raises(ValueError, match="'student' path"):
        export.export_policy(teacher, "go2", str(tmp_path / "t"))
    for bad in (dict(low=[0, 0, 0], high=[1, 0, 0]),
                dict(cell_centers=[[0.1, 0.0, np.nan]], cell_width=[0.3, 0.2, 0.5])):
        with pytest.raises(ValueError, match="commands_trained"):
            export.export_policy(policy, "go2", str(tmp_path / "y"), commands_trained=bad)
    with pytest.raises(ValueError, match="check_seconds"):
        export.export_policy(policy, "go2", str(tmp_path / "y"), check_seconds=float("nan"))
    with pytest.raises(ValueError, match="check_commands"):
        export.export_policy(policy, "go2", str(tmp_path / "y"), check_commands=[(1.0, 0.0)])
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        export.export_policy(policy, "go2", str(a_file), overwrite=True)
    assert not (tmp_path / "y").exists()
    b = deploy.load(out)
    s = deploy.reset(b)
    z3, z12 = np.zeros(3), np.zeros(12)
    with pytest.raises(ValueError, match=r"q must have shape \(12,\)"):
        deploy.step(b, s, z3, [0, 0, -1], np.zeros(11), z12, z3)
    with pytest.raises(ValueError, match="gyro is not finite"):
        deploy.step(b, s, [np.nan, 0, 0], [0, 0, -1], z12, z12, z3)
    with pytest.raises(ValueError, match="no policy.json"):
        deploy.load(str(tmp_path))
    with pytest.raises(ValueError, match="command must be 3 finite numbers"):
        deploy.clamp_command(b, [1.0, 0.0])
    moved = tmp_path / "old_format"
    shutil.copytree(out, moved)
    man = json.loads((moved / "policy.json").read_text())
    del man["control"]["kp"]
    (moved / "policy.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="the manifest lacks 'kp'"):
        deploy.load(str(moved))
    man["format"] = "mcarl-deploy/0"
    (moved / "policy.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="format 'mcarl-deploy/0'"):
        deploy.load(str(moved))


def test_overwrite_replaces_a_bundle(exported, tmp_path):
    policy, out, _ = exported
    dst = str(tmp_path / "b")
    shutil.copytree(out, dst)
    man = export.export_policy(policy, "a1", dst, overwrite=True)
    assert man["robot"] == "a1" and deploy.load(dst).manifest["robot"] == "a1"
    assert man["commands_trained"] is None
    assert sorted(os.listdir(tmp_path)) == ["b"]  # no temporary left behind
    np.testing.assert_allclose(deploy.clamp_command(deploy.load(dst), [9.0, 0, 0]), [9.0, 0, 0])


_S2S = dict(commands=((0.0, 0.0, 0.0), (0.6, 0.0, 0.3)), num_envs=2, seconds=1.0,
            settle_seconds=0.5, record=True)


def test_sim2sim_runs_the_bundle_as_the_jax_policy(exported):
    """``sim2sim`` on a bundle directory: its own controller.py, weights, scales and default
    pose drive the project's Go2 in MuJoCo C; with the same initial states, 10 ms latency and
    the same sensor-noise draws (mapped back from observation units to the sensors' units) the
    trajectories are the JAX deployment path's to float32 round-off; the bundle's robot,
    gains and vectors build the model."""
    policy, out, man = exported
    kw = dict(_S2S, latency=0.01, obs_noise=1.0)
    ref = sim2sim.sim2sim(policy, "go2", **kw)
    res = sim2sim.sim2sim(out, **kw)
    assert res.robot == "go2" and res.settings["bundle"] == os.path.abspath(out)
    assert res.settings["policy_step"] == man["source"]["checkpoint_step"] == policy.step
    assert np.abs(res.qpos - ref.qpos).max() < 1e-4
    assert np.abs(res.qpos[-1] - res.qpos[0]).max() > 1e-2  # it moved: not a vacuous match
    for a, b in zip(ref.commands, res.commands):
        assert abs(a.speed_mean - b.speed_mean) < 1e-3 and a.fall_rate == b.fall_rate
    bp = sim2sim.load_bundle(out)
    np.testing.assert_allclose(bp.ctrl, sim2sim.prepare_model("go2").ctrl)
    assert res.settings["joint_noise"] == policy.config.env.init.joint_noise


def _explode(spec):
    for a in spec.actuators:
        a.gainprm[0] = 1e9
        a.biasprm[1] = -1e9
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _edit_manifest(out, dst, edit):
    shutil.copytree(out, dst)
    man = json.loads((dst / "policy.json").read_text())
    edit(man)
    (dst / "policy.json").write_text(json.dumps(man))
    return str(dst)


def _edit_weights(out, dst, edit):
    shutil.copytree(out, dst)
    with np.load(dst / "weights.npz") as w:
        arrays = dict(w)
    edit(arrays)
    np.savez(dst / "weights.npz", **arrays)
    return str(dst)


def test_sim2sim_of_a_bundle_uses_its_own_files_and_reports_divergence_as_a_fall(
        exported, tmp_path):
    """An edited bundle (hip scale changed in policy.json) walks differently from the
    exported one, and its manifest's initial joint noise is the one used: what sim2sim runs is
    the bundle, not the run it came from. A model that blows up is a fall (diverged)."""
    _, out, _ = exported
    base = sim2sim.sim2sim(out, **_S2S)

    def hips_x2(man):
        sc = man["control"]["action_scale_per_joint"]
        man["control"]["action_scale_per_joint"] = [2.0 * v if k % 3 == 0 else v
                                                    for k, v in enumerate(sc)]
        man["training"]["init_joint_noise"] = 0.02
    edited = sim2sim.sim2sim(_edit_manifest(out, tmp_path / "edited", hips_x2), **_S2S)
    assert np.abs(edited.qpos - base.qpos).max() > 1e-3
    assert edited.settings["joint_noise"] == 0.02 != base.settings["joint_noise"]
    res = sim2sim.sim2sim(out, **dict(_S2S, record=False), model_edit=_explode)
    assert all(c.fall_rate == 1.0 and c.fall_causes == {"diverged": 2} for c in res.commands)


def test_sim2sim_bundle_bad_input(exported, tmp_path):
    import importlib.util

    _, out, _ = exported
    with pytest.raises(ValueError, match=r"robot: 'go1', but the bundle .* is 'go2'"):
        sim2sim.sim2sim(out, "go1", **_S2S)
    with pytest.raises(ValueError, match=r"models \['go1'\] are not 'go2''s"):
        sim2sim.evaluate(sim2sim.load_bundle(out), [sim2sim.prepare_model("go1")])
    with pytest.raises(ValueError, match="no controller.py"):
        sim2sim.load_bundle(str(tmp_path))
    with pytest.raises(ValueError, match="policy.json lacks 'vectors'"):
        sim2sim.load_bundle(_edit_manifest(out, tmp_path / "old", lambda m: m.pop("vectors")))
    with pytest.raises(ValueError, match="policy.json lacks 'dof_vel_rad_s'"):
        sim2sim.load_bundle(_edit_manifest(
            out, tmp_path / "old2",
            lambda m: m["training"]["sensor_noise_half_width"].pop("dof_vel_rad_s")))
    quiet = _edit_manifest(out, tmp_path / "quiet", lambda m: m["training"].update(
        sensor_noise_half_width={k: 0.0 for k in m["training"]["sensor_noise_half_width"]}))
    with pytest.raises(ValueError, match="obs_noise: the bundle's training had no sensor noise"):
        sim2sim.sim2sim(quiet, obs_noise=1.0, **_S2S)

    def cut_row(w):
        w["actor/0/kernel"] = w["actor/0/kernel"][1:]

    def nan_bias(w):
        last = max(int(k.split("/")[1]) for k in w if k.startswith("actor/"))
        w[f"actor/{last}/bias"] = np.full_like(w[f"actor/{last}/bias"], np.nan)
    for name, edit, msg in (("shape", cut_row, "ValueError: matmul"),
                            ("nan", nan_bias, "action is not finite")):
        with pytest.raises(ValueError, match=f"fails on a standing reading .*{msg}"):
            sim2sim.load_bundle(_edit_weights(out, tmp_path / name, edit))
    with pytest.raises(ValueError, match="policy must be a mcarl Policy"):
        sim2sim.trace(sim2sim.load_bundle(out), sim2sim.prepare_model("go2"))
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench",
                        "robustness.py")
    spec = importlib.util.spec_from_file_location("bench_robustness_cli", path)
    rb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rb)
    for argv in (["--bundle", out, "--robots", "go1"], ["--bundle", out, "--train_seed", "1"],
                 ["--bundle", out, "--run", out]):
        with pytest.raises(SystemExit):
            rb.main(argv + ["--cells", "nominal", "--out", str(tmp_path / "grid")])
    assert not (tmp_path / "grid").exists()


def test_onnx_graph_is_the_bundles_policy_and_a_wrong_graph_is_refused(exported, tmp_path,
                                                                       monkeypatch):
    """``deploy_onnx.write``: policy.onnx in ONNX Runtime reproduces the JAX policy's recorded
    actions and PD targets on the bundle's 400 check steps (one batch), the manifest records it
    and the CLI checks it; a graph with one weight changed fails the check, ``write`` leaves no
    graph that fails, and a bundle without a graph is named."""
    onnx = pytest.importorskip("onnx")  # the test extra installs it; users need the onnx extra
    from onnx import numpy_helper

    from mcarl import deploy_onnx

    _, out, man = exported
    b = str(tmp_path / "b")
    shutil.copytree(out, b)
    with pytest.raises(ValueError, match="no policy.onnx"):
        deploy_onnx.check(b)
    rec = deploy_onnx.write(b)
    assert rec["inputs"] == ["state", "history", "clock"] and rec["outputs"] == ["action",
                                                                                 "q_target"]
    assert rec["check"]["steps"] == 400 and rec["check"]["max_abs_error"] < 1e-5
    with open(os.path.join(b, "policy.json")) as f:
        got = json.load(f)
    assert got["onnx"] == rec and {k: v for k, v in got.items() if k != "onnx"} == man
    assert sorted(os.listdir(b)) == ["check.npz", "controller.py", "policy.json",
                                     "policy.onnx", "weights.npz"]
    p = subprocess.run([sys.executable, "-m", "mcarl.deploy_onnx", "--check", b],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and ": ok" in p.stdout, p.stdout + p.stderr

    # one actor weight changed in the graph: the check fails
    model = onnx.load(os.path.join(b, "policy.onnx"))
    init = next(t for t in model.graph.initializer if t.name.startswith("actor0_W"))
    w = numpy_helper.to_array(init).copy()
    w[0, 0] += 0.5
    init.CopyFrom(numpy_helper.from_array(w, init.name))
    onnx.save(model, os.path.join(b, "policy.onnx"))
    bad = deploy_onnx.check(b)
    assert not bad["ok"] and bad["max_abs_error"] > 1e-3

    # write() refuses a graph that fails its check and keeps the graph the bundle had ...
    c = str(tmp_path / "c")
    shutil.copytree(out, c)
    deploy_onnx.write(c)
    before = open(os.path.join(c, "policy.onnx"), "rb").read()
    monkeypatch.setattr(deploy_onnx, "build", lambda bundle: model)  # the changed graph
    with pytest.raises(ValueError, match="ONNX graph's actions differ"):
        deploy_onnx.write(c)
    monkeypatch.undo()
    assert open(os.path.join(c, "policy.onnx"), "rb").read() == before
    assert not [f for f in os.listdir(c) if f.startswith(".")]
    # ... and builds none from a bundle whose own NumPy check fails (weights changed after
    # the JAX policy's actions were recorded)
    with np.load(os.path.join(c, "weights.npz")) as z:
        arrays = dict(z)
    arrays["actor/0/bias"] = arrays["actor/0/bias"] + 0.5
    np.savez(os.path.join(c, "weights.npz"), **arrays)
    with pytest.raises(ValueError, match="NumPy controller itself differs"):
        deploy_onnx.write(c)
    assert open(os.path.join(c, "policy.onnx"), "rb").read() == before


def test_action_filter_in_the_controller_the_onnx_graph_and_sim2sim(exported, tmp_path):
    """With ``env.action_filter`` = 0.5 the bundle's controller applies the low-pass the env
    trained with: in a MuJoCo C closed loop its action at every step is 0.5 * clip(mu) + 0.5 *
    its previous action, mu the actor's output (the JAX path with the same last action); the
    manifest records alpha, the check (controller vs sim2sim.trace's JAX path, each filtering
    on its own) passes, so does the ONNX graph's, and sim2sim of the bundle is sim2sim of the
    filtered JAX policy -- which walks another trajectory than the unfiltered one."""
    policy, _, _ = exported
    pf = _filtered(policy, 0.5)
    out = str(tmp_path / "go2f")
    man = export.export_policy(pf, "go2", out, source=dict(run="tiny"))
    assert man["control"]["action_filter"] == 0.5 and man["check"]["ok"]
    b = deploy.load(out)
    mm = sim2sim.prepare_model("go2")
    io = sim2sim._PolicyIO(policy)  # the actor's raw output (fn does not filter)
    fixed = {k: v[None] for k, v in sim2sim.initial_obs(policy, mm).items()
             if k in ("morph", "ctrl", "robot_id")}
    d, s, hist, phase = _start(mm, b, io)
    prev = np.zeros(12, np.float32)
    worst = moved = 0.0
    for t in range(50):
        gyro, quat, q, qd = _sensors(mm, d)
        grav = deploy.projected_gravity(quat)
        s, a, q_target = deploy.step(b, s, gyro, grav, q, qd, (1.0, 0.0, 0.0))
        raw = dict(w_base=gyro[None].astype(np.float32), gravity=grav[None].astype(np.float32),
                   command=np.asarray([[1.0, 0.0, 0.0]], np.float32),
                   q_rel=q[None].astype(np.float32) - mm.q_default.astype(np.float32),
                   qdot=qd[None].astype(np.float32), last_action=prev[None])
        obs, mu = io.fn(policy, raw, hist, t == 0, phase, fixed,
                        np.zeros((1, io.state_size), np.float32))
        mu = np.clip(np.asarray(mu, np.float64)[0], -io.clip_actions, io.clip_actions)
        want = 0.5 * mu + 0.5 * prev
        worst = max(worst, float(np.max(np.abs(a - want))))
        moved = max(moved, float(np.max(np.abs(a - mu))))
        np.testing.assert_allclose(q_target, b.q_default + b.scale * a, atol=1e-6)
        hist, prev = np.asarray(obs["history"]), a
        phase = np.mod(phase + np.float32(io.gait_frequency * io.dt), np.float32(1.0))
        d.ctrl[mm.actuators] = mm.signs * q_target.astype(np.float64) + mm.offsets
        mujoco.mj_step(mm.model, d, nstep=mm.substeps(b.dt))
    assert worst < 1e-5 and moved > 1e-2, (worst, moved)  # filtered, and it mattered

    kw = dict(_S2S, seconds=1.6)  # (the PD-target rate needs >= 1 s after the settle)
    ref = sim2sim.sim2sim(pf, "go2", **kw)
    res = sim2sim.sim2sim(out, **kw)
    assert np.abs(res.qpos - ref.qpos).max() < 1e-4
    plain = sim2sim.sim2sim(policy, "go2", **kw)
    apart = np.abs(plain.qpos - ref.qpos).max()
    assert apart > 2e-3, apart  # (the tiny policy's: 3.7e-3, 37x the bundle's match bound)
    # the PD-target rate sim2sim reports is the filtered targets'
    assert ref.commands[1].target_rate < plain.commands[1].target_rate

    if _has("onnx", "onnxruntime"):  # (the test extra installs both)
        from mcarl import deploy_onnx

        rec = deploy_onnx.write(out)  # refuses a graph that fails its check
        assert rec["check"]["max_abs_error"] < 1e-5


def _has(*mods):
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in mods)
