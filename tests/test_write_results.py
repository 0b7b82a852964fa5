"""launch/write_results.py's target lines from hand-made rows (no compile): the issue-11 HACL line
(the evaluation's fall rate at the commands the curriculum opened beyond its initial box) and
the robustness grid's lines (push, latency and sensor-noise cells reported apart from the model
cells' targets)."""
import json
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "launch"))
import write_results as wr  # noqa: E402

CFG = {"curriculum": {"kind": "hacl", "vx_init": [0.0, 1.5]}}
SWEEP = [dict(robot="go1", cmd_vx="1.5", fall_rate="0.5"),
         dict(robot="go1", cmd_vx="2.0", fall_rate="0.125"),
         dict(robot="a1", cmd_vx="2.0", fall_rate="0.0"),
         dict(robot="a1", cmd_vx="2.5", fall_rate="1.0")]


def _metrics(*vx_max_last):
    """Two logged iterations; the last one's rows (one per seed) carry ``vx_max_last``."""
    return ([dict(iteration="5", **{"curriculum/vx_max": "3.0"})]
            + [dict(iteration="10", **{"curriculum/vx_max": str(v)}) for v in vx_max_last])


def test_opened_commands_judged_by_their_worst_fall_rate():
    # seeds opened to 1.8 and 2.1: the larger counts; 2.0 m/s is inside, 1.5 (initial) and
    # 2.5 (never opened) are not; the 3.0 of an earlier iteration does not count
    line = wr.hacl_frontier(CFG, _metrics(1.8, 2.1), SWEEP)[0]
    assert "opened to 2.1 m/s" in line
    assert "worst fall rate 12% (go1 at 2 m/s): FAIL" in line
    ok = [dict(r, fall_rate="0.0") if r["cmd_vx"] == "2.0" else r for r in SWEEP]
    assert "worst fall rate 0%" in wr.hacl_frontier(CFG, _metrics(2.1), ok)[0]
    assert "PASS" in wr.hacl_frontier(CFG, _metrics(2.1), ok)[0]


def test_nothing_opened_is_said_to_hold_vacuously():
    line = wr.hacl_frontier(CFG, _metrics(1.5, 1.5), SWEEP)[0]
    assert "No vx bin beyond the initial box" in line and "vacuously" in line
    # not a HACL run: no line
    assert wr.hacl_frontier({"curriculum": {"kind": "grid"}}, _metrics(2.0), SWEEP) == []


def _cmd(vx, speed, fall, vy=0.0, hd=0.0):
    return dict(command=[vx, 0.0, 0.0], speed_mean=speed, fall_rate=fall,
                per_env=dict(vy=[vy], heading_change_deg=[hd]))


def test_push_cells_are_reported_apart_from_the_model_targets():
    good = [_cmd(0.0, 0.0, 0.0), _cmd(0.5, 0.5, 0.0), _cmd(1.0, 1.0, 0.0), _cmd(1.5, 1.5, 0.0)]
    shoved = [_cmd(0.0, 0.0, 0.25, vy=0.3, hd=40.0), _cmd(0.5, 0.5, 0.5), _cmd(1.0, 1.0, 0.0),
              _cmd(1.5, 1.5, 1.0)]
    grid = dict(robots=["go1"], cells={
        "nominal": dict(description="-", robots={"go1": dict(commands=good)}),
        "push_1.0": dict(description="a 1 m/s push", robots={"go1": dict(commands=shoved)})})
    robot_line, push_line, count = wr.grid_targets(grid)
    # 3 model entries met; the push cell meets 1 of its 3 (1.0 m/s: 0 % falls)
    assert count == ("- entries meeting the speed and fall targets: 3 of 3 in the model cells, "
                     "4 of 6 with the push cells")
    # the shove's falls and its heading change are not the model cells' failures
    assert robot_line.startswith("- go1: PASS") and "over 1 cells" in robot_line
    assert push_line == ("- push_1.0 (a 1 m/s push): fall rate at 0 / 0.5 / 1 / 1.5 m/s: "
                         "go1 25% / 50% / 0% / 100%")
    grid["cells"]["nominal"]["robots"]["go1"]["commands"][1] = _cmd(0.5, 0.3, 0.0)
    assert "FAIL" in wr.grid_targets(grid)[0] and "nominal@0.5" in wr.grid_targets(grid)[0]


def test_latency_and_noise_cells_are_deployment_cells():
    """bench/robustness.py marks latency / sensor-noise cells kind="deployment": their speeds
    and falls get a line of their own and stay out of the model cells' targets and count."""
    good = [_cmd(0.0, 0.0, 0.0), _cmd(0.5, 0.5, 0.0), _cmd(1.0, 1.0, 0.0), _cmd(1.5, 1.5, 0.0)]
    late = [_cmd(0.0, -0.004, 0.0, hd=30.0), _cmd(0.5, 0.2, 0.0), _cmd(1.0, 1.0, 0.5),
            _cmd(1.5, 1.5, 0.0)]
    grid = dict(robots=["go1"], cells={
        "nominal": dict(description="-", kind="model", robots={"go1": dict(commands=good)}),
        "latency_20ms": dict(description="20 ms late", kind="deployment",
                             robots={"go1": dict(commands=late)})})
    robot_line, late_line, count = wr.grid_targets(grid)
    assert robot_line.startswith("- go1: PASS") and "over 1 cells" in robot_line
    assert late_line == ("- latency_20ms (20 ms late): speed (m/s) and fall rate at "
                         "0 / 0.5 / 1 / 1.5 m/s: go1 0.00 0% / 0.20 0% / 1.00 50% / 1.50 0%")
    assert count == ("- entries meeting the speed and fall targets: 3 of 3 in the model cells, "
                     "4 of 6 with the deployment cells")
    # without the kind, a cell that is not a push is a model cell (grids written before it)
    del grid["cells"]["latency_20ms"]["kind"]
    robot_line, count = wr.grid_targets(grid)
    assert "FAIL" in robot_line and "latency_20ms@0.5" in robot_line
    assert "4 of 6 in the model cells" in count


def test_terrain_cells_are_reported_apart_from_the_model_targets():
    """bench/robustness.py's rough-ground cells (kind "terrain") get a line of their own and
    stay out of the model cells' targets and count, beside the deployment cells."""
    good = [_cmd(0.0, 0.0, 0.0), _cmd(0.5, 0.5, 0.0), _cmd(1.0, 1.0, 0.0), _cmd(1.5, 1.5, 0.0)]
    rough = [_cmd(0.0, 0.0, 0.0, hd=40.0), _cmd(0.5, 0.5, 0.0), _cmd(1.0, 0.6, 0.5),
             _cmd(1.5, 1.5, 0.0)]
    grid = dict(robots=["go1"], cells={
        "nominal": dict(description="-", kind="model", robots={"go1": dict(commands=good)}),
        "latency_20ms": dict(description="20 ms late", kind="deployment",
                             robots={"go1": dict(commands=good)}),
        "rough_2cm": dict(description="+-2 cm", kind="terrain",
                          robots={"go1": dict(commands=rough)})})
    robot_line, late_line, rough_line, count = wr.grid_targets(grid)
    assert robot_line.startswith("- go1: PASS") and "over 1 cells" in robot_line
    assert rough_line == ("- rough_2cm (+-2 cm): speed (m/s) and fall rate at "
                          "0 / 0.5 / 1 / 1.5 m/s: go1 0.00 0% / 0.50 0% / 0.60 50% / 1.50 0%")
    assert count == ("- entries meeting the speed and fall targets: 3 of 3 in the model cells, "
                     "8 of 9 with the deployment and terrain cells")
    assert wr.grid_headings(grid)["go1"][0] == 0.0  # the model cells' only


def test_archive_keeps_the_summaries_not_the_checkpoints(tmp_path):
    run = tmp_path / "runs" / "qs"
    for rel in ("config.json", "code.json", "metrics.csv", "eval/table.md", "eval/sweep.csv",
                "eval_heading_hold/eval.json", "robustness/grid.json", "v/p0/eval_seed1/eval.json",
                "checkpoints/10/state.bin", "tb/seed0/events", "eval/notes.txt",
                "robustness_checkpoints/10/grid.json",  # checkpoint_series: its table is kept
                ".replaced/20261217T000000/config.json"):  # a run moved aside: not kept
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(rel)
    dst = tmp_path / "docs" / "results" / "runs" / "qs"
    (dst / "stale.json").parent.mkdir(parents=True)
    (dst / "stale.json").write_text("from an earlier archive")
    assert wr.archive(str(run), str(dst)) == str(dst)
    kept = sorted(str(p.relative_to(dst)) for p in dst.rglob("*") if p.is_file())
    assert kept == sorted(["archived_from.json", "code.json", "config.json", "eval/sweep.csv",
                           "eval/table.md", "eval_heading_hold/eval.json", "metrics.csv",
                           "robustness/grid.json", "v/p0/eval_seed1/eval.json"])
    assert (dst / "eval" / "table.md").read_text() == "eval/table.md"
    # an archive given again is read where it is; its commands name the run it came from
    assert wr.archive(str(dst), str(tmp_path / "elsewhere")) == str(dst)
    assert not (tmp_path / "elsewhere").exists()
    assert wr.shown_path(str(dst)) == os.path.abspath(run)  # not below the cwd: absolute
    assert wr.shown_path(str(run)) == str(run)
    # a run given at the archive's own path (no archived_from.json) is read, not replaced
    assert wr.archive(str(run), str(run)) == str(run) and (run / "checkpoints").is_dir()


def test_archive_keeps_its_date_while_its_files_do_not_change(tmp_path, monkeypatch):
    """A re-made archive of unchanged files keeps the date it was first archived on (no
    date-only churn in docs/results/); a changed file or another source run dates it anew."""
    import datetime
    import json
    import shutil

    run, dst = tmp_path / "qs", tmp_path / "archive"
    (run / "eval").mkdir(parents=True)
    (run / "eval" / "table.md").write_text("a")
    day = [datetime.date(2026, 12, 1)]

    class _Date(datetime.date):
        @classmethod
        def today(cls):
            return day[0]

    monkeypatch.setattr(wr.datetime, "date", _Date)

    def archived():
        return json.loads((dst / "archived_from.json").read_text())["archived"]

    wr.archive(str(run), str(dst))
    day[0] = datetime.date(2026, 12, 9)
    wr.archive(str(run), str(dst))
    assert archived() == "2026-12-01"
    (run / "eval" / "table.md").write_text("b")
    wr.archive(str(run), str(dst))
    assert archived() == "2026-12-09"
    day[0] = datetime.date(2026, 12, 10)
    (run / "metrics.csv").write_text("it")  # a new file
    wr.archive(str(run), str(dst))
    assert archived() == "2026-12-10"
    day[0] = datetime.date(2026, 12, 11)
    other = tmp_path / "other"  # the same files from another run
    shutil.copytree(run, other)
    wr.archive(str(other), str(dst))
    assert archived() == "2026-12-11"
    day[0] = datetime.date(2026, 12, 12)
    (dst / "archived_from.json").write_text("<<<<<<< a merge conflict")  # unreadable: new date
    wr.archive(str(other), str(dst))
    assert archived() == "2026-12-12"


def test_code_line_names_each_commit_once(tmp_path):
    (tmp_path / "code.json").write_text(
        '[{"commit": "74495e1aaaa", "dirty": false}, {"commit": "74495e1aaaa", "dirty": false},'
        ' {"commit": "b68554bcccc", "dirty": true}]')
    assert wr.code_line(str(tmp_path)) == (
        "Trained with the code at commit `74495e1`, then `b68554b (with uncommitted changes)` "
        "(3 starts).")
    assert wr.code_line(str(tmp_path / "none")) is None


def _fake_run(root):
    """A run directory as write_results reads it: config, code record, one eval table."""
    import json

    (root / "eval").mkdir(parents=True)
    (root / "config.json").write_text(json.dumps(dict(
        variant="p3", scale="quickstart", total_env_steps=3_000_000,
        ppo=dict(num_envs=256), env=dict(robot="go1", morph_preset="span"))))
    (root / "code.json").write_text('[{"commit": "74495e1aaaa", "dirty": false}]')
    (root / "eval" / "table.md").write_text("| P3 | 0.80 |\n")
    (root / "checkpoints").mkdir()
    (root / "checkpoints" / "big.bin").write_text("not kept")
    return root


def test_document_is_remade_from_the_kept_summaries(tmp_path, monkeypatch):
    """A section's title may hold '='; the document written from the runs and the one re-made
    from docs/results/runs/ alone (the runs deleted) are the same below the header."""
    monkeypatch.chdir(tmp_path)
    _fake_run(tmp_path / "runs" / "qs")
    _fake_run(tmp_path / "runs" / "s1")
    out = tmp_path / "docs" / "results.md"
    wr.main(["--quickstart=runs/qs", "--also", "s1=Seed 1 (--config.seed=1)=runs/s1",
             f"--out={out}"])
    first = out.read_text()
    assert "## Seed 1 (--config.seed=1)" in first and "Run `runs/s1`" in first
    assert "Trained with the code at commit `74495e1`." in first
    assert (tmp_path / "docs" / "results" / "runs" / "s1" / "eval" / "table.md").is_file()
    assert not (tmp_path / "docs" / "results" / "runs" / "s1" / "checkpoints").exists()
    import shutil
    shutil.rmtree(tmp_path / "runs")
    wr.main(["--quickstart=docs/results/runs/quickstart", "--also",
             "s1=Seed 1 (--config.seed=1)=docs/results/runs/s1", f"--out={out}"])
    again = out.read_text()
    assert again.split("\n", 3)[3] == first.split("\n", 3)[3]  # all but the dated header


def test_ablation_curriculum_table_per_variant_and_seed(tmp_path):
    """One row per variant with curriculum_eval summaries, its seeds side by side (seed 0 /
    seed 1), the weighted and the worst-bin fall rate per robot; variants without any are left
    out, and a root without any gives no section."""
    import json

    def put(variant, seed, bins, go1, a1, sub="curriculum_eval"):
        d = tmp_path / variant / f"{sub}_seed{seed}"
        d.mkdir(parents=True)
        summ = lambda w, worst: dict(open_bins=bins, fall_rate_weighted=w,  # noqa: E731
                                     worst_fall_rate=worst)
        settings = dict(robots=["go1", "a1"], num_envs=4, seconds=8.0, settle_seconds=2.0)
        if variant == "p5":
            settings["seconds"] = 4.0
        (d / "curriculum_eval.json").write_text(json.dumps(dict(
            curriculum="hacl", seed=seed, settings=settings,
            backend="mjx" if sub.endswith("_mjx") else "mujoco",
            robots={"go1": dict(summary=summ(*go1)), "a1": dict(summary=summ(*a1))})))

    assert wr.ablation_curriculum(str(tmp_path), ["p0", "p3"]) == []
    put("p3", 0, 28, (0.0, 0.0), (0.05, 0.5))
    put("p3", 1, 35, (0.048, 0.75), (0.062, 1.0))
    put("p0", 1, 20, (0.5, 1.0), (0.5, 1.0))  # no seed 0: not read
    lines = wr.ablation_curriculum(str(tmp_path), ["p0", "p3"])
    table = [ln for ln in lines if ln.startswith("| ")]
    assert table[0] == "| Variant | Curriculum | open bins | Go1 | A1 |"
    assert table[1:] == ["| P3 | hacl | 28 / 35 | 0% (0%) / 5% (75%) | 5% (50%) / 6% (100%) |"]
    assert "--robots=go1,a1 --out=" in lines[2] and "4 envs, 8 s" in lines[2]
    assert lines[0].endswith("(MuJoCo C)")
    # the MJX backend's evaluations (curriculum_eval_mjx_seed<k>): a second table after it
    put("p3", 0, 28, (0.0, 0.25), (0.0, 0.0), sub="curriculum_eval_mjx")
    both = wr.ablation_curriculum(str(tmp_path), ["p0", "p3"])
    assert both[:len(lines)] == lines
    mjx = both[len(lines):]
    assert mjx[0].endswith("(MJX, the training simulator)")
    assert "--backend=mjx --out=" in mjx[2] and "/<variant>/curriculum_eval_mjx_seed<k>`" in mjx[2]
    assert [ln for ln in mjx if ln.startswith("| P3")] == [
        "| P3 | hacl | 28 | 0% (25%) | 0% (0%) |"]
    # a variant evaluated with other settings cannot share the table: named
    put("p5", 0, 20, (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="p5/curriculum_eval_seed0: evaluated with"):
        wr.ablation_curriculum(str(tmp_path), ["p3", "p5"])


def test_training_benchmark_section_shows_the_table(tmp_path, monkeypatch):
    """--bench_train: bench/train_throughput.py's output (JSON rows, a blank line, the table)
    goes in as its table only, and a copy is kept beside the runs' summaries."""
    monkeypatch.chdir(tmp_path)
    _fake_run(tmp_path / "runs" / "qs")
    (tmp_path / "runs" / "bench_train.txt").write_text(
        '{"impl": "mcarl", "num_envs": 256, "sps": 3000.0}\n'
        '{"impl": "brax", "num_envs": 256, "sps": 2000.0}\n\n'
        "impl   env        N first it s    steps/s  ratio maxrss MB   dev MB\n"
        "mcarl  go1      256       50.0       3000   1.50      1000      nan\n"
        "brax   go1      256       40.0       2000             1000      nan\n")
    out = tmp_path / "docs" / "results.md"
    wr.main(["--quickstart=runs/qs", "--bench_train=runs/bench_train.txt", f"--out={out}"])
    doc = out.read_text()
    section = doc.split("## Training throughput against brax's PPO", 1)[1]
    assert "mcarl  go1      256       50.0       3000   1.50" in section
    assert '"impl"' not in section  # the JSON rows stay out
    assert (tmp_path / "docs" / "results" / "runs" / "bench_train.txt").is_file()


def test_friction_benchmark_section(tmp_path, monkeypatch):
    """--bench_friction: bench/friction_model.py's table goes in under its own heading, and a
    copy is kept beside the runs' summaries."""
    monkeypatch.chdir(tmp_path)
    _fake_run(tmp_path / "runs" / "qs")
    (tmp_path / "runs" / "bench_friction.md").write_text(
        "| robot | scene | amplitude (rad) | no friction | damping, delta 0.1 |\n"
        "|---|---|---|---|---|\n| go1 | floating | 0.05 | 0.0047 | 0.0003 |\n")
    out = tmp_path / "docs" / "results.md"
    wr.main(["--quickstart=runs/qs", "--bench_friction=runs/bench_friction.md", f"--out={out}"])
    section = out.read_text().split("## Joint dry friction", 1)[1]
    assert "| go1 | floating | 0.05 | 0.0047 | 0.0003 |" in section
    assert (tmp_path / "docs" / "results" / "runs" / "bench_friction.md").is_file()


def test_checkpoint_series_sections(tmp_path, monkeypatch):
    """--bench_series (repeatable): each bench/checkpoint_series.py table under its title, in
    order, a copy kept beside the runs' summaries; a malformed spec is refused."""
    monkeypatch.chdir(tmp_path)
    _fake_run(tmp_path / "runs" / "qs")
    for name, row in (("a", "| 25 | 307,200 | 60 / 2 / 19 deg |"),
                      ("b", "| 50 | 614,400 | 70 / 1 / 12 deg |")):
        (tmp_path / "runs" / f"bench_series_{name}.md").write_text(
            f"`python bench/checkpoint_series.py --run=runs/{name}/p3`\n\n| step |\n{row}\n")
    out = tmp_path / "docs" / "results.md"
    wr.main(["--quickstart=runs/qs", "--bench_series=Run a=runs/bench_series_a.md",
             "--bench_series=Run b=runs/bench_series_b.md", f"--out={out}"])
    doc = out.read_text()
    a, b = doc.index("## Run a"), doc.index("## Run b")
    assert a < doc.index("| 60 / 2 / 19 deg |") < b < doc.index("| 70 / 1 / 12 deg |")
    assert "--run=runs/b/p3`" in doc[b:]
    assert (tmp_path / "docs" / "results" / "runs" / "bench_series_b.md").is_file()
    with pytest.raises(SystemExit):
        wr.main(["--quickstart=runs/qs", "--bench_series=runs/bench_series_a.md",
                 f"--out={out}"])


def _policy(path, speeds, fall=0.0, heading=3.0, backend="mujoco", grid_heading=(0.0,) * 4):
    """A trained policy's eval.json (sweep at 0 / 0.5 / 1 / 1.5 m/s: ``speeds``) and a one-cell
    grid.json (the same speeds and falls; ``grid_heading`` its heading changes), in ``path``."""
    path.mkdir(parents=True)
    cmds = (0.0,) + wr.TARGET_SPEEDS
    sweep = [dict(robot=rb, cmd_vx=v, speed_mean=s, fall_rate=fall if v else 0.0,
                  heading_change_deg=heading) for rb in ("go1", "go2", "mini_cheetah", "a1")
             for v, s in zip(cmds, speeds)]
    (path / "eval.json").write_text(json.dumps(dict(backend=backend, sweep=sweep, table=[])))
    grid = dict(robots=["go1"], cells={"nominal": dict(robots={"go1": dict(commands=[
        _cmd(v, s, fall if v else 0.0, hd=h) for v, s, h in zip(cmds, speeds, grid_heading)])})})
    (path / "grid.json").write_text(json.dumps(grid))


def test_grid_headings_reads_the_model_cells():
    """grid_headings: at a zero command the worst env's |heading| over the model cells, walking
    the mean |heading| over the model cells' envs at the target speeds that did not fall;
    deployment cells (pushes, kind 'deployment') and other speeds are left out; NaN where a
    grid has no such entry."""
    def cmd(vx, hd, fell=None):
        pe = dict(vy=[0.0] * len(hd), heading_change_deg=hd)
        if fell is not None:
            pe["fell"] = fell
        return dict(command=[vx, 0.0, 0.0], speed_mean=vx, fall_rate=0.0, per_env=pe)

    grid = dict(robots=["go1", "a1"], cells={
        "nominal": dict(robots={
            "go1": dict(commands=[cmd(0.0, [4.0, -9.0]), cmd(0.5, [-2.0, 4.0]),
                                  cmd(1.0, [6.0, 100.0], fell=[False, True]),
                                  cmd(2.0, [50.0, 50.0])]),
            "a1": dict(commands=[cmd(0.5, [1.0, 3.0])])}),
        "damping_3": dict(robots={
            "go1": dict(commands=[cmd(0.0, [-7.0, 1.0]), cmd(1.5, [-8.0, 0.0])]),
            "a1": dict(commands=[cmd(0.5, [2.0, 2.0])])}),
        "push_1.0": dict(robots={  # a shove: not a model cell
            "go1": dict(commands=[cmd(0.0, [80.0, 80.0]), cmd(0.5, [90.0, 90.0])]),
            "a1": dict(commands=[cmd(0.0, [70.0, 70.0])])}),
        "latency_20ms": dict(kind="deployment", robots={
            "go1": dict(commands=[cmd(0.0, [60.0, 60.0])]),
            "a1": dict(commands=[cmd(0.0, [60.0, 60.0])])})})
    h = wr.grid_headings(grid)
    # go1: zero max(4, 9, 7, 1) = 9; walking (2 + 4 + 6 + 8 + 0) / 5 (the fallen env and 2 m/s
    # left out) = 4
    assert h["go1"] == (9.0, 4.0)
    zero, walk = h["a1"]
    assert math.isnan(zero) and walk == 2.0  # no zero command in a1's model cells


def test_compare_section_per_policy_and_per_recipe(tmp_path):
    """--compare: one row per policy (grid entries met / falling, speeds, zero-command heading)
    and one per recipe with the mean +- std over its policies; a num_seeds run's seeds are read
    from eval_seed<k> / robustness_seed<k>."""
    run = tmp_path / "a"
    _policy(run / "eval", (0.0, 0.5, 1.0, 1.5))          # tracks: 3 of 3 met
    (run / "robustness").mkdir()
    (run / "eval" / "grid.json").rename(run / "robustness" / "grid.json")
    multi = tmp_path / "b"
    for k, sp in enumerate(((0.1, 0.5, 0.5, 0.5), (0.1, 0.5, 1.0, 1.0))):
        # the grid's headings: 12 / 20 deg at zero command, walking |-3|, 6, 9 / 0, 0, 30
        _policy(multi / f"eval_seed{k}", sp, heading=20.0,
                grid_heading=((12.0, -3.0, 6.0, 9.0), (-20.0, 0.0, 0.0, 30.0))[k])
        (multi / f"robustness_seed{k}").mkdir()
        (multi / f"eval_seed{k}" / "grid.json").rename(multi / f"robustness_seed{k}" / "grid.json")
    lines = wr.compare_section("T", [f"x:{run}", f"y:{multi}#0", f"y:{multi}#1"])
    rows = [ln for ln in lines if ln.startswith("| x |") or ln.startswith("| y |")]
    assert len(rows) == 5  # 3 policies, 2 recipes
    assert "| MuJoCo C | 3 | 0 | 0.50 / 1.00 / 1.50 |" in rows[0] and rows[0].endswith(
        "| 3 / 3 / 3 / 3 | 0, 0 / - / - / - |")  # (the fake grids have Go1 only)
    assert "seed 0 | MuJoCo C | 1 | 0 |" in rows[1] and "seed 1 | MuJoCo C | 2 | 0 |" in rows[2]
    assert rows[1].endswith("| 20 / 20 / 20 / 20 | 12, 6 / - / - / - |"), rows[1]
    assert rows[2].endswith("| 20, 10 / - / - / - |"), rows[2]
    # recipe y: met 1 and 2 -> 1.5 +- 0.5; tracking error (0 + 0.5 + 0.67) / 3 = 0.39 and
    # (0 + 0 + 0.33) / 3 = 0.11 -> 0.25 +- 0.14
    assert rows[4].startswith("| y | 2 | 1.5 ± 0.5 | 0.0 ± 0.0 | 0.25 ± 0.14 |"), rows[4]
    assert rows[3].startswith("| x | 1 | 3.0 ± 0.0 | 0.0 ± 0.0 | 0.00 ± 0.00 |"), rows[3]
    # speed response: x tracks (slope 1); y's seeds ignore the command (0.5 at every speed:
    # slope 0) and follow it half (0.5, 1, 1: slope 0.25 / 0.5 by hand) -> 0.25
    assert rows[3].endswith("| 1.00 / 1.00 / 1.00 / 1.00 | 0 / - / - / - | 0 / - / - / - |")
    # recipe y's grid headings: zero command worst 12 and 20 -> 16; walking 6 and 10 -> 8
    assert rows[4].endswith("| 0.25 / 0.25 / 0.25 / 0.25 | 16 / - / - / - | 8 / - / - / - |"), (
        rows[4])
    falls = tmp_path / "c"
    _policy(falls / "eval", (0.0, 0.5, 1.0, 1.5), fall=0.5)  # tracks, but half the envs fall
    (falls / "robustness").mkdir()
    (falls / "eval" / "grid.json").rename(falls / "robustness" / "grid.json")
    lines = wr.compare_section("T", [f"z:{falls}"])
    row = [ln for ln in lines if ln.startswith("| z |")][0]
    assert "| MuJoCo C | 0 | 3 | 0.50* / 1.00* / 1.50* |" in row
    # no command walked without falls: no speed response
    assert [ln for ln in lines if ln.startswith("| z | 1 |")][0].endswith(
        "| - / - / - / - | 0 / - / - / - | 0 / - / - / - |")
    with pytest.raises(FileNotFoundError, match="robustness_seed2"):
        wr.compare_section("T", [f"y:{multi}#2"])


def test_ablation_latency_table_beside_the_0ms_cells(tmp_path):
    """eval_latency_<ms>ms_seed<k>/ of a variant: one row per latency, the variant's 0 ms row
    (eval_seed<k>) first, each robot's Table 3 cell mean +- std over seeds and the worst fall
    rate at 0.5-1.5 m/s (mean over seeds); variants without such evaluations are left out, and
    a root without any gives no section. Latencies evaluated in the other simulator
    (eval_latency_<ms>ms_<backend>_seed<k>) get their own rows after the run's own, with that
    simulator's 0 ms row (eval_<backend>_seed<k>) where it was run."""

    def put(variant, sub, seed, go1_cell, go1_falls, latency=None, backend="mujoco"):
        d = tmp_path / variant / (f"{sub}_seed{seed}")
        d.mkdir(parents=True)
        sweep = [dict(robot="go1", cmd_vx=v, fall_rate=f) for v, f in
                 zip((0.0, 0.5, 1.0, 1.5, 2.0), (0.0,) + go1_falls + (1.0,))]
        (d / "eval.json").write_text(json.dumps(dict(
            backend=backend, settings=dict(latency=latency), sweep=sweep,
            table=[dict(robot="go1", speed_mean=go1_cell)])))

    assert wr.ablation_latency(str(tmp_path), ["p3"]) == []
    put("p3", "eval", 0, 1.0, (0.0, 0.0, 0.25))
    put("p3", "eval", 1, 0.8, (0.0, 0.0, 0.0))
    assert wr.ablation_latency(str(tmp_path), ["p3"]) == []  # no latency evaluation yet
    put("p3", "eval_mjx", 0, 0.7, (0.0, 0.0, 0.0), backend="mjx")
    assert wr.ablation_latency(str(tmp_path), ["p3"]) == []  # still none
    put("p3", "eval_latency_10ms", 0, 1.2, (0.0, 0.5, 0.0), latency=0.01)
    put("p3", "eval_latency_10ms", 1, 1.0, (0.0, 0.0, 0.0), latency=0.01)
    put("p3", "eval_latency_20ms", 0, 0.5, (1.0, 1.0, 1.0), latency=0.02)
    put("p0", "eval", 0, 0.1, (0.0, 0.0, 0.0))  # no latency evaluations: no row
    lines = wr.ablation_latency(str(tmp_path), ["p0", "p3"])
    rows = [ln for ln in lines if ln.startswith("| P")]
    assert rows == ["| P3 | MuJoCo C | 0 ms | 2 | 0.90 ± 0.10 (12%) | - | - | - |",
                    "| P3 | MuJoCo C | 10 ms | 2 | 1.10 ± 0.10 (25%) | - | - | - |",
                    "| P3 | MuJoCo C | 20 ms | 1 | 0.50 ± 0.00 (100%) | - | - | - |"]
    assert "--latency=<s>" in lines[2] and "MuJoCo C" in lines[2] and "MJX" not in lines[2]
    # a latency in the other simulator: its rows after the run's own, its 0 ms row first
    put("p3", "eval_latency_20ms_mjx", 1, 0.3, (0.5, 1.0, 1.0), latency=0.02, backend="mjx")
    lines = wr.ablation_latency(str(tmp_path), ["p3"])
    rows = [ln for ln in lines if ln.startswith("| P")]
    assert rows[3:] == ["| P3 | MJX | 0 ms | 1 | 0.70 ± 0.00 (0%) | - | - | - |",
                        "| P3 | MJX | 20 ms | 1 | 0.30 ± 0.00 (100%) | - | - | - |"], rows
    assert "MJX and MuJoCo C" in lines[2]
    # the plain evaluation's row is labelled with the latency it recorded (a config's own)
    for k in (0, 1):
        p = tmp_path / "p3" / f"eval_seed{k}" / "eval.json"
        d = json.loads(p.read_text())
        d["settings"]["latency"] = 0.005
        p.write_text(json.dumps(d))
    rows = [ln for ln in wr.ablation_latency(str(tmp_path), ["p3"]) if ln.startswith("| P")]
    assert rows[0].startswith("| P3 | MuJoCo C | 5 ms | 2 | 0.90 ± 0.10")


def test_run_latency_table_of_a_single_run(tmp_path):
    """A one-seed run's eval_latency_<ms>ms[_<backend>]/ (launch/evaluate.py --run --latency
    [--backend]): the same table, seeds 1, the run's own simulator first; none without them."""

    def put(sub, cell, falls, latency=None, backend="mujoco"):
        d = tmp_path / sub
        d.mkdir(parents=True)
        sweep = [dict(robot="mini_cheetah", cmd_vx=v, fall_rate=f)
                 for v, f in zip((0.5, 1.0, 1.5), falls)]
        (d / "eval.json").write_text(json.dumps(dict(
            backend=backend, settings=dict(latency=latency), sweep=sweep,
            table=[dict(robot="mini_cheetah", speed_mean=cell)])))

    put("eval", 1.4, (0.0, 0.0, 0.0))
    assert wr.run_latency(str(tmp_path), "p3") == []
    put("eval_mjx", 1.3, (0.0, 0.0, 0.25), backend="mjx")
    put("eval_latency_20ms_mjx", 0.0, (0.75, 1.0, 1.0), latency=0.02, backend="mjx")
    put("eval_latency_20ms", 0.2, (0.5, 1.0, 1.0), latency=0.02)
    put("eval_latency_10ms_seed1", 9.0, (0.0, 0.0, 0.0), latency=0.01)  # a seed dir: not this
    lines = wr.run_latency(str(tmp_path), "p3")
    rows = [ln for ln in lines if ln.startswith("| P")]
    assert rows == ["| P3 | MuJoCo C | 0 ms | 1 | - | - | 1.40 ± 0.00 (0%) | - |",
                    "| P3 | MuJoCo C | 20 ms | 1 | - | - | 0.20 ± 0.00 (100%) | - |",
                    "| P3 | MJX | 0 ms | 1 | - | - | 1.30 ± 0.00 (25%) | - |",
                    "| P3 | MJX | 20 ms | 1 | - | - | 0.00 ± 0.00 (100%) | - |"], rows
    assert f"--run={tmp_path} --latency=<s>" in lines[2] and "MJX and MuJoCo C" in lines[2]
