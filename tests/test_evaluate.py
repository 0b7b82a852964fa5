"""Evaluation (mcarl/evaluate.py), morphology distance (mcarl/analysis.py), plots (launch/).

* ``evaluate()`` on the real 3-iteration run of tests/test_api.py (tiny eval: 2 speeds, 2 envs,
  1 s) writes the Table 3 markdown / CSV with all four robots, and its go1 numbers equal a
  NumPy recomputation from a direct ``rollout`` of the loaded policy;
* the per-env statistics against hand-made trajectories; the headline rule;
* D_weighted against a NumPy loop written here; symmetry, zero diagonal, weights;
* launch/plot.py and launch/evaluate.py --runs write PNGs.
"""
import csv
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from mcarl import analysis, api
from mcarl import evaluate as ev
from mcarl.systems import morphology

from test_api import tiny_run  # noqa: E402  (shared 3-iteration training run)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = dict(speeds=(0.5, 1.0), num_envs=2, seconds=1.0, settle_seconds=0.2)


@pytest.fixture(scope="session")
def evaluated():
    run = tiny_run()
    return run, ev.evaluate(run["workdir"], **TINY)


def test_evaluate_writes_table3(evaluated):
    run, res = evaluated
    out = os.path.join(run["workdir"], "eval")
    assert res.out_dir == out
    for f in ("sweep.csv", "table.csv", "table.md", "eval.json"):
        assert os.path.isfile(os.path.join(out, f)), f
    with open(os.path.join(out, "table.md")) as f:
        md = f.read()
    lines = md.strip().splitlines()
    assert lines[0] == ("| Variant | Inputs | Curriculum | Go1 (Train) | Go2 | Mini Cheetah "
                        "| A1 |")
    row = [c.strip() for c in lines[2].strip("|").split("|")]
    assert row[:3] == ["P3", "state + morph", "HACL"]
    for cell in row[3:]:
        mean, std = cell.split(" ± ")
        assert np.isfinite(float(mean)) and float(std) >= 0
    sweep = ev.read_csv(os.path.join(out, "sweep.csv"))
    assert [(r["robot"], r["cmd_vx"]) for r in sweep] == [
        (rb, v) for rb in ("go1", "go2", "mini_cheetah", "a1") for v in (0.5, 1.0)]
    for r in sweep:
        assert 0 <= r["fall_rate"] <= 1 and r["num_envs"] == 2 and r["tracking_error"] >= 0
    table = ev.read_csv(os.path.join(out, "table.csv"))
    assert [r["robot"] for r in table] == ["go1", "go2", "mini_cheetah", "a1"]
    assert all(r["train_robot"] == "go1" for r in table)


def test_evaluate_matches_numpy_recomputation(evaluated):
    run, res = evaluated
    pol = api.load_policy(run["workdir"])
    cmd = np.zeros((4, 3), np.float32)
    cmd[:, 0] = [0.5, 0.5, 1.0, 1.0]
    env_cfg = api.env_config_for("go1", pol.config.env, episode_seconds=1.0 + 0.04)
    tr = jax.device_get(api.rollout(pol, "go1", commands=cmd, num_envs=4, steps=50,
                                    key=jax.random.PRNGKey(0), env_config=env_cfg, obs_keys=()))
    t0 = 10  # 0.2 s / 0.02 s
    for k, v in enumerate((0.5, 1.0)):
        speeds, errs, fells = [], [], []
        for i in (2 * k, 2 * k + 1):
            ends = np.flatnonzero(tr.dones[:, i])
            stop = ends[0] if len(ends) else 50
            vx = tr.base_lin_vel[t0:stop, i, 0]
            speeds.append(vx.mean() if len(vx) else 0.0)
            errs.append(np.abs(vx - v).mean() if len(vx) else v)
            fells.append(tr.terminated[:, i].any())
        row = [r for r in res.sweep if r["robot"] == "go1" and r["cmd_vx"] == v][0]
        assert row["speed_mean"] == pytest.approx(np.mean(speeds), abs=1e-6)
        assert row["speed_std"] == pytest.approx(np.std(speeds), abs=1e-6)
        assert row["tracking_error"] == pytest.approx(np.mean(errs), abs=1e-6)
        assert row["fall_rate"] == pytest.approx(np.mean(fells))


def test_per_env_stats_hand_made():
    T, dt = 10, 0.1
    vx = np.tile(np.arange(T, dtype=float)[:, None], (1, 3))  # vx_t = t
    dones = np.zeros((T, 3))
    term = np.zeros((T, 3))
    dones[6, 1] = term[6, 1] = 1  # env 1 falls at step 6 (state 6 is already reset)
    dones[1, 2] = term[1, 2] = 1  # env 2 falls before the settle time (0.3 s = step 3)
    speed, err, fell, n = ev.per_env_stats(vx, dones, term, np.array([4.0, 4.0, 2.0]), dt, 0.3)
    np.testing.assert_allclose(speed, [np.mean(np.arange(3, 10)), np.mean([3, 4, 5]), 0.0])
    np.testing.assert_allclose(err, [np.mean(np.abs(np.arange(3, 10) - 4)), 2 / 3, 2.0])
    np.testing.assert_array_equal(fell, [False, True, True])
    np.testing.assert_array_equal(n, [7, 3, 0])


def test_headline_rule():
    rows = [dict(cmd_vx=v, speed_mean=s, speed_std=0.1, fall_rate=f) for v, s, f in
            ((1.0, 0.9, 0.0), (2.0, 1.8, 0.25), (3.0, 1.0, 0.5), (4.0, 0.2, 1.0))]
    h = ev.headline(rows)
    assert h["at_cmd_vx"] == 2.0 and h["speed_mean"] == 1.8 and h["fall_rate"] == 0.25
    h = ev.headline(rows, max_fall_rate=0.6)
    assert h["at_cmd_vx"] == 3.0 and h["max_speed_mean"] == 1.8
    none = ev.headline([dict(r, fall_rate=0.9) for r in rows])
    assert none["speed_mean"] == 0.0 and none["speed_std"] == 0.0 and none["at_cmd_vx"] is None


def test_bad_eval_settings():
    with pytest.raises(ValueError, match="eval.robots"):
        ev.Settings(("spot",), (1.0,), 2, 1.0, 0.2).validate()
    with pytest.raises(ValueError, match="settle_seconds"):
        ev.Settings(("go1",), (1.0,), 2, 1.0, 1.0).validate()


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
    with open(tmp_path / "transfer.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and {r["robot"] for r in rows} == {"go2", "mini_cheetah", "a1"}
