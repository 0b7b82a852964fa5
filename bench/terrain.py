"""Uneven ground and ramps: runs' deployed policies on the robustness grid's terrain cells.

A benchmark. The project's policies are blind (no height scan). This runs each
run's deterministic student policy in MuJoCo C (bench/robustness.py's ``run_cells``: the
project's model of each robot, full-body collisions) on the flat floor (cell ``nominal``) and
on the height fields of the ``rough_*`` cells (``sim2sim.rough_terrain``: heights uniform in
+-1 / 2 / 5 cm on a 0.2 m grid, flat within 0.5 m of the start; legged_gym's rough terrain is
+-5 cm) and on the ramps of the ``slope_*`` cells (``sim2sim.slope``: 5 and 10 deg up and
down), and prints per run, cell, robot and command the forward speed and fall rate, and per
run and cell the entries meeting issue 10's targets at its speeds 0.5 / 1.0 / 1.5 m/s
(launch/write_results.py ``meets_target``: >= 85 % of the command, <= 5 % falls):

    python bench/terrain.py --runs=runs/ft_zero25/p3,runs/long_zero/p3
    python bench/terrain.py --runs=runs/quickstart --robots=go1 --out=runs/bench_terrain.md
"""
import argparse
import os
import shlex
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "launch"))

import robustness  # noqa: E402  (bench/robustness.py)
from write_results import TARGET_SPEEDS, meets_target  # noqa: E402  (launch/write_results.py)

from mcarl.systems.specs import ROBOTS  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", required=True, help="run dirs (or step dirs), comma separated")
    ap.add_argument("--robots", default=",".join(ROBOTS))
    ap.add_argument("--commands", default="0.5,1.0,1.5", help="forward speeds vx (m/s)")
    ap.add_argument("--cells", default=None, help="cells, comma separated (default nominal "
                    "and the terrain cells)")
    ap.add_argument("--num_envs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--settle_seconds", type=float, default=2.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the markdown here (its first line "
                    "the command; launch/write_results.py --bench_series)")
    args = ap.parse_args(argv)
    all_cells = robustness.cells()
    names = ([c.strip() for c in args.cells.split(",")] if args.cells else
             ["nominal"] + [n for n, (_, kw) in all_cells.items()
                            if robustness.cell_kind(kw) == robustness.TERRAIN_KIND])
    unknown = [c for c in names if c not in all_cells]
    if unknown:
        ap.error(f"--cells: unknown {unknown}; allowed {list(all_cells)}")
    robots = [r.strip() for r in args.robots.split(",")]
    bad = [r for r in robots if r not in ROBOTS]
    if bad:
        ap.error(f"--robots: unknown {bad}; allowed {list(ROBOTS)}")
    commands = [float(v) for v in args.commands.split(",")]
    import mcarl

    t0 = time.time()
    heads = ["run", "cell"] + [f"{r} {v:g}" for r in robots for v in commands] + ["met"]
    rows = []
    for run in [r.strip() for r in args.runs.split(",")]:
        policy = mcarl.load_policy(run)
        grid, _, _ = robustness.run_cells(policy, names, robots, commands,
                                          num_envs=args.num_envs, seconds=args.seconds,
                                          settle_seconds=args.settle_seconds,
                                          threads=args.threads)
        for name in names:
            row, met, n = [run, name], 0, 0
            for r in robots:
                for c in grid[name]["robots"][r]["commands"]:
                    v, speed, fall = c["command"][0], c["speed_mean"], c["fall_rate"]
                    row.append(f"{speed + 0.0:.2f} / {fall:.0%}")
                    if v in TARGET_SPEEDS:
                        n += 1
                        met += meets_target(speed, v, fall)
            rows.append(row + [f"{met} of {n}"])
    cmd = " ".join(["python", "bench/terrain.py"] + [shlex.quote(a) for a in
                                                     (sys.argv[1:] if argv is None else argv)])
    lines = [f"`{cmd}`", "",
             "Forward speed (m/s) / fall rate per robot and commanded vx, MuJoCo C, the "
             f"deterministic student policy, {args.num_envs} envs per entry (initial joint "
             f"noise), {args.seconds:g} s, speed after {args.settle_seconds:g} s; met = entries "
             "at 0.5 / 1.0 / 1.5 m/s with >= 85 % of the command and <= 5 % falls. "
             + "; ".join(f"{n}: {all_cells[n][0]}" for n in names) + ".", "",
             "| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    md = "\n".join(lines) + "\n"
    print(md)
    print(f"wall time {time.time() - t0:.0f} s")
    if args.out:
        with open(args.out, "w") as f:
            f.write(md)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
