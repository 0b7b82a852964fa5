"""launch/ablation.py's table from run dirs on disk (no training: synthetic eval.json files).

The Table 3 cell of a variant is mean ± std over its seeds' cells; a variant trained by an
earlier invocation keeps its row when a later invocation runs other variants; one not trained
yet is "pending"; the paper's values stand in brackets.
"""
import argparse
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "launch"))
import ablation  # noqa: E402

ROBOTS = ("go1", "go2", "mini_cheetah", "a1")


def _eval_json(path, cells, falls):
    """An eval.json with one Table 3 row per robot and a 0.5 / 1.0 / 1.5 m/s sweep."""
    os.makedirs(path)
    table = [dict(robot=r, speed_mean=c, max_speed_mean=c + 0.5) for r, c in zip(ROBOTS, cells)]
    sweep = [dict(robot=r, cmd_vx=v, fall_rate=f if v == 1.0 else 0.0)
             for r, f in zip(ROBOTS, falls) for v in (0.0, 0.5, 1.0, 1.5)]
    with open(os.path.join(path, "eval.json"), "w") as f:
        json.dump(dict(table=table, sweep=sweep), f)


def test_table_from_runs_on_disk(tmp_path, capsys):
    root = str(tmp_path)
    _eval_json(os.path.join(root, "p3", "eval_seed0"), (1.0, 0.5, 0.2, 0.0), (0, 0, 0.5, 1))
    _eval_json(os.path.join(root, "p3", "eval_seed1"), (0.6, 0.1, 0.0, 0.4), (0, 0.25, 1, 0))
    _eval_json(os.path.join(root, "p0", "eval_seed0"), (0.3, 0.3, 0.3, 0.3), (0, 0, 0, 0))
    with open(os.path.join(root, "p3", "train_done.json"), "w") as f:
        json.dump(dict(variant="p3", train_s=1200.0), f)
    with open(os.path.join(root, "p0", "train_done.json"), "w") as f:
        json.dump(dict(variant="p0", train_s=600.0, resumed_from=50), f)
    # a later invocation for P4 only (nothing of it on disk yet)
    ablation.main(["--root", root, "--variants", "p4", "--table_only", "--grid_cells", ""])
    with open(os.path.join(root, "table.md")) as f:
        md = f.read()
    rows = {}
    for ln in md.splitlines():  # the first table (Table 3 cells) comes first
        if ln.startswith("| P"):
            rows.setdefault(ln.split("|")[1].strip(), [c.strip() for c in ln.strip("|").split("|")])
    assert set(rows) >= {"P3", "P0", "P4"}
    p3 = rows["P3"]
    assert p3[3] == "2"
    m, s = np.mean([1.0, 0.6]), np.std([1.0, 0.6])
    assert p3[4] == f"{m:.2f} ± {s:.2f} [5.98 ± 0.2]"  # Go1, the paper's P3 value in brackets
    assert p3[6].startswith("0.10 ± 0.10")  # Mini Cheetah (0.2, 0.0)
    assert rows["P0"][3] == "1" and rows["P0"][4].startswith("0.30 ± 0.00")
    assert rows["P4"][4].startswith("pending")
    # worst fall rate at 0.5-1.5 m/s, mean over seeds: Mini Cheetah (0.5 + 1) / 2 under P3
    falls = [ln for ln in md.splitlines() if ln.startswith("| P3 | ") and "%" in ln][0]
    assert "| 75% |" in falls
    # the fastest speed before the first failing command, mean ± std over seeds
    best = [ln for ln in md.splitlines() if ln.startswith("| P3 | ") and "[" not in ln
            and "%" not in ln][0]
    assert best.split("|")[2].strip() == f"{np.mean([1.5, 1.1]):.2f} ± {np.std([1.5, 1.1]):.2f}"
    assert "P3 20 min" in md  # the training wall time from train_done.json
    assert "P0 10 min (from iteration 50, resumed" in md
    assert "P3" in capsys.readouterr().out


def test_relative_root_is_the_callers(tmp_path, monkeypatch):
    """The steps run as subprocesses in the repository root; a relative --root names a
    directory under the caller's cwd, so every step is handed that absolute path."""
    monkeypatch.chdir(tmp_path)
    want = os.path.join(str(tmp_path), "rel", "abl", "p0")
    cmds = []

    def fake_run(cmd):  # records the step; makes the dir the real train step would
        cmds.append(cmd)
        os.makedirs(want, exist_ok=True)

    monkeypatch.setattr(ablation, "_run", fake_run)
    ablation.main(["--root", "rel/abl", "--variants", "p0", "--num_seeds", "1",
                   "--grid_cells", ""])
    assert "--validate_only" in cmds[0] and f"--workdir={want}" in cmds[0]  # the config check
    assert f"--workdir={want}" in cmds[1] and "--validate_only" not in cmds[1]  # train
    assert want in cmds[2]                          # evaluate
    assert os.path.isfile(os.path.join(str(tmp_path), "rel", "abl", "table.md"))


def test_grid_reruns_only_when_cells_are_missing(tmp_path, monkeypatch):
    """A seed's grid.json with every cell asked for is kept; one lacking a cell asked for (cells
    added since it was written) is made again with its own cells and the new ones; one cut off
    mid-write is made again."""
    wd = str(tmp_path / "p3")
    for s, cells in ((0, ["nominal", "latency_20ms"]), (1, ["damping_0", "nominal"])):
        os.makedirs(os.path.join(wd, f"robustness_seed{s}"))
        with open(os.path.join(wd, f"robustness_seed{s}", "grid.json"), "w") as f:
            json.dump(dict(cells={c: {} for c in cells}), f)
    os.makedirs(os.path.join(wd, "robustness_seed2"))
    with open(os.path.join(wd, "robustness_seed2", "grid.json"), "w") as f:
        f.write('{"cells": {"nomi')
    cmds = []
    monkeypatch.setattr(ablation, "_run", cmds.append)
    args = argparse.Namespace(num_seeds=3, grid_cells="nominal, latency_20ms")
    ablation.grid("p3", wd, args)
    assert len(cmds) == 2
    assert "--train_seed=1" in cmds[0] and "--cells=damping_0,nominal,latency_20ms" in cmds[0]
    assert "--train_seed=2" in cmds[1] and "--cells=nominal,latency_20ms" in cmds[1]


def test_latency_evaluations_named_and_resumed(tmp_path, monkeypatch):
    """--eval_latencies: every seed is evaluated at each latency into
    eval_latency_<ms>ms_seed<s> (mcarl.evaluate.eval_dir_name's name), those already there
    skipped; bad values are refused naming the flag."""
    from mcarl import evaluate as ev

    for lat in (0.0, 0.01, 0.0025, 0.02, 0.015):
        for s in (0, 3):
            assert ablation.latency_dir(lat, s) == ev.eval_dir_name("student", None, lat, s)
    wd = str(tmp_path / "p3")
    for d in ("eval_seed0", "eval_seed1", "eval_latency_10ms_seed1"):
        os.makedirs(os.path.join(wd, d))
        open(os.path.join(wd, d, "eval.json"), "w").close()
    cmds = []
    monkeypatch.setattr(ablation, "_run", cmds.append)
    args = argparse.Namespace(num_seeds=2, eval_latencies="0.01, 0.02", eval_backend="mujoco")
    ablation.evaluate("p3", wd, args)
    got = [(c[-3].rsplit(os.sep, 1)[1], c[-1]) for c in cmds]
    assert got == [("eval_latency_10ms_seed0", "0.01"), ("eval_latency_20ms_seed0", "0.02"),
                   ("eval_latency_20ms_seed1", "0.02")]
    for bad in ("-0.01", "10ms", "inf"):
        with pytest.raises(ValueError, match="--eval_latencies"):
            ablation.parse_latencies(bad)
    assert ablation.parse_latencies("") == []
    # the table's command line names the flag
    table_root = str(tmp_path / "table")
    os.makedirs(table_root)
    a = argparse.Namespace(root=table_root, scale="quickstart", num_seeds=2, seed=0,
                           total_env_steps=0, override=[], eval_latencies="0.01, 0.020")
    assert " --eval_latencies=0.01,0.02`" in ablation.write_table(table_root, ["p3"], a)


def test_validate_only_refuses_a_latency_longer_than_the_policy_step(tmp_path):
    """launch/train.py --validate_only (what ablation.py runs before training): the config and
    its overrides checked, nothing built; eval.latency over one policy step fails naming it;
    the workdir is checked as the launch would find it: a fresh start over an earlier run's
    checkpoints is refused, a --resume with another training field fails naming it, with
    the started config (an eval field changed) it passes; nothing is written."""
    import subprocess

    from mcarl import checkpoint as ckpt
    from mcarl import config as mcfg

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    wd = tmp_path / "run"
    base = [sys.executable, os.path.join(root, "launch", "train.py"),
            "--config=" + os.path.join(root, "configs", "p3.py") + ":quickstart",
            f"--workdir={wd}", "--validate_only"]

    def launch(*extra):
        return subprocess.run(base + list(extra), capture_output=True, text=True, cwd=root)

    ok = launch("--config.eval.latency=0.01")
    assert ok.returncode == 0 and "config valid" in ok.stdout and "a fresh start" in ok.stdout, \
        ok.stderr[-2000:]
    bad = launch("--config.eval.latency=0.05")
    assert bad.returncode != 0 and "eval.latency: 0.05 s is more than one policy step" in (
        bad.stderr), bad.stderr[-2000:]
    # an earlier run's checkpoints and config.json in the workdir
    (wd / "checkpoints" / "25").mkdir(parents=True)
    (wd / "config.json").write_text(json.dumps(ckpt.to_jsonable(
        mcfg.make("p3", "quickstart").to_dict())))
    before = sorted(str(p) for p in wd.rglob("*"))
    fresh = launch()
    assert fresh.returncode != 0 and "already holds checkpoints" in fresh.stderr, \
        fresh.stderr[-2000:]
    other = launch("--resume", "--config.ppo.num_envs=128")
    assert other.returncode != 0 and "ppo.num_envs: started with 256, now 128" in \
        other.stderr, other.stderr[-2000:]
    same = launch("--resume", "--config.eval.latency=0.01")
    assert same.returncode == 0 and "resumes with this config" in same.stdout, \
        same.stderr[-2000:]
    assert sorted(str(p) for p in wd.rglob("*")) == before
