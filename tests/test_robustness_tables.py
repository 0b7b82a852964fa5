"""bench/robustness.py's markdown from a hand-made grid (no simulation): the speed / fall table
the trunk / hip floor-contact table, which lists only cells with contact, and the vibration
table and the torque-saturation table; they leave out grids written before sim2sim recorded
them; bench/checkpoint_series.py's counts and table."""
import importlib.util
import json
import os

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench",
                     "robustness.py")
_spec = importlib.util.spec_from_file_location("bench_robustness", _PATH)
robustness = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(robustness)


def _cmd(vx, speed, fall, touch="absent"):
    c = {"command": [vx, 0.0, 0.0], "speed_mean": speed, "fall_rate": fall,
         "per_env": {"vy": [0.01, -0.03], "heading_change_deg": [2.0, -4.0]}}
    if touch != "absent":
        c["touch_rate"] = touch
    return c


def _grid(touch_a, touch_b):
    return {"cells": {
        "nominal": {"robots": {"go1": {"commands": [_cmd(0.0, 0.0, 0.0, touch_a[0]),
                                                    _cmd(1.5, 1.2, 0.0, touch_a[1])]}}},
        "damping_2": {"robots": {"go1": {"commands": [_cmd(0.0, 0.0, 0.0, touch_b[0]),
                                                      _cmd(1.5, 0.33, 0.5, touch_b[1])]}}}}}


def test_contact_table_lists_only_cells_with_contact():
    md = robustness.grid_markdown(_grid((0.0, 0.0), (0.0, 0.75)), ["go1"], (0.0, 1.5))
    lines = md.splitlines()
    assert "| nominal | 0.00 / 0% | 1.20 / 0% | 0.02, 3° |" in lines
    assert "| damping_2 | 0.00 / 0% | 0.33 / 50% | 0.02, 3° |" in lines
    start = next(i for i, l in enumerate(lines) if l.startswith("Trunk or a hip"))
    table = lines[start + 2:]
    assert table[0] == "| cell | go1 0 | go1 1.5 |"
    assert table[2:] == ["| damping_2 | 0% | 75% |"]  # nominal had none: not listed


def test_no_contact_table_without_contact_or_without_the_record():
    for touch in (((0.0, 0.0), (0.0, 0.0)),          # watched, never touched
                  (("absent",) * 2, ("absent",) * 2),  # a grid from before touch_rate
                  ((None, None), (None, None))):     # a model with no trunk / hip geoms
        md = robustness.grid_markdown(_grid(*touch), ["go1"], (0.0, 1.5))
        assert "Trunk or a hip" not in md, touch
    md = robustness.grid_markdown(_grid((None, 0.5), ("absent", "absent")), ["go1"], (0.0, 1.5))
    assert md.splitlines()[-1] == "| nominal | - | 50% |"


def test_vibration_table_only_for_grids_that_recorded_it():
    g = _grid((0.0, 0.0), (0.0, 0.0))
    assert "Vibration" not in robustness.grid_markdown(g, ["go1"], (0.0, 1.5))
    g["cells"]["nominal"]["robots"]["go1"]["commands"][1]["vibration"] = 0.04
    g["cells"]["damping_2"]["robots"]["go1"]["commands"][1]["vibration"] = None  # fell early
    lines = robustness.grid_markdown(g, ["go1"], (0.0, 1.5)).splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith("Vibration"))
    assert lines[start + 2:] == ["| cell | go1 1.5 |", "|---|---|", "| nominal | 0.04 |",
                                 "| damping_2 | - |"]


def test_saturation_table_after_the_vibration_table():
    g = _grid((0.0, 0.0), (0.0, 0.0))
    assert "Torque saturation" not in robustness.grid_markdown(g, ["go1"], (0.0, 1.5))
    go1 = g["cells"]["nominal"]["robots"]["go1"]["commands"][1]
    go1["vibration"], go1["torque_saturation"] = 0.04, 0.31
    lines = robustness.grid_markdown(g, ["go1"], (0.0, 1.5)).splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith("Torque saturation"))
    assert start > next(i for i, l in enumerate(lines) if l.startswith("Vibration"))
    assert lines[start + 2:] == ["| cell | go1 1.5 |", "|---|---|", "| nominal | 0.31 |",
                                 "| damping_2 | - |"]


def _bench(name):
    path = os.path.join(os.path.dirname(_PATH), name + ".py")
    spec = importlib.util.spec_from_file_location("bench_" + name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_checkpoint_series_counts_and_table(tmp_path):
    """bench/checkpoint_series.py: per robot the entries meeting the targets (1.3 of 1.5 m/s
    with no falls: met; 0.33 with 50 % falls: not, and over the fall target), the largest
    zero-command |heading change|; the kept steps oldest first; a step dir without a grid,
    or one of other cells, is not reused."""
    series = _bench("checkpoint_series")
    g = _grid((0.0, 0.0), (0.0, 0.0))
    g["robots"] = ["go1"]
    g["cells"]["nominal"]["robots"]["go1"]["commands"][1]["speed_mean"] = 1.3
    counts = series.grid_counts(g)
    assert counts == {"go1": dict(met=1, falls=1, n=2, heading=4.0)}
    md = series.series_markdown("python bench/checkpoint_series.py --run=runs/x/p3",
                                [(25, 307200.0, counts), (50, None, counts)], ["go1"], 8.0)
    assert "over 8 s at a zero command" in md and "85% of 0.5 / 1 / 1.5 m/s" in md
    assert md.splitlines()[0] == "`python bench/checkpoint_series.py --run=runs/x/p3`"
    assert md.splitlines()[-2:] == ["| 25 | 307,200 | 1 / 1 / 4 deg |",
                                    "| 50 | - | 1 / 1 / 4 deg |"]
    ck = tmp_path / "checkpoints"
    for s in ("100", "25", "50", "tmp"):
        (ck / s).mkdir(parents=True)
    assert series.checkpoint_steps(str(tmp_path)) == [25, 50, 100]
    want = dict(cells=["nominal", "damping_2"], robots=["go1"], num_envs=4, seconds=8.0,
                settle_seconds=2.0, seed=0, commands=[0.0, 1.5])
    path = tmp_path / "grid.json"
    assert not series._same_grid(str(path), want)
    path.write_text(json.dumps(dict(g, commands=[0.0, 1.5], num_envs=4, seconds=8.0,
                                    settle_seconds=2.0, seed=0)))
    assert series._same_grid(str(path), want)
    for other in (dict(cells=["nominal"]), dict(seed=1), dict(settle_seconds=1.0)):
        assert not series._same_grid(str(path), dict(want, **other))
