"""Zero-shot transfer evaluation (the paper's Table 3) and the morphology-distance analysis.

    python launch/evaluate.py --run=runs/p3_quickstart
    python launch/evaluate.py --run=runs/p3 --speeds=0,0.5,1,2,3 --num_envs=32 --seconds=10
    python launch/evaluate.py --run=runs/p3 --collisions=feet     # the training-time contacts
    python launch/evaluate.py --runs=runs/p0,runs/p3,runs/p4 --out=runs/compare    # several runs
    python launch/evaluate.py --runs=runs/p3_go1,runs/p3_go2 --reuse   # reuse <run>/eval/ tables
    python launch/evaluate.py --run=runs/p3 --per_robot    # the former path: a compile per robot
    python launch/evaluate.py --run=runs/quickstart --latency=0.01   # every env 10 ms late
    python launch/evaluate.py --run=runs/quickstart --backend=mjx   # in MJX (MuJoCo C is the
                                              # CPU scales' default), in runs/quickstart/eval_mjx
    python launch/evaluate.py --run=runs/p3 --robots=go1 --speeds=1 --out=/tmp/go1   # a quick look

Each run is evaluated with mcarl/evaluate.py (the deterministic student policy on every robot
of ``config.eval.robots`` with its true morphology / control vector, a forward-speed sweep from
0.0 (standing) up, full-body collisions unless ``--collisions=feet``, factors and observation
noise off unless ``--noisy``; all robots through one compiled MJX rollout, or one MuJoCo C
batch with ``--backend=mujoco``, the quickstart and long scales' default); the flags override
``config.eval``. Per (robot, command) the sweep holds forward speed, lateral drift vy,
yaw-rate error, heading change and fall rate.
Per run this writes ``<run>/eval/{sweep.csv, table.csv, table.md, eval.json}`` (``eval_seed<s>``
for seed s of a num_seeds > 1 run; ``eval_heading_hold`` / ``eval_latency_<ms>ms`` with those
flags, ``eval_mjx`` with the backend that is not the run's own: ``mcarl.evaluate.eval_dir_name``;
``--out`` for one run). An eval dir holding an evaluation with other settings (robots, speeds,
envs, ...) is not replaced without ``--overwrite``: the run fails first, naming them.

Then (into the one run's eval dir, or ``--out`` for several, default ``runs/eval_compare``):
``table.md`` (one Table 3 line per run, then each run's sweep table) / ``table.csv`` (one Table
3 line per run), ``distance.md`` / ``distance.png`` (the
D_weighted matrix of the four robots), ``transfer.csv`` and ``transfer_loss.png`` /
``transfer_ratio.png`` (train-robot speed minus / over test-robot speed against D(train, test))
and, when the runs were trained on several robots, ``transfer_heatmap.png`` (train x test
robot, mean forward speed; the last run per train robot wins).
"""
import csv
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run dir (or checkpoint step dir) to evaluate")
_RUNS = flags.DEFINE_list("runs", None, "several run dirs, comma separated")
_SEED = flags.DEFINE_integer("seed", 0, "seed of a num_seeds > 1 run")
_STEP = flags.DEFINE_integer("step", None, "checkpoint step (default: the newest)")
_ROBOTS = flags.DEFINE_list("robots", None, "robots (default config.eval.robots)")
_SPEEDS = flags.DEFINE_list("speeds", None, "forward speeds in m/s (default config.eval.speeds)")
_NUM_ENVS = flags.DEFINE_integer("num_envs", None, "envs per speed (default config.eval)")
_SECONDS = flags.DEFINE_float("seconds", None, "rollout length (default config.eval)")
_SETTLE = flags.DEFINE_float("settle_seconds", None, "ignored at the start (default config)")
_NOISY = flags.DEFINE_bool("noisy", False, "keep env-factor randomisation and obs noise")
_MAX_FALL = flags.DEFINE_float("max_fall_rate", None, "Table 3 cell: the highest command "
                               "before the first one with at least this fall rate (default "
                               "the run's config.eval.max_fall_rate)")
_COLLISIONS = flags.DEFINE_enum("collisions", "all", ["all", "feet"],
                                "evaluation env collisions: all (trunk, hips, thighs, calves "
                                "and feet touch the floor) or feet (as in training)")
_REUSE = flags.DEFINE_bool("reuse", False, "reuse the table.csv of the run's eval dir (<run>/eval "
                           "or the name these flags give it) where it exists")
_PATH = flags.DEFINE_enum("policy_path", "student", ["student", "teacher"],
                          "student: deployable (adaptation module); teacher: privileged "
                          "env factors (sim-only diagnostic, written to <run>/eval_teacher)")
_OUT = flags.DEFINE_string("out", None, "output dir: of the eval files with one --run (default "
                           "the run's eval dir), of the comparison files with several runs "
                           "(default runs/eval_compare)")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace a run's eval dir that holds an "
                               "evaluation with other settings (without it that fails, naming "
                               "them, before anything is rolled out)")
_WEIGHTS = flags.DEFINE_list("weights", None, "D_weighted w_k: one value or 14 (default 1)")
_HOLD = flags.DEFINE_float("heading_hold", None, "gain (1/s) of an operator's heading loop on "
                           "the yaw-rate command (default config.eval.heading_hold: none)")
_LATENCY = flags.DEFINE_float("latency", None, "action latency (s) of every env, 0 to one "
                              "policy step: the previous PD target holds for round(latency / "
                              "sim_dt) physics steps, the env's rule; written to "
                              "<run>/eval_latency_<ms>ms (default config.eval.latency: none)")
_PER_CALL = flags.DEFINE_integer("speeds_per_call", None, "speeds per compiled call; the sweep "
                                 "stops after the call in which every robot failed (0 = all "
                                 "speeds in one call; default config.eval.speeds_per_call)")
_BACKEND = flags.DEFINE_enum("backend", None, ["mjx", "mujoco"], "simulator of the rollouts "
                             "(default config.eval.backend: MuJoCo C at the CPU scales; "
                             "mcarl/evaluate.py, Backends)")
_PER_ROBOT = flags.DEFINE_bool("per_robot", False, "compile one rollout per robot (the former "
                               "path) instead of all robots in one program")


def _table_of(run, one_run: bool):
    """(Table 3 rows, sweep rows, the run's eval dir) of a run: evaluated now, or read back
    with --reuse from the dir an evaluation with these flags writes."""
    from mcarl import evaluate as ev

    # one run with --out: its eval files go there; else the run's default eval dir
    out_dir = _OUT.value if one_run else None
    ev_dir = out_dir or ev.default_eval_dir(run, _PATH.value, _SEED.value, _HOLD.value,
                                            _LATENCY.value, _BACKEND.value, _NOISY.value,
                                            _PER_ROBOT.value)
    path = os.path.join(ev_dir, "table.csv")
    if _REUSE.value and os.path.isfile(path):
        rows = ev.read_csv(path)
        for r in rows:
            for k in ("variant", "inputs", "curriculum", "train_robot", "robot"):
                r[k] = "" if r.get(k) is None else str(r[k])
        sweep_path = os.path.join(ev_dir, "sweep.csv")
        sweep = ev.read_csv(sweep_path) if os.path.isfile(sweep_path) else []
        for r in sweep:
            r["robot"] = str(r["robot"])
        print(f"{run}: reusing {path}")
        return rows, sweep, ev_dir
    res = ev.evaluate(
        run, seed=_SEED.value, step=_STEP.value, robots=_ROBOTS.value,
        speeds=None if _SPEEDS.value is None else [float(v) for v in _SPEEDS.value],
        num_envs=_NUM_ENVS.value, seconds=_SECONDS.value, settle_seconds=_SETTLE.value,
        noisy=_NOISY.value, max_fall_rate=_MAX_FALL.value, policy_path=_PATH.value,
        collisions=_COLLISIONS.value, per_robot=_PER_ROBOT.value,
        speeds_per_call=_PER_CALL.value, heading_hold=_HOLD.value, latency=_LATENCY.value,
        backend=_BACKEND.value, out_dir=out_dir, overwrite=_OVERWRITE.value)
    print(f"{run}: wrote {res.out_dir}")
    return res.table, res.sweep, res.out_dir


def main(argv):
    del argv
    from mcarl._quiet import import_mjx, quiet_logs

    quiet_logs()
    import_mjx()
    import numpy as np

    from mcarl import analysis
    from mcarl import evaluate as ev

    runs = list(_RUNS.value or []) + ([_RUN.value] if _RUN.value else [])
    if not runs:
        raise app.UsageError("give --run=DIR or --runs=DIR1,DIR2,...")
    weights = None
    if _WEIGHTS.value:
        w = [float(v) for v in _WEIGHTS.value]
        weights = w[0] if len(w) == 1 else np.asarray(w)

    evaluated = [_table_of(r, len(runs) == 1) for r in runs]
    tables = [t for t, _, _ in evaluated]
    robots = list(dict.fromkeys(row["robot"] for t in tables for row in t))
    # one run: its own eval dir (the one just written or reused)
    out = _OUT.value or (evaluated[0][2] if len(runs) == 1
                         else os.path.join("runs", "eval_compare"))
    os.makedirs(out, exist_ok=True)

    md = ev.table3_markdown(tables, robots)
    sweeps = [(run, sweep) for run, (_, sweep, _) in zip(runs, evaluated)]
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(ev.report_markdown(md, sweeps))
    with open(os.path.join(out, "table.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, ("run",) + ev.TABLE_FIELDS, extrasaction="ignore")
        w.writeheader()
        for run, t in zip(runs, tables):
            for row in t:
                w.writerow(dict(row, run=run))
    print("\nTable 3 (mean forward speed, m/s; " + ev.DEFINITION + ")\n")
    print(md)
    for run, sweep in sweeps:
        if sweep:
            print(f"Sweep of {run} (vx, vy: mean ± std over envs; yaw-rate error; heading "
                  "change: mean ± std)\n")
            print(ev.sweep_markdown(sweep))
            print(ev.response_markdown(sweep))

    d_robots = list(dict.fromkeys(list(analysis.DEFAULT_ROBOTS) + robots))
    d = analysis.robot_distances(d_robots, weights=weights, reference_robots=d_robots)
    dmd = analysis.distance_markdown(d_robots, d)
    with open(os.path.join(out, "distance.md"), "w") as f:
        f.write(dmd)
    analysis.plot_heatmap(d, d_robots, d_robots, os.path.join(out, "distance.png"),
                          title="morphology distance D_weighted", cbar="D_weighted")
    print("Morphology distance (z-scored over the robots, w_k = "
          f"{'1' if weights is None else 'custom'})\n")
    print(dmd)

    pts = analysis.transfer_points(tables, weights=weights)
    with open(os.path.join(out, "transfer.csv"), "w", newline="") as f:
        fields = ("variant", "train_robot", "robot", "distance", "speed_train", "speed", "loss",
                  "ratio")
        w = csv.DictWriter(f, fields)
        w.writeheader()
        for p in pts:
            w.writerow(p)
    analysis.plot_transfer(pts, os.path.join(out, "transfer_loss.png"), metric="loss")
    analysis.plot_transfer(pts, os.path.join(out, "transfer_ratio.png"), metric="ratio")

    trains = list(dict.fromkeys(t[0]["train_robot"] for t in tables if t))
    if len(trains) > 1:
        m = np.full((len(trains), len(robots)), np.nan)
        for t in tables:
            for row in t:
                m[trains.index(row["train_robot"]), robots.index(row["robot"])] = \
                    row["speed_mean"]
        analysis.plot_heatmap(m, trains, robots, os.path.join(out, "transfer_heatmap.png"),
                              title="mean forward speed (m/s): train robot (rows) x test robot",
                              cbar="m/s")
    print(f"wrote {out}")


if __name__ == "__main__":
    app.run(main)
