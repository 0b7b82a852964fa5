"""Evaluation (mcarl/evaluate.py), morphology distance (mcarl/analysis.py), plots (launch/).

* ``evaluate()`` on the real 3-iteration run of tests/test_api.py (tiny eval: 3 speeds from 0.0,
  2 envs, 1 s, full-body collisions) writes the Table 3 markdown / CSV with all four robots and
  the sweep table, and its go1 numbers (vx, vy, yaw-rate error, heading change, falls) equal a
  NumPy / MuJoCo recomputation from a direct ``rollout`` of the loaded policy;
* the per-env statistics against synthetic trajectories (constant yaw rate through the +-pi
  wrap, lateral drift, falls after and before the settle time) with references computed here;
  the Table 3 cell rule (the last command before the first failing one; 0.0 excluded);
* D_weighted against a NumPy loop written here; symmetry, zero diagonal, weights;
* launch/plot.py and launch/evaluate.py --runs write PNGs.
"""
import copy
import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys

import jax
import mujoco
import numpy as np
import pytest

from mcarl import analysis, api
from mcarl import evaluate as ev
from mcarl.systems import morphology

from test_api import tiny_workdir  # noqa: E402  (shared 3-iteration training run)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEEDS = (0.0, 0.5, 1.0)
# two speeds per call: the sweep is chunked (calls (0.0, 0.5) and (1.0, 1.0 padded)), so the
# fixture's rows come from the chunked path and the one-call per-robot path checks them
TINY = dict(speeds=SPEEDS, num_envs=2, seconds=1.0, settle_seconds=0.2, speeds_per_call=2)
PER_CALL = 2
ROBOTS = ("go1", "go2", "mini_cheetah", "a1")


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    # a copy of the shared run's directory: this module writes eval/ and plots/ into it
    wd = os.path.join(tmp_path_factory.mktemp("tiny"), "run")
    shutil.copytree(tiny_workdir(), wd)
    run = dict(workdir=wd)
    return run, ev.evaluate(run["workdir"], **TINY)


def test_evaluate_writes_table3(evaluated):
    run, res = evaluated
    out = os.path.join(run["workdir"], "eval")
    assert res.out_dir == out
    for f in ("sweep.csv", "table.csv", "table.md", "eval.json"):
        assert os.path.isfile(os.path.join(out, f)), f
    with open(os.path.join(out, "table.md")) as f:
        md = f.read()
    assert md == res.markdown
    lines = md.strip().splitlines()
    assert lines[0] == ("| Variant | Inputs | Curriculum | Go1 (Train) | Go2 | Mini Cheetah "
                        "| A1 |")
    row = [c.strip() for c in lines[2].strip("|").split("|")]
    assert row[:3] == ["P3", "state + morph", "HACL"]
    for cell in row[3:]:
        mean, std = cell.split(" ± ")
        assert np.isfinite(float(mean)) and float(std) >= 0
    assert ev.DEFINITION in md
    # the sweep table: one line per robot and command
    i = lines.index("### Sweep")
    assert lines[i + 2].startswith("| Robot | cmd vx (m/s) | vx (m/s) | vy (m/s) | yaw-rate")
    body = lines[i + 4:-2]  # then a blank line and the speed response of every robot
    assert len(body) == len(ROBOTS) * len(SPEEDS) and lines[-2] == ""
    assert lines[-1].startswith("Speed response (")
    assert lines[-1].split("): ", 1)[1].count(", ") == len(ROBOTS) - 1  # one value per robot
    assert body[0].startswith("| Go1 | 0.00 | ") and body[-1].startswith("| A1 | 1.00 | ")
    sweep = ev.read_csv(os.path.join(out, "sweep.csv"))
    assert [(r["robot"], r["cmd_vx"]) for r in sweep] == [
        (rb, v) for rb in ROBOTS for v in SPEEDS]
    for r in sweep:
        assert set(ev.SWEEP_FIELDS) <= set(r)
        assert 0 <= r["fall_rate"] <= 1 and r["num_envs"] == 2 and r["tracking_error"] >= 0
        assert r["yaw_rate_error"] >= 0 and r["vy_std"] >= 0 and r["heading_change_std_deg"] >= 0
        for k in ("vy_mean", "heading_change_deg"):
            assert np.isfinite(r[k]), k
    table = ev.read_csv(os.path.join(out, "table.csv"))
    assert [r["robot"] for r in table] == list(ROBOTS)
    assert all(r["train_robot"] == "go1" for r in table)
    assert all(r["at_cmd_vx"] in (None, 0.5, 1.0) for r in table)  # never the 0.0 command
    with open(os.path.join(out, "eval.json")) as f:
        js = json.load(f)
    assert js["settings"]["collisions"] == "all" and js["train_collisions"] == "feet"
    assert js["settings"]["speeds"] == list(SPEEDS) and js["definition"] == ev.DEFINITION
    assert js["sweep"][0]["heading_change_deg"] == pytest.approx(sweep[0]["heading_change_deg"])


def _yaw_mujoco(q):
    """Heading of the body x axis from MuJoCo's quaternion -> matrix (independent of
    ev.yaw_of_quat)."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, np.float64))
    return np.arctan2(m[3], m[0])


def _unwrapped_change(yaws):
    """Sum of the step-to-step yaw changes, each wrapped to [-pi, pi)."""
    d = np.diff(np.asarray(yaws, np.float64))
    return float(np.sum((d + np.pi) % (2 * np.pi) - np.pi))


def test_evaluate_uses_full_body_collisions(evaluated):
    run, res = evaluated
    pol = api.load_policy(run["workdir"])
    assert pol.config.env.collisions == "feet"  # trained with feet-only contacts
    cfg = ev.eval_env_config("go1", pol.config.env, res.settings)
    assert cfg.collisions == "all"
    # the env the evaluation rollout ran (memoised by api): trunk, hip, thigh and calf geoms
    # collide with the floor, not only the 4 feet
    env_json = json.dumps(api._jsonable(api.env_config_for("go1", cfg).to_dict()),
                          sort_keys=True)
    mj = api._env_cached(env_json).mj_model
    colliding = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_GEOM, g)
                 for g in range(mj.ngeom) if mj.geom_conaffinity[g] > 0]
    assert len(colliding) > 4
    body = {mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY, int(mj.geom_bodyid[g]))
            for g in range(mj.ngeom) if mj.geom_conaffinity[g] > 0}
    assert "trunk" in body
    with pytest.raises(ValueError, match="collisions"):
        ev.Settings(("go1",), (1.0,), 2, 1.0, 0.2, collisions="trunk").validate()


def test_evaluate_matches_numpy_recomputation(evaluated):
    run, res = evaluated
    pol = api.load_policy(run["workdir"])
    # the sweep's first call: its first PER_CALL speeds, 2 envs each, with their keys (the
    # first rows of the one-call sweep's split(key, S * n))
    speeds = SPEEDS[:PER_CALL]
    n_env = len(speeds) * 2
    cmd = np.zeros((n_env, 3), np.float32)
    cmd[:, 0] = np.repeat(speeds, 2)
    keys = jax.random.split(jax.random.PRNGKey(0), len(SPEEDS) * 2)[:n_env]
    base = copy.deepcopy(pol.config.env)
    base.collisions = "all"
    env_cfg = api.env_config_for("go1", base, episode_seconds=1.0 + 0.04)
    # the evaluation's own program: all robots in one batch (same compiled function)
    tr = jax.device_get(api.rollout_robots(pol, ROBOTS, commands=cmd, num_envs=n_env, steps=50,
                                           key=keys, env_config=env_cfg, obs_keys=())["go1"])
    t0 = 10  # 0.2 s / 0.02 s
    for k, v in enumerate(speeds):
        speeds, errs, vys, werrs, heads, fells = [], [], [], [], [], []
        for i in (2 * k, 2 * k + 1):
            ends = np.flatnonzero(tr.dones[:, i])
            stop = ends[0] if len(ends) else 50
            vx = tr.base_lin_vel[t0:stop, i, 0]
            speeds.append(vx.mean() if len(vx) else 0.0)
            errs.append(np.abs(vx - v).mean() if len(vx) else v)
            vys.append(tr.base_lin_vel[t0:stop, i, 1].mean() if len(vx) else 0.0)
            werrs.append(np.abs(tr.base_ang_vel[t0:stop, i, 2]).mean() if len(vx) else 0.0)
            yaws = [_yaw_mujoco(q) for q in tr.qpos[t0:stop, i, 3:7]]
            heads.append(np.degrees(_unwrapped_change(yaws)) if len(vx) else 0.0)
            fells.append(tr.terminated[:, i].any())
        row = [r for r in res.sweep if r["robot"] == "go1" and r["cmd_vx"] == v][0]
        assert row["speed_mean"] == pytest.approx(np.mean(speeds), abs=1e-6)
        assert row["speed_std"] == pytest.approx(np.std(speeds), abs=1e-6)
        assert row["tracking_error"] == pytest.approx(np.mean(errs), abs=1e-6)
        assert row["vy_mean"] == pytest.approx(np.mean(vys), abs=1e-6)
        assert row["vy_std"] == pytest.approx(np.std(vys), abs=1e-6)
        assert row["yaw_rate_error"] == pytest.approx(np.mean(werrs), abs=1e-6)
        assert row["heading_change_deg"] == pytest.approx(np.mean(heads), abs=1e-4)
        assert row["heading_change_std_deg"] == pytest.approx(np.std(heads), abs=1e-4)
        assert row["fall_rate"] == pytest.approx(np.mean(fells))


def test_single_program_matches_per_robot_path(evaluated):
    """The evaluation runs all robots in ONE compiled program (one rollout compile), the
    speeds PER_CALL at a time; its numbers equal the former path's -- one ``api.rollout`` per
    robot, all speeds in one call, same keys and commands -- up to float round-off. So one
    comparison checks both: stacked robots = one program per robot, and chunked = one call
    (every env resets from its one-call key whatever the calls)."""
    run, res = evaluated
    pol = api.load_policy(run["workdir"])
    s = res.settings
    assert s.speeds_per_call == PER_CALL < len(s.speeds)
    before = api._rollout_fn.cache_info()
    again = ev.evaluate_policy(pol, s)
    assert api._rollout_fn.cache_info().misses == before.misses  # no per-robot rollout
    c0 = ev.eval_env_config(s.robots[0], pol.config.env, s)
    jss = tuple(json.dumps(api._jsonable(api.env_config_for(r, c0).to_dict()), sort_keys=True)
                for r in s.robots)
    fn = api._robots_rollout_fn(jss, PER_CALL * s.num_envs, 50, pol.spec, (), None)
    assert fn.jitted._cache_size() == 1  # four robots, every call: one compiled program
    assert again == res.sweep  # deterministic
    # the former path, one call, for one robot that is not the stack's first (one compile per
    # robot; every robot gets the same key, so a subset of robots gives the same rows); the
    # chunked sweep may have stopped early (every robot failed): its rows are a prefix
    one = dataclasses.replace(s, robots=("mini_cheetah",), speeds_per_call=len(s.speeds))
    old = ev.evaluate_policy(pol, one, per_robot=True)
    new = [r for r in res.sweep if r["robot"] in one.robots]
    assert len(old) == len(s.speeds) and 0 < len(new) <= len(old)
    assert [(r["robot"], r["cmd_vx"]) for r in old[:len(new)]] == [
        (r["robot"], r["cmd_vx"]) for r in new]
    for a, b in zip(old, new):
        assert a["fall_rate"] == b["fall_rate"] and a["num_envs"] == b["num_envs"]
        for k in ("speed_mean", "speed_std", "tracking_error", "vy_mean", "vy_std",
                  "yaw_rate_error"):
            assert b[k] == pytest.approx(a[k], abs=1e-4), (a["robot"], a["cmd_vx"], k)
        for k in ("heading_change_deg", "heading_change_std_deg"):
            assert b[k] == pytest.approx(a[k], abs=1e-2), (a["robot"], a["cmd_vx"], k)


def test_per_env_stats_hand_made():
    T, dt = 10, 0.1
    vx = np.tile(np.arange(T, dtype=float)[:, None], (1, 3))  # vx_t = t
    dones = np.zeros((T, 3))
    term = np.zeros((T, 3))
    dones[6, 1] = term[6, 1] = 1  # env 1 falls at step 6 (state 6 is already reset)
    dones[1, 2] = term[1, 2] = 1  # env 2 falls before the settle time (0.3 s = step 3)
    st = ev.per_env_stats(vx, dones, term, np.array([4.0, 4.0, 2.0]), dt, 0.3)
    np.testing.assert_allclose(st["speed"], [np.mean(np.arange(3, 10)), np.mean([3, 4, 5]), 0.0])
    np.testing.assert_allclose(st["error"], [np.mean(np.abs(np.arange(3, 10) - 4)), 2 / 3, 2.0])
    np.testing.assert_array_equal(st["fell"], [False, True, True])
    np.testing.assert_array_equal(st["valid_steps"], [7, 3, 0])
    np.testing.assert_allclose(st["fall_time"], [np.nan, 0.7, 0.2])  # (step + 1) x dt
    rows = ev.sweep_rows("go1", (4.0,), dict(st, fall_cause=[None, "tilt", "contact"]))
    assert rows[0]["time_to_fall_s"] == pytest.approx(0.45)  # of the envs that fell
    assert rows[0]["fall_causes"] == "tilt 1, contact 1"  # sim2sim.FALL_CAUSES order
    assert ev.sweep_rows("go1", (4.0,), {k: v[:1] for k, v in st.items()})[0][
        "time_to_fall_s"] is None  # none fell
    assert "vy" not in st and "heading_change_deg" not in st  # only what was given


def _qmul(a, b):
    """Hamilton product of (w, x, y, z) quaternions [..., 4]."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], -1)


def _axis_quat(axis, angle):
    angle = np.asarray(angle, np.float64)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def test_yaw_of_quat_matches_mujoco():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(ev.yaw_of_quat(q), [_yaw_mujoco(x) for x in q], atol=1e-12)
    np.testing.assert_allclose(ev.yaw_of_quat(-q), ev.yaw_of_quat(q), atol=1e-12)  # q ~ -q


def test_heading_and_yaw_rate_error_constant_turn():
    """Constant yaw rate w through the +-pi wrap (several turns), with roll / pitch wobble and
    a sign-flipped quaternion half the time: heading change = w * (t1 - t0) * dt."""
    T, dt, settle = 300, 0.02, 0.4
    t = np.arange(T) * dt
    w = np.array([2.5, -1.5, 0.0, 4.0])  # rad/s per env; 2.5 * 5.6 s = 14 rad (> 2 turns)
    psi0 = np.array([3.0, -3.1, 0.7, 0.0])
    psi = psi0[None] + w[None] * t[:, None]
    roll = 0.1 * np.sin(3 * t)[:, None] * np.ones(4)
    pitch = 0.15 * np.cos(2 * t)[:, None] * np.ones(4)
    quat = _qmul(_axis_quat(2, psi), _qmul(_axis_quat(1, pitch), _axis_quat(0, roll)))
    quat[::2] *= -1
    dones = np.zeros((T, 4))
    term = np.zeros((T, 4))
    dones[200, 3] = term[200, 3] = 1  # env 3 falls at step 200 and resets to yaw 0
    quat[200:, 3] = _axis_quat(2, np.zeros(T - 200))
    wz = np.tile(w, (T, 1))
    cmd_wz = np.array([2.0, 0.0, 0.3, 0.0])
    st = ev.per_env_stats(np.zeros((T, 4)), dones, term, np.zeros(4), dt, settle, wz=wz,
                          cmd_wz=cmd_wz, quat=quat)
    t0 = 20
    t1 = np.array([T - 1, T - 1, T - 1, 199])  # last valid step
    want = np.degrees(w * (t1 - t0) * dt)
    np.testing.assert_allclose(st["heading_change_deg"], want, atol=1e-9)
    assert st["heading_change_deg"][0] > 720  # really unwrapped
    np.testing.assert_allclose(st["yaw_rate_error"], np.abs(w - cmd_wz), atol=1e-12)
    np.testing.assert_array_equal(st["fell"], [False, False, False, True])


def test_lateral_drift_and_falls():
    """vy: mean over the valid window only (after settle, before the first fall); an env that
    falls before the settle time counts as standing (0 drift, 0 deg, |cmd_wz| error)."""
    rng = np.random.default_rng(1)
    T, N, dt, settle = 120, 5, 0.02, 0.5
    t0 = 25
    vy = 0.3 * np.arange(N)[None] - 0.4 + 0.05 * rng.normal(size=(T, N))
    vy[:t0] += 5.0  # the settle period must not count
    wz = 0.2 * rng.normal(size=(T, N))
    yaw = np.cumsum(wz * dt, axis=0)
    quat = _axis_quat(2, yaw)
    dones = np.zeros((T, N))
    term = np.zeros((T, N))
    dones[80, 1] = term[80, 1] = 1   # falls mid-window
    dones[10, 2] = term[10, 2] = 1   # falls during the settle time
    dones[60, 4] = term[60, 4] = 1   # falls, and again later (only the first end counts)
    dones[90, 4] = term[90, 4] = 1
    vy[80:, 1] = 9.0                  # after its reset: must not count
    quat[85:, 1] = np.nan             # nor a blown-up state after it
    vy[30, 2] = np.nan
    cmd_wz = np.full(N, 0.1)
    st = ev.per_env_stats(np.ones((T, N)), dones, term, np.ones(N), dt, settle, vy=vy, wz=wz,
                          cmd_wz=cmd_wz, quat=quat)
    stops = [T, 80, None, T, 60]
    for i, stop in enumerate(stops):
        if stop is None:
            assert st["vy"][i] == 0.0 and st["heading_change_deg"][i] == 0.0
            assert st["yaw_rate_error"][i] == pytest.approx(0.1)
            assert st["speed"][i] == 0.0 and st["valid_steps"][i] == 0
            continue
        assert st["vy"][i] == pytest.approx(vy[t0:stop, i].mean(), abs=1e-12)
        assert st["yaw_rate_error"][i] == pytest.approx(np.abs(wz[t0:stop, i] - 0.1).mean())
        assert st["heading_change_deg"][i] == pytest.approx(
            np.degrees(yaw[stop - 1, i] - yaw[t0, i]), abs=1e-9)
        assert st["valid_steps"][i] == stop - t0
    np.testing.assert_array_equal(st["fell"], [False, True, True, False, True])
    rows = ev.sweep_rows("go1", (0.0,), st)  # all 5 envs as one command
    assert rows[0]["vy_mean"] == pytest.approx(np.mean(st["vy"]))
    assert rows[0]["vy_std"] == pytest.approx(np.std(st["vy"]))
    assert rows[0]["heading_change_std_deg"] == pytest.approx(np.std(st["heading_change_deg"]))
    assert rows[0]["fall_rate"] == pytest.approx(0.6) and rows[0]["num_envs"] == 5


def _rows(falls, speeds=(0.5, 1.0, 1.5, 2.0, 2.5)):
    return [dict(robot="go1", cmd_vx=v, speed_mean=0.9 * v, speed_std=0.1, fall_rate=f)
            for v, f in zip(speeds, falls)]


def test_headline_rule():
    # falls at 1.5 but not at 2.0: the cell is 1.0 (speeds above the first failure never count)
    rows = _rows((0.0, 0.0, 0.5, 0.0, 0.0))
    h = ev.headline(rows)
    assert h["at_cmd_vx"] == 1.0 and h["speed_mean"] == pytest.approx(0.9)
    assert h["first_fail_cmd_vx"] == 1.5 and h["max_speed_mean"] == pytest.approx(0.9)
    assert ev.headline(list(reversed(rows)))["at_cmd_vx"] == 1.0  # row order does not matter
    # a fall rate just below the threshold passes; >= fails
    h = ev.headline(_rows((0.0, 0.25, 0.49, 0.75, 0.0)))
    assert h["at_cmd_vx"] == 1.5 and h["fall_rate"] == 0.49 and h["first_fail_cmd_vx"] == 2.0
    assert ev.headline(_rows((0.0, 0.25, 0.49, 0.75, 0.0)), max_fall_rate=0.8)[
        "at_cmd_vx"] == 2.5
    h = ev.headline(_rows((0.0,) * 5))
    assert h["at_cmd_vx"] == 2.5 and h["first_fail_cmd_vx"] is None
    # the 0.0 (standing) command never is the cell and never stops the sweep
    stand = [dict(robot="go1", cmd_vx=0.0, speed_mean=0.0, speed_std=0.0, fall_rate=1.0)]
    assert ev.headline(stand + _rows((0.0, 0.0, 1.0, 0.0, 0.0)))["at_cmd_vx"] == 1.0
    none = ev.headline([dict(stand[0], fall_rate=0.0)] + _rows((0.5, 0.0, 0.0, 0.0, 0.0)))
    assert none["speed_mean"] == 0.0 and none["speed_std"] == 0.0 and none["at_cmd_vx"] is None
    assert none["first_fail_cmd_vx"] == 0.5 and none["fall_rate"] == 0.5


def test_sweep_markdown():
    rows = [dict(robot="go2", cmd_vx=0.5, speed_mean=0.45, speed_std=0.05, vy_mean=-0.031,
                 vy_std=0.01, yaw_rate_error=0.123, heading_change_deg=-12.34,
                 heading_change_std_deg=1.0, fall_rate=0.25),
            dict(robot="go2", cmd_vx=0.0, speed_mean=0.01, speed_std=0.0, fall_rate=0.0)]
    md = ev.sweep_markdown(rows).splitlines()
    assert md[0] == ("| Robot | cmd vx (m/s) | vx (m/s) | vy (m/s) | yaw-rate error (rad/s) | "
                     "heading change (deg) | fall rate |")
    assert md[2] == "| Go2 | 0.00 | 0.01 ± 0.00 | - | - | - | 0.00 |"  # an older sweep.csv row
    assert md[3] == "| Go2 | 0.50 | 0.45 ± 0.05 | -0.03 ± 0.01 | 0.12 | -12.3 ± 1.0 | 0.25 |"
    # time to fall and fall causes: columns only where a row has them
    rows[0].update(time_to_fall_s=3.456, fall_causes="contact 1")
    md = ev.sweep_markdown(rows).splitlines()
    assert md[0].endswith("| fall rate | time to fall (s) | fall causes |")
    assert md[2].endswith("| 0.00 | - | - |") and md[3].endswith("| 0.25 | 3.46 | contact 1 |")
    # torque saturation: the worst env's joint beside the share; "-" where none was measured
    rows[0].update(torque_saturation=0.371, saturated_joint="FL_calf_joint")
    md = ev.sweep_markdown(rows).splitlines()
    assert md[0].endswith("| fall causes | torque at limit (worst motor; worst env's joint) |")
    assert md[2].endswith("| - |") and md[3].endswith("| contact 1 | 0.37 (FL_calf_joint) |")
    rows[0].update(torque_saturation=0.0, saturated_joint=None)
    assert ev.sweep_markdown(rows).splitlines()[3].endswith("| contact 1 | 0.00 |")


def test_sweep_rows_torque_saturation():
    """Per command the mean share over the envs that have one (None: too short a window) and
    the joint of the env with the largest share; None without the statistics (MJX)."""
    n = 3
    stats = {k: np.zeros(2 * n) for k in ("speed", "error", "vy", "yaw_rate_error",
                                           "heading_change_deg", "fell")}
    rows = ev.sweep_rows("go1", (0.5, 1.0), stats)
    assert all(r["torque_saturation"] is None and r["saturated_joint"] is None for r in rows)
    stats["torque_saturation"] = np.array([0.1, np.nan, 0.5, 0.0, 0.0, np.nan])
    stats["saturated_joint"] = ["FR_hip_joint", None, "RL_calf_joint", None, None, None]
    rows = ev.sweep_rows("go1", (0.5, 1.0), stats)
    assert rows[0]["torque_saturation"] == pytest.approx(0.3)
    assert rows[0]["saturated_joint"] == "RL_calf_joint"
    assert rows[1]["torque_saturation"] == 0.0 and rows[1]["saturated_joint"] is None
    stats["torque_saturation"][:n] = np.nan
    assert ev.sweep_rows("go1", (0.5, 1.0), stats)[0]["torque_saturation"] is None


def test_sweep_stops_after_every_robot_failed():
    """The sweep runs speeds_per_call speeds per call and stops after the call that leaves
    every robot with a failing command; a short last call is padded to the same shape."""
    limit = {"go1": 1.0, "go2": 2.0}  # first failing command per robot

    def settings(per, speeds=(0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)):
        return ev.Settings(("go1", "go2"), speeds, 2, 1.0, 0.2, speeds_per_call=per).validate()

    def fake(log):
        def run_call(speeds, index):
            log.append((index, tuple(speeds)))
            return {r: [dict(robot=r, cmd_vx=v, fall_rate=float(v >= limit[r]))
                        for v in speeds] for r in limit}
        return run_call

    log = []
    rows = ev.sweep_in_calls(settings(2), fake(log))
    assert log == [(0, (0.0, 0.5)), (1, (1.0, 1.5)), (2, (2.0, 2.5))]  # 3.0 never simulated
    assert [(r["robot"], r["cmd_vx"]) for r in rows] == [
        (r, v) for r in ("go1", "go2") for v in (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)]
    log = []  # the padded last call: (3.0, 3.0, 3.0) has one shape; only one 3.0 row is kept
    rows = ev.sweep_in_calls(settings(3, (0.0, 0.5, 1.5, 1.8, 1.9, 1.95, 3.0)), fake(log))
    assert log[-1] == (2, (3.0, 3.0, 3.0))
    assert [r["cmd_vx"] for r in rows if r["robot"] == "go2"] == [
        0.0, 0.5, 1.5, 1.8, 1.9, 1.95, 3.0]
    log = []  # 0: every speed in one call
    ev.sweep_in_calls(settings(0), fake(log))
    assert log == [(0, (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0))]
    log = []  # more speeds per call than speeds: one call, no padding
    ev.sweep_in_calls(settings(9, (0.0, 1.0)), fake(log))
    assert log == [(0, (0.0, 1.0))]

    def falls_standing_only(speeds, index):  # a fall at the 0.0 command is no speed limit
        log.append(index)
        return {r: [dict(robot=r, cmd_vx=v, fall_rate=float(v == 0.0)) for v in speeds]
                for r in limit}

    log = []
    ev.sweep_in_calls(settings(2), falls_standing_only)
    assert log == [0, 1, 2, 3]


def test_bad_eval_settings():
    with pytest.raises(ValueError, match="eval.robots"):
        ev.Settings(("spot",), (1.0,), 2, 1.0, 0.2).validate()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="eval.speeds_per_call"):
            ev.Settings(("go1",), (1.0,), 2, 1.0, 0.2, speeds_per_call=bad).validate()
    with pytest.raises(ValueError, match="settle_seconds"):
        ev.Settings(("go1",), (1.0,), 2, 1.0, 1.0).validate()
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="eval.heading_hold"):
            ev.Settings(("go1",), (1.0,), 2, 1.0, 0.2, heading_hold=bad).validate()
        with pytest.raises(ValueError, match="heading_hold"):  # before any env or compile
            api.rollout(None, "go1", heading_hold=bad)
    assert ev.eval_dir_name("student", 1.0) == "eval_heading_hold"
    assert ev.eval_dir_name("student") == "eval"
    for bad in (-0.001, float("nan"), True, "10ms"):
        with pytest.raises(ValueError, match="eval.latency"):
            ev.Settings(("go1",), (1.0,), 2, 1.0, 0.2, latency=bad).validate()
    assert ev.eval_dir_name("student", None, 0.01) == "eval_latency_10ms"
    assert ev.eval_dir_name("teacher", 1.0, 0.015) == "eval_teacher_heading_hold_latency_15ms"


def test_default_dirs_name_the_seed_of_a_several_seed_run(tmp_path):
    """A num_seeds > 1 run's evaluations go to eval_seed<s> (launch/ablation.py's names), so
    evaluating seed 1 does not overwrite seed 0; a one-seed run keeps eval/."""
    for n, want in ((1, None), (2, 1)):
        run = tmp_path / f"run{n}"
        (run / "checkpoints" / "7" / "state").mkdir(parents=True)
        (run / "config.json").write_text(json.dumps({"num_seeds": n}))
        assert ev.seed_of_run(str(run), 1) == want
        assert ev.seed_of_run(str(run / "checkpoints" / "7"), 1) == want  # a step dir
    assert ev.eval_dir_name("student", None, None, 1) == "eval_seed1"
    # (curriculum_eval's dirs take the same seed part)
    assert ev.seed_part({"num_seeds": 2}, 1) == 1 and ev.seed_part({"num_seeds": 1}, 1) is None
    assert ev.eval_dir_name("student", 1.0, 0.02, 0) == "eval_heading_hold_latency_20ms_seed0"
    # the dir evaluate() writes without evaluating: config.eval's latency / heading loop unless
    # given (what launch/evaluate.py --reuse reads)
    run = tmp_path / "run2"
    (run / "config.json").write_text(json.dumps({"num_seeds": 2, "eval": {"latency": 0.01,
                                                                          "heading_hold": None}}))
    assert ev.default_eval_dir(str(run), seed=1) == str(run / "eval_latency_10ms_seed1")
    assert ev.default_eval_dir(str(run), "teacher", 0, heading_hold=1.0, latency=0.02) == str(
        run / "eval_teacher_heading_hold_latency_20ms_seed0")


def test_default_dirs_name_the_backend_that_is_not_the_runs_own(tmp_path):
    """The backend a run's config.eval names writes eval/, the other one eval_<backend> (the
    README's --backend=mjx on a CPU-scale run no longer replaces its MuJoCo C eval/); noisy /
    per_robot mean MJX; the teacher path (MJX only) keeps eval_teacher; a run older than the
    field evaluates in MJX."""
    assert ev.eval_dir_name("student", None, 0.01, 1, "mjx") == "eval_latency_10ms_mjx_seed1"
    with pytest.raises(ValueError, match="eval.backend: 'bullet'"):
        ev.eval_dir_name("student", backend="bullet")
    cpu, old = tmp_path / "cpu", tmp_path / "old"
    for run, cfg in ((cpu, {"eval": {"backend": "mujoco"}}), (old, {"eval": {}})):
        (run / "checkpoints" / "7" / "state").mkdir(parents=True)
        (run / "config.json").write_text(json.dumps(cfg))
    d = lambda run, **kw: os.path.basename(ev.default_eval_dir(str(run), **kw))  # noqa: E731
    assert d(cpu) == "eval" and d(cpu, backend="mujoco") == "eval"
    assert d(cpu, backend="mjx") == d(cpu, noisy=True) == d(cpu, per_robot=True) == "eval_mjx"
    assert d(cpu, policy_path="teacher") == "eval_teacher"
    assert d(old) == d(old, backend="mjx") == "eval" and d(old, backend="mujoco") == \
        "eval_mujoco"


def test_an_eval_dir_with_other_settings_is_not_replaced(evaluated, tmp_path, monkeypatch):
    """Evaluating into a default eval dir that holds an evaluation made with other settings
    fails before anything is rolled out, naming each field with its old and new value, and
    leaves the files as they were; overwrite=True replaces them, and so does an evaluation
    with the same settings (a newer checkpoint's); a cut-off eval.json holds nothing to keep."""
    run, res = evaluated
    wd = str(tmp_path / "run")
    shutil.copytree(run["workdir"], wd)  # this test's own copy of the fixture's eval/
    eval_json = os.path.join(wd, "eval", "eval.json")
    with open(eval_json) as f:
        before = f.read()
    rolled = []

    def fake_rollout(policy, settings, **kw):
        rolled.append(settings)
        return [dict(r, num_envs=settings.num_envs) for r in res.sweep]

    monkeypatch.setattr(ev, "evaluate_policy", fake_rollout)
    with pytest.raises(ValueError, match=r"eval holds an evaluation with other settings "
                                         r"\(settings.num_envs: 2 there, 3 now; "
                                         r"settings.seconds: 1.0 there, 2.0 now\).*--overwrite"):
        ev.evaluate(wd, **dict(TINY, num_envs=3, seconds=2.0))
    assert not rolled
    with open(eval_json) as f:
        assert f.read() == before
    assert ev.replaced_settings(os.path.join(wd, "eval"), dict(
        json.loads(before), backend="mujoco")) == {"backend": ("mjx", "mujoco")}
    out = ev.evaluate(wd, overwrite=True, **dict(TINY, num_envs=3, seconds=2.0))
    assert out.out_dir == os.path.join(wd, "eval") and len(rolled) == 1
    with open(eval_json) as f:
        assert json.load(f)["settings"]["num_envs"] == 3
    ev.evaluate(wd, **dict(TINY, num_envs=3, seconds=2.0))  # the same settings: replaced
    assert len(rolled) == 2
    with open(eval_json, "w") as f:
        f.write(before[:100])  # cut off mid-write
    ev.evaluate(wd, **TINY)
    assert len(rolled) == 3 and not any(n.endswith(".tmp") or ".tmp" in n
                                        for n in os.listdir(os.path.join(wd, "eval")))


def test_default_eval_speeds():
    from mcarl import config as mcfg

    to4 = tuple(0.5 * i for i in range(9))
    for scale in ("quickstart", "long"):
        assert tuple(mcfg.make("p3", scale).eval.speeds) == to4, scale
    assert tuple(mcfg.make("p3", "paper").eval.speeds) == tuple(0.5 * i for i in range(13))
    s = ev.settings_from_config(mcfg.make("p3", "quickstart"))
    assert s.collisions == "all" and s.speeds[0] == 0.0
    # the config's max_fall_rate holds unless overridden (launch/evaluate.py's flag defaults to
    # None so it does not shadow the config)
    c = mcfg.make("p3", "quickstart")
    c.eval.max_fall_rate = 0.3
    assert ev.settings_from_config(c, max_fall_rate=None).max_fall_rate == 0.3
    assert ev.settings_from_config(c, max_fall_rate=0.7).max_fall_rate == 0.7
    import ast
    with open(os.path.join(os.path.dirname(__file__), "..", "launch", "evaluate.py")) as f:
        tree = ast.parse(f.read())
    flag = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and n.args
            and isinstance(n.args[0], ast.Constant) and n.args[0].value == "max_fall_rate"]
    assert len(flag) == 1 and flag[0].args[1].value is None


def test_table3_markdown_several_runs():
    s = ev.Settings(("go1", "go2"), (1.0,), 1, 1.0, 0.0)
    sweep = [dict(robot="go1", cmd_vx=1.0, speed_mean=0.9, speed_std=0.1, fall_rate=0.0),
             dict(robot="go2", cmd_vx=1.0, speed_mean=0.4, speed_std=0.2, fall_rate=0.0)]
    a = ev.table_rows(sweep, s, variant="p3", inputs="state + morph", curriculum="HACL",
                      train_robot="go1")
    b = ev.table_rows(sweep, s, variant="p0", inputs="state", curriculum="HACL",
                      train_robot="go2")
    md = ev.table3_markdown([a, b], s.robots).splitlines()
    assert md[0] == "| Variant | Inputs | Curriculum | Train robot | Go1 | Go2 |"
    assert md[2] == "| P3 | state + morph | HACL | Go1 | 0.90 ± 0.10 | 0.40 ± 0.20 |"
    md1 = ev.table3_markdown([a], s.robots).splitlines()
    assert md1[0] == "| Variant | Inputs | Curriculum | Go1 (Train) | Go2 |"
    rep = ev.report_markdown(ev.table3_markdown([a, b], s.robots), [("runs/a", sweep),
                                                                    ("runs/b", sweep)])
    assert "### Sweep: runs/a" in rep and "### Sweep: runs/b" in rep and ev.DEFINITION in rep
    assert rep.count("Speed response (") == 2 and "): Go1 -, Go2 -.\n" in rep  # one command


def test_speed_response():
    """Slope of vx over the walked 0.5 / 1 / 1.5 m/s commands, against hand-computed values:
    a tracking gait 1, a command-blind one 0, (0.5, 1, 1) 0.5; a command with > 5 % falls
    leaves the fit (two points left: their slope); fewer than two: None."""
    from mcarl import analysis

    def rows(speeds, falls=(0.0, 0.0, 0.0, 0.0)):
        return [dict(robot="go1", cmd_vx=v, speed_mean=s, fall_rate=f)
                for v, s, f in zip((0.0, 0.5, 1.0, 1.5), speeds, falls)]

    assert analysis.speed_response(rows((0.2, 0.5, 1.0, 1.5)), "go1") == pytest.approx(1.0)
    assert analysis.speed_response(rows((0.5, 0.5, 0.5, 0.5)), "go1") == pytest.approx(0.0)
    assert analysis.speed_response(rows((0.0, 0.5, 1.0, 1.0)), "go1") == pytest.approx(0.5)
    fell = rows((0.0, 0.4, 1.0, 0.0), falls=(0, 0, 0, 1.0))  # the 1.5 m/s fall is left out
    assert analysis.speed_response(fell, "go1") == pytest.approx(1.2)
    assert analysis.speed_response(rows((0, 0.5, 0, 0), (0, 0, 1, 1)), "go1") is None
    assert analysis.speed_response(rows((0.2, 0.5, 1.0, 1.5)), "a1") is None
    md = ev.response_markdown(rows((0.2, 0.5, 1.0, 1.5)) + [
        dict(r, robot="a1") for r in rows((0.5, 0.5, 0.5, 0.5))])
    assert md.endswith("): Go1 1.00, A1 0.00.\n")


# ------------------------------------------------------------------------ morphology distance
def _numpy_distance(z, w):
    """The paper's equation, term by term."""
    mu = z.mean(0)
    sigma = np.sqrt(((z - mu) ** 2).mean(0))
    R, K = z.shape
    d = np.zeros((R, R))
    for i in range(R):
        for j in range(R):
            s = 0.0
            for k in range(K):
                if sigma[k] > 0:
                    s += w[k] * ((z[i, k] - mu[k]) / sigma[k] - (z[j, k] - mu[k]) / sigma[k]) ** 2
            d[i, j] = np.sqrt(s)
    return d


def test_distance_matrix_four_robots():
    robots = ("go1", "go2", "mini_cheetah", "a1")
    z = np.stack([morphology.robot_vectors(r)[0] for r in robots])
    d = analysis.robot_distances(robots)
    assert d.shape == (4, 4)
    np.testing.assert_allclose(d, d.T)
    np.testing.assert_allclose(np.diag(d), 0.0)
    assert np.all(d[~np.eye(4, dtype=bool)] > 0)
    np.testing.assert_allclose(d, _numpy_distance(z, np.ones(14)), rtol=1e-12)
    w = np.linspace(0.2, 2.0, 14)
    np.testing.assert_allclose(analysis.robot_distances(robots, weights=w),
                               _numpy_distance(z, w), rtol=1e-12)


def test_distance_weights():
    robots = ("go1", "go2", "mini_cheetah", "a1")
    z = np.stack([morphology.robot_vectors(r)[0] for r in robots])
    d1 = analysis.robot_distances(robots)
    np.testing.assert_allclose(analysis.robot_distances(robots, weights=4.0), 2.0 * d1)
    np.testing.assert_allclose(analysis.robot_distances(robots, weights=np.zeros(14)), 0.0)
    k = morphology.MORPH_INDEX["base_mass"]
    w = np.zeros(14)
    w[k] = 1.0
    only_mass = analysis.robot_distances(robots, weights=w)
    np.testing.assert_allclose(only_mass, np.abs(z[:, None, k] - z[None, :, k]) / z[:, k].std())
    # raising one component's weight never lowers a distance
    w2 = np.ones(14)
    w2[k] = 5.0
    assert np.all(analysis.robot_distances(robots, weights=w2) >= d1 - 1e-12)
    with pytest.raises(ValueError, match="weights"):
        analysis.robot_distances(robots, weights=np.ones(3))


def test_constant_component_contributes_nothing():
    z = np.array([[1.0, 5.0], [2.0, 5.0], [4.0, 5.0]])
    d = analysis.distance_matrix(z)
    np.testing.assert_allclose(d, np.abs(z[:, None, 0] - z[None, :, 0]) / z[:, 0].std())


# ------------------------------------------------------ the policy at the curriculum's bins
def test_opened_commands_and_summary_hand_made():
    """opened_commands: the open bins' ids, their cell centres (vx, vy, wz) and the weights
    renormalised over them; summarise: plain and weighted means, worst bin, the 10 % rule."""
    from types import SimpleNamespace

    from mcarl import curriculum_eval as ce
    from mcarl.curriculum import BinGrid

    grid = BinGrid((3, 1, 2), np.array([0.0, -0.1, -1.0]), np.array([1.5, 0.1, 1.0]))
    open_ = np.array([True, False, False, True, True, False])
    weights = np.array([0.2, 0.5, 0.0, 0.1, 0.1, 0.1])  # closed bins' weights are ignored
    got = ce.opened_commands(grid, SimpleNamespace(open=open_, weights=weights))
    np.testing.assert_array_equal(got["bin_ids"], [0, 3, 4])
    # bin 3 = (ix 1, iy 0, iz 1): vx cell [0.5, 1.0), wz cell [0, 1)
    np.testing.assert_allclose(got["commands"], [[0.25, 0, -0.5], [0.75, 0, 0.5],
                                                  [1.25, 0, -0.5]], atol=1e-12)
    np.testing.assert_allclose(got["prob"], [0.5, 0.25, 0.25])
    with pytest.raises(ValueError, match="no open bin"):
        ce.opened_commands(grid, SimpleNamespace(open=np.zeros(6, bool), weights=weights))
    with pytest.raises(ValueError, match="not a distribution"):
        ce.opened_commands(grid, SimpleNamespace(open=open_, weights=np.zeros(6)))
    rows = [dict(command=[0.25, 0, -0.5], prob=0.5, fall_rate=0.0),
            dict(command=[0.75, 0, 0.5], prob=0.25, fall_rate=0.25),
            dict(command=[1.25, 0, -0.5], prob=0.25, fall_rate=0.05)]
    s = ce.summarise(rows)
    assert s["fall_rate_mean"] == pytest.approx(0.1)
    assert s["fall_rate_weighted"] == pytest.approx(0.075)
    assert s["worst_fall_rate"] == 0.25 and s["worst_command"] == [0.75, 0, 0.5]
    assert s["bins_at_or_above"] == 1 and s["weighted_pass"] and not s["worst_pass"]
    assert "torque_saturation_weighted" not in s and "vibration_weighted" not in s
    # the torque saturation (MuJoCo C rows): weighted by the sampling probabilities, worst bin
    # (not the worst fall rate's bin)
    for r, sat in zip(rows, (0.1, 0.2, 0.6)):
        r["torque_saturation"] = sat
    s = ce.summarise(rows)
    assert s["torque_saturation_weighted"] == pytest.approx(0.5 * 0.1 + 0.25 * 0.2 + 0.25 * 0.6)
    assert s["torque_saturation_max"] == 0.6 and s["torque_saturation_measured"] == 3
    assert s["torque_saturation_max_command"] == [1.25, 0, -0.5]
    # a MuJoCo C bin whose envs all fell too early has none: the others, renormalised
    rows[2]["torque_saturation"] = None
    s = ce.summarise(rows)
    assert s["torque_saturation_weighted"] == pytest.approx((0.5 * 0.1 + 0.25 * 0.2) / 0.75)
    assert s["torque_saturation_max"] == 0.2 and s["torque_saturation_measured"] == 2
    assert s["torque_saturation_max_command"] == [0.75, 0, 0.5]
    # none at all (MJX rows, older reports): no summary of it
    for r in rows:
        r["torque_saturation"] = None
    assert "torque_saturation_weighted" not in ce.summarise(rows)


def test_curriculum_eval_on_the_tiny_run(evaluated, tmp_path):
    """curriculum_eval.evaluate on the real run: one command per open bin of the stored carry
    (its centre), each bin's numbers those of a direct sim2sim.evaluate of that command on the
    same model, files written, the maps mark closed cells; bad input fails before any read."""
    from mcarl import curriculum_eval as ce
    from mcarl import sim2sim

    run, _ = evaluated
    out = str(tmp_path / "ce")
    # (1.2 s after the settle time: the smoothness needs sim2sim.SMOOTH_MIN_S)
    res = ce.evaluate(run["workdir"], robots=("go1", "a1"), num_envs=2, seconds=1.4,
                      settle_seconds=0.2, out_dir=out)
    cur, cs, step = api.load_curriculum(run["workdir"])
    assert res["checkpoint_step"] == step and res["train_robot"] == "go1"
    ids = np.flatnonzero(cs.open)
    for robot in ("go1", "a1"):
        bins = res["robots"][robot]["bins"]
        assert [b["bin_id"] for b in bins] == list(ids)
        np.testing.assert_allclose([b["command"] for b in bins], cur.grid.centers()[ids])
        assert sum(b["prob"] for b in bins) == pytest.approx(1.0)
        assert all(0.0 <= b["fall_rate"] <= 1.0 for b in bins)
    with open(os.path.join(out, "curriculum_eval.json")) as f:
        stored = json.load(f)
    assert stored["robots"]["a1"]["summary"] == res["robots"]["a1"]["summary"]
    md = open(os.path.join(out, "curriculum_eval.md")).read()
    assert md == res["markdown"] == ce.markdown(stored)  # the JSON re-makes the report
    assert "**go1** (the training robot)" in md and "**a1**" in md
    assert md.count("| vx \\ wz |") == 10  # 5 maps per robot
    assert ce.markdown(stored, all_maps="train").count("| vx \\ wz |") == 6  # a1: falls only
    # the maps show the open cells only: as many rows as open vx cells, '.' in closed ones
    n_vx = len({b["command"][0] for b in res["robots"]["go1"]["bins"]})
    fall_map = md.split("Fall rate (vx rows")[1].split("\n\n")[1].splitlines()
    assert len(fall_map) == 2 + n_vx
    # the last open bin alone, directly: the same numbers (same models, seed and settings;
    # the policy's float32 batch is another size, so its actions differ in the last bits)
    policy = api.load_policy(run["workdir"])
    term = policy.config.env.termination
    settings = ev.Settings(robots=("a1",), speeds=(0.0,), num_envs=2, seconds=1.4,
                           settle_seconds=0.2, backend="mujoco")
    (direct,) = sim2sim.evaluate(
        policy, ev.mujoco_models(settings, policy.config.env),
        [tuple(cur.grid.centers()[ids[-1]])], num_envs=2, seconds=1.4, settle_seconds=0.2,
        seed=0, min_height=term.min_base_height, max_tilt_deg=float(np.degrees(term.max_tilt)),
        contact_bodies=tuple(term.contact_bodies))
    last = res["robots"]["a1"]["bins"][-1]
    assert last["speed_mean"] == pytest.approx(direct.commands[0].speed_mean, abs=1e-6)
    assert last["yaw_rate_error"] == pytest.approx(direct.commands[0].yaw_rate_error, abs=1e-6)
    assert last["fall_rate"] == direct.commands[0].fall_rate
    assert last["vibration"] == pytest.approx(direct.commands[0].vibration, abs=1e-6)
    assert last["target_rate"] == pytest.approx(direct.commands[0].target_rate, abs=1e-6)
    s = res["robots"]["a1"]["summary"]
    vib = [b["vibration"] for b in res["robots"]["a1"]["bins"]]
    assert s["vibration_max"] == max(vib) and min(vib) <= s["vibration_weighted"] <= max(vib)
    assert "- vibration (share of the joint-velocity power above 10 Hz): weighted" in md
    assert last["torque_saturation"] == pytest.approx(direct.commands[0].torque_saturation,
                                                      abs=1e-12)
    sat = [b["torque_saturation"] for b in res["robots"]["a1"]["bins"]]
    assert all(0.0 <= x <= 1.0 for x in sat)
    assert s["torque_saturation_max"] == max(sat)
    assert min(sat) <= s["torque_saturation_weighted"] <= max(sat)
    assert "- torque at limit (the most saturated motor's share of the time): weighted" in md
    assert "Torque at limit (the most saturated motor's share" in md
    # a (vx, wz) cell whose bins have no saturation (every env fell too early): '-' in its
    # map, the summary over the bins measured
    one = json.loads(json.dumps(stored))
    bins = one["robots"]["a1"]["bins"]
    cx, cz = bins[0]["command"][0], bins[0]["command"][2]
    gone = [b for b in bins if b["command"][0] == cx and b["command"][2] == cz]
    for b in gone:
        b["torque_saturation"] = None
    one["robots"]["a1"]["summary"] = ce.summarise(bins)
    md1 = ce.markdown(one).split("**a1**")[1]
    tmap = md1.split("Torque at limit (the most saturated")[1].split("\n\n")[1]
    assert " - |" in tmap or "| - " in tmap, tmap
    if len(gone) < len(bins):
        assert f"over the {len(bins) - len(gone)} of {len(bins)} bins measured" in md1
    # a report written before the smoothness and the saturation were measured still renders,
    # without them
    for rr in stored["robots"].values():
        for b in rr["bins"]:
            del b["target_rate"], b["vibration"], b["torque_saturation"]
        rr["summary"] = ce.summarise(rr["bins"])
    assert "vibration" not in ce.summarise(stored["robots"]["a1"]["bins"])
    md_old = ce.markdown(stored)
    assert md_old.count("| vx \\ wz |") == 6 and "Vibration" not in md_old
    assert "Torque at limit" not in md_old and "torque at limit" not in md_old
    # bad numbers and robots fail before any path is read; a curriculum without bins to open
    # before any checkpoint is
    with pytest.raises(ValueError, match="eval.robots: unknown robot 'b2'"):
        ce.evaluate(str(tmp_path / "no_such_run"), robots=("b2",))
    with pytest.raises(ValueError, match="eval.num_envs"):
        ce.evaluate(str(tmp_path / "no_such_run"), num_envs=0)
    uniform = tmp_path / "uniform_run"
    (uniform / "checkpoints").mkdir(parents=True)  # empty: nothing to restore
    with open(os.path.join(run["workdir"], "config.json")) as f:
        cfg = json.load(f)
    cfg["curriculum"]["kind"] = "uniform"
    (uniform / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="curriculum.kind: 'uniform' opens no command bins"):
        ce.evaluate(str(uniform))


def test_curriculum_eval_mjx_backend_wiring(evaluated, tmp_path, monkeypatch):
    """backend='mjx' on the real run's carry and policy, with api.rollout_robots replaced by a
    made-up trajectory (the rollout itself is tests/test_api.py's): one call for all robots,
    commands bin-major (num_envs rows per open bin, the bin's centre), env j of every bin
    reset from key j of PRNGKey(0), and each bin's numbers those of its own rows (a fall in
    env 1 of every other bin, speeds and yaw rates the rows' own, joints shaking at 20 Hz in
    every other bin and swinging at 2 Hz in the rest); mjx-only bad input."""
    from types import SimpleNamespace

    from mcarl import curriculum_eval as ce

    run, _ = evaluated
    cur, cs, _ = api.load_curriculum(run["workdir"])
    ids = np.flatnonzero(cs.open)
    n, T, dt = 3, 70, 0.02  # 1.2 s after the settle time: smoothness measured
    calls = []

    def fake(policy, robots, *, commands, num_envs, steps, key, env_config, obs_keys):
        calls.append(dict(robots=robots, commands=np.asarray(commands), num_envs=num_envs,
                          steps=steps, key=np.asarray(key)))
        N = len(commands)
        out = {}
        for r_i, robot in enumerate(robots):
            lin = np.zeros((T, N, 3))
            lin[..., 0] = 0.5 * commands[:, 0] + 0.1 * r_i  # per robot
            lin[..., 1] = 0.02
            ang = np.zeros((T, N, 3))
            ang[..., 2] = commands[:, 2] + 0.3
            term = np.zeros((T, N))
            dones = np.zeros((T, N))
            for b in range(0, N // n, 2):  # env 1 of bins 0, 2, 4, ... falls at t = 30
                term[30, b * n + 1] = dones[30, b * n + 1] = 1
            quat = np.zeros((T, N, 4))
            quat[..., 0] = 1.0
            hz = np.where(np.arange(N) // n % 2 == 1, 20.0, 2.0)  # odd bins shake
            qvel = np.zeros((T, N, 18))
            qvel[..., 6:] = np.sin(2 * np.pi * hz[None, :, None] * dt * np.arange(T)[
                :, None, None])
            out[robot] = SimpleNamespace(base_lin_vel=lin, base_ang_vel=ang, dones=dones,
                                         terminated=term, qpos=np.concatenate(
                                             [np.zeros((T, N, 3)), quat], -1), dt=dt,
                                         qvel=qvel, actions=np.zeros((T, N, 12)))
        return out

    monkeypatch.setattr(api, "rollout_robots", fake)
    res = ce.evaluate(run["workdir"], robots=("go1", "a1"), num_envs=n, seconds=T * dt,
                      settle_seconds=0.2, backend="mjx", out_dir=str(tmp_path / "mjx"))
    (call,) = calls
    assert call["robots"] == ("go1", "a1") and call["num_envs"] == n * len(ids)
    assert call["steps"] == T
    np.testing.assert_allclose(call["commands"],
                               np.repeat(cur.grid.centers()[ids], n, axis=0), atol=1e-6)
    want_keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), n))
    np.testing.assert_array_equal(call["key"], np.tile(want_keys, (len(ids), 1)))
    assert res["backend"] == "mjx" and "in MJX, the training simulator" in res["markdown"]
    for r_i, robot in enumerate(("go1", "a1")):
        for b, row in enumerate(res["robots"][robot]["bins"]):
            vx, _, wz = cur.grid.centers()[ids[b]]
            assert row["bin_id"] == ids[b]
            assert row["fall_rate"] == pytest.approx(1 / n if b % 2 == 0 else 0.0)
            # (the falling env fell at t = 30, after the settle time: its speed counts up to it)
            assert row["speed_mean"] == pytest.approx(0.5 * vx + 0.1 * r_i, abs=1e-6)
            assert row["vy_mean"] == pytest.approx(0.02)
            assert row["yaw_rate_error"] == pytest.approx(0.3, abs=1e-6)
            assert row["target_rate"] == pytest.approx(0.0)  # zero actions
            assert (row["vibration"] > 0.9) if b % 2 else (row["vibration"] < 0.1)
            assert row["torque_saturation"] is None  # MuJoCo C only
        assert "torque_saturation_weighted" not in res["robots"][robot]["summary"]
    assert "orque at limit" not in res["markdown"]
    assert os.path.isfile(tmp_path / "mjx" / "curriculum_eval.json")
    with pytest.raises(ValueError, match="backend: 'brax'; allowed"):
        ce.evaluate(run["workdir"], backend="brax")
    with pytest.raises(ValueError, match="threads: MuJoCo C's worker threads"):
        ce.evaluate(run["workdir"], backend="mjx", threads=2)


def test_curriculum_map_hand_made():
    """_map on a 3 x 1 x 2 grid: vx rows high first, wz columns, '.' in a closed cell, columns
    and rows with no open bin left out."""
    from mcarl import curriculum_eval as ce

    grid = dict(n_bins=[3, 1, 2], low=[0.0, -0.1, -1.0], high=[1.5, 0.1, 1.0])
    # bins (ix, iz): 0 = (0, 0), 1 = (0, 1), 3 = (1, 1); vx cell 2 has none open
    rows = [dict(bin_id=0, v=0.25), dict(bin_id=1, v=0.5), dict(bin_id=3, v=1.0)]
    assert ce._map(rows, grid, "v", ".2f") == [
        "| vx \\ wz | -0.50 | +0.50 |", "|---|---|---|",
        "| 0.75 | . | 1.00 |",
        "| 0.25 | 0.25 | 0.50 |"]
    assert ce._map(rows[1:], grid, "v", ".1f") == [
        "| vx \\ wz | +0.50 |", "|---|---|", "| 0.75 | 1.0 |", "| 0.25 | 0.5 |"]


# ---------------------------------------------------------------------------------- launchers
def _launch(script, *args):
    env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, os.path.join(ROOT, "launch", script), *args],
                          env=env, capture_output=True, text=True, timeout=300)


def test_plot_script_writes_pngs(evaluated):
    run, _ = evaluated
    out = _launch("plot.py", f"--run={run['workdir']}")
    assert out.returncode == 0, out.stderr[-2000:]
    plots = os.path.join(run["workdir"], "plots")
    for f in ("training.png", "eval_sweep.png", "morph_distance.png"):
        p = os.path.join(plots, f)
        assert os.path.isfile(p) and os.path.getsize(p) > 5000, f


def test_evaluate_script_compares_runs(evaluated, tmp_path):
    run, _ = evaluated
    out = _launch("evaluate.py", f"--runs={run['workdir']},{run['workdir']}", "--reuse",
                  f"--out={tmp_path}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Go1 (Train)" in out.stdout and "D_weighted" in out.stdout
    for f in ("table.md", "table.csv", "transfer.csv", "transfer_loss.png", "distance.png"):
        assert os.path.isfile(tmp_path / f), f
    assert "| Robot | cmd vx (m/s) |" in out.stdout  # the sweep tables of the reused evals
    with open(tmp_path / "table.md") as f:
        md = f.read()
    assert md.count("### Sweep: ") == 2 and "| Go1 | 0.00 | " in md
    with open(tmp_path / "transfer.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and {r["robot"] for r in rows} == {"go2", "mini_cheetah", "a1"}


def test_mujoco_backend(evaluated, tmp_path):
    """backend='mujoco': the same sweep in MuJoCo C. Its rows are the rows of one direct
    sim2sim.evaluate call over every speed on the same models (the chunked sweep and the
    per-env conversion lose nothing), in the MJX rows' format, with the backend recorded; the
    zero-action policy, the noisy setting, the teacher path and the per-robot path are
    refused by name; and on this (3-iteration) policy the two simulators give the same
    standing speeds and falls at every command within the tolerances below."""
    from mcarl import sim2sim

    run, mjx_res = evaluated
    out = str(tmp_path / "eval_c")
    res = ev.evaluate(run["workdir"], backend="mujoco", out_dir=out, **TINY)
    assert res.meta["backend"] == "mujoco" and res.settings.backend == "mujoco"
    with open(os.path.join(out, "eval.json")) as f:
        assert json.load(f)["backend"] == "mujoco"
    assert [(r["robot"], r["cmd_vx"]) for r in res.sweep] == [
        (rb, v) for rb in ROBOTS for v in SPEEDS]
    assert all(set(ev.SWEEP_FIELDS) <= set(r) for r in res.sweep)
    policy = api.load_policy(run["workdir"])
    models = ev.mujoco_models(res.settings, policy.config.env)
    term = policy.config.env.termination  # the env's fall tests, trunk / hip contact included
    direct = sim2sim.evaluate(policy, models, commands=list(SPEEDS), num_envs=2, seconds=1.0,
                              settle_seconds=0.2, seed=0, min_height=term.min_base_height,
                              max_tilt_deg=float(np.degrees(term.max_tilt)),
                              contact_bodies=tuple(term.contact_bodies))
    for robot, r in zip(ROBOTS, direct):
        rows = [x for x in res.sweep if x["robot"] == robot]
        for row, c in zip(rows, r.commands):
            assert row["speed_mean"] == pytest.approx(c.speed_mean, abs=1e-12)
            assert row["fall_rate"] == c.fall_rate
            assert row["vy_mean"] == pytest.approx(c.vy_mean, abs=1e-12)
            assert row["heading_change_deg"] == pytest.approx(c.heading_change_deg, abs=1e-9)
            assert row["tracking_error"] == pytest.approx(np.mean(c.per_env["error"]),
                                                          abs=1e-12)
            assert row["time_to_fall_s"] == (None if c.time_to_fall_s is None else
                                             pytest.approx(c.time_to_fall_s, abs=1e-12))
            assert (row["fall_causes"] or "-") == sim2sim.causes_text(c.fall_causes)
    # the same policy in the two simulators (different initial joint-noise draws)
    for a, b in zip(res.sweep, mjx_res.sweep):
        assert a["fall_rate"] == b["fall_rate"], (a, b)
        assert abs(a["speed_mean"] - b["speed_mean"]) < 0.05, (a, b)
    s = res.settings
    with pytest.raises(ValueError, match="noisy=True needs backend='mjx'"):
        dataclasses.replace(s, noisy=True).validate()
    with pytest.raises(ValueError, match="eval.backend: 'bullet'"):
        dataclasses.replace(s, backend="bullet").validate()
    with pytest.raises(ValueError, match="needs a policy"):
        ev.evaluate_policy(None, s)
    with pytest.raises(ValueError, match="per_robot"):
        ev.evaluate_policy(policy, s, per_robot=True)
    with pytest.raises(ValueError, match="needs backend='mjx'"):
        ev.evaluate(run["workdir"], backend="mujoco", policy_path="teacher", write=False, **TINY)


def test_latency_setting(evaluated, tmp_path):
    """eval.latency: in MuJoCo C the sweep's rows are those of one direct sim2sim.evaluate call
    with that latency (and not the 0 ms rows), written to <run>/eval_latency_10ms with the
    latency in eval.json; in MJX the evaluation env's latency factor is pinned to it (the
    nominal factor the env then applies is the latency; tests/test_sim2sim.py shows the env at
    a pinned 10 ms matches MuJoCo C at 10 ms); more than one policy step, in the settings or
    the run config, fails naming the field before anything is built."""
    from mcarl import config as mcfg
    from mcarl import sim2sim
    from mcarl.envs import factors

    run, _ = evaluated
    tiny = dict(TINY, robots=("go1", "a1"), speeds_per_call=0)  # one call: the direct batch
    res = ev.evaluate(run["workdir"], backend="mujoco", latency=0.01, **tiny)
    # the run's own backend is MJX (test scale): MuJoCo C's files get the backend's name
    assert res.out_dir == os.path.join(run["workdir"], "eval_latency_10ms_mujoco")
    with open(os.path.join(res.out_dir, "eval.json")) as f:
        assert json.load(f)["settings"]["latency"] == 0.01
    res0 = ev.evaluate(run["workdir"], backend="mujoco", write=False, **tiny)
    policy = api.load_policy(run["workdir"])
    models = ev.mujoco_models(res.settings, policy.config.env)
    direct = sim2sim.evaluate(policy, models, commands=list(SPEEDS), num_envs=2, seconds=1.0,
                              settle_seconds=0.2, seed=0, latency=0.01,
                              **ev.mujoco_fall_tests(policy.config.env))
    moved = 0.0
    for robot, r in zip(("go1", "a1"), direct):
        rows = [x for x in res.sweep if x["robot"] == robot]
        rows0 = [x for x in res0.sweep if x["robot"] == robot]
        for row, row0, c in zip(rows, rows0, r.commands):
            assert row["speed_mean"] == pytest.approx(c.speed_mean, abs=1e-12)
            assert row["fall_rate"] == c.fall_rate
            assert row["yaw_rate_error"] == pytest.approx(c.yaw_rate_error, abs=1e-12)
            moved = max(moved, abs(row["speed_mean"] - row0["speed_mean"]))
    assert moved > 1e-4, moved  # the latency reached the rollouts

    s = dataclasses.replace(res.settings, backend="mjx")
    env = ev.eval_env_config("go1", policy.config.env, s)
    assert tuple(env.factors.latency) == (0.01, 0.01) and not env.factors.randomize
    got = factors.nominal(factors.ranges_from_config(env.factors))["latency"]
    assert float(got) == pytest.approx(0.01)
    assert int(factors.latency_substeps(got, env.sim_dt)) == 2  # 10 ms at 5 ms steps
    assert tuple(ev.eval_env_config("go1", policy.config.env, res0.settings).factors.latency) \
        == tuple(policy.config.env.factors.latency)  # None: the run's own range
    for backend in ("mjx", "mujoco"):
        with pytest.raises(ValueError, match="eval.latency: 0.05 s is more than one policy"):
            ev.evaluate_policy(policy, dataclasses.replace(s, backend=backend, latency=0.05))
        # 2.5 ms at 5 ms physics steps would run as 0 ms: refused, the allowed values named
        with pytest.raises(ValueError, match=r"0.0025 s is not a whole number of physics "
                                             r"steps \(sim_dt 0.005 s\); allowed 0, 0.005, "):
            ev.evaluate_policy(policy, dataclasses.replace(s, backend=backend, latency=0.0025))
    with pytest.raises(ValueError, match="eval.latency: the student path only"):
        ev.evaluate(run["workdir"], policy_path="teacher", latency=0.01, write=False, **tiny)
    # None: MuJoCo C runs the env's nominal latency, 0 clipped into the factor's range
    assert ev.nominal_latency(policy.config.env) == 0.0
    shifted = copy.deepcopy(policy.config.env)
    shifted.factors.latency = (0.005, 0.02)
    assert ev.nominal_latency(shifted) == 0.005
    c = copy.deepcopy(policy.config)
    c.eval.latency = 0.05
    with pytest.raises(ValueError, match="eval.latency"):
        mcfg.validate(c)


def test_smoothness_in_both_backends(evaluated):
    """The sweep's PD-target rate and vibration (over each env's valid window): the MJX rows
    equal a NumPy recomputation from the evaluation's own rollout (the RMS step change of the
    clipped actions x the spec's action scales, hip scale on the hips; the share of the
    joint-velocity FFT power above 10 Hz), the MuJoCo C rows are sim2sim's, and the two
    simulators agree on this policy; windows under 1 s (TINY's 0.8 s) give None."""
    from mcarl import sim2sim
    from mcarl import systems

    run, res = evaluated
    assert all(r["vibration"] is None and r["target_rate"] is None for r in res.sweep)
    assert "vibration" not in ev.sweep_markdown(res.sweep)
    pol = api.load_policy(run["workdir"])
    s = dataclasses.replace(res.settings, speeds=(0.5,), seconds=1.6, speeds_per_call=0)
    rows = ev.evaluate_policy(pol, s)
    base = copy.deepcopy(pol.config.env)
    base.collisions = "all"
    env_cfg = api.env_config_for("go1", base, episode_seconds=1.6 + 0.04)
    cmd = np.zeros((2, 3), np.float32)
    cmd[:, 0] = 0.5
    tr = jax.device_get(api.rollout_robots(
        pol, ROBOTS, commands=cmd, num_envs=2, steps=80,
        key=jax.random.split(jax.random.PRNGKey(0), 2), env_config=env_cfg, obs_keys=())["go1"])
    spec = systems.get_spec("go1")
    scale = np.array([spec.action_scale * (spec.hip_scale if k % 3 == 0 else 1.0)
                      for k in range(12)])
    t0, rates, vibs = 10, [], []
    for i in range(2):
        ends = np.flatnonzero(tr.dones[:, i])
        stop = ends[0] if len(ends) else 80
        assert (stop - t0) * 0.02 >= 1.0
        target = np.clip(tr.actions[t0:stop, i], -100, 100) * scale
        rates.append(np.sqrt(np.mean(np.diff(target, axis=0) ** 2)))
        qd = tr.qvel[t0:stop, i, 6:18]
        p = (np.abs(np.fft.rfft(qd - qd.mean(0), axis=0)) ** 2).sum(1)
        vibs.append(p[np.fft.rfftfreq(len(qd), 0.02) > 10.0].sum() / p.sum())
    row = [r for r in rows if r["robot"] == "go1"][0]
    assert row["target_rate"] == pytest.approx(np.mean(rates), rel=1e-5)
    assert row["vibration"] == pytest.approx(np.mean(vibs), rel=1e-5)
    c_rows = ev.evaluate_policy(pol, dataclasses.replace(s, backend="mujoco"))
    models = ev.mujoco_models(s, pol.config.env)
    term = pol.config.env.termination
    direct = sim2sim.evaluate(pol, models, commands=[0.5], num_envs=2, seconds=1.6,
                              settle_seconds=s.settle_seconds, seed=0,
                              min_height=term.min_base_height,
                              max_tilt_deg=float(np.degrees(term.max_tilt)),
                              contact_bodies=tuple(term.contact_bodies))
    for a, b, r in zip(rows, c_rows, direct):
        assert b["vibration"] == pytest.approx(r.commands[0].vibration, abs=1e-12)
        assert b["target_rate"] == pytest.approx(r.commands[0].target_rate, abs=1e-12)
        assert 0.0 <= a["vibration"] <= 1.0 and a["target_rate"] > 0
        # measured: vibration 0.049-0.090 within 0.007, target rate within 0.6 %
        assert abs(a["vibration"] - b["vibration"]) < 0.03, (a, b)
        assert a["target_rate"] == pytest.approx(b["target_rate"], rel=0.05), (a, b)
        # torque saturation: MuJoCo C only (sim2sim's per-env shares; MJX has none)
        assert a["torque_saturation"] is None and a["saturated_joint"] is None
        c = r.commands[0]
        assert b["torque_saturation"] == pytest.approx(c.torque_saturation, abs=1e-12)
        shares = c.per_env["torque_saturation"]
        worst = int(np.nanargmax(np.asarray(shares, np.float64)))
        assert b["saturated_joint"] == c.per_env["saturated_joint"][worst]
    md = ev.sweep_markdown(rows)
    assert "| vibration |" in md.splitlines()[0]
    assert "torque at limit" not in md and "torque at limit" in ev.sweep_markdown(c_rows)
