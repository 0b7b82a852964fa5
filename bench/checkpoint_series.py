"""The robustness grid at every kept checkpoint of a run (a benchmark, not a test).

How a run's grid entries move over its training, e.g. over a fine-tune, where the last
checkpoint is one draw of a moving policy:

    python bench/checkpoint_series.py --run=runs/ft_f05h_s1/p3 --robots=mini_cheetah
    python bench/checkpoint_series.py --run=runs/ft/p3 --robots=go1,mini_cheetah \\
        --cells=nominal,damping_2,hardware --out=runs/bench_ft_checkpoints.md

For each kept checkpoint step (``<run>/checkpoints/<step>``, oldest first) it runs
bench/robustness.py (the same cells, 4 envs, 8 s) into
``<run>/robustness_checkpoints/<robot+robot...>/<step>/`` (one series per set of robots),
skipping a step whose grid there already has the same robots, cells, commands, envs,
seconds, settle and seed (so an interrupted series resumes; other cells or settings replace
it; a grid kept from before a metric existed is reused as it is: the counts read only speeds,
falls and headings), and
writes a markdown table: the step, its env steps (metrics.csv), and per robot the (cell,
speed) entries at 0.5 / 1.0 / 1.5 m/s that meet issue 10's targets (>= 85 % of the command,
<= 5 % falls; model and deployment cells alike, as the ablation table counts them), the
entries with more than 5 % falls, and the largest |heading change| at a zero command over the
cells (deg, 8 s).

A diagnostic of a run's stability, not a way to choose the checkpoint to deploy: the grid's
robots are the transfer targets, and picking the best step by them tunes on the test set.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from typing import Dict, List

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "launch"))
import robustness  # noqa: E402  (bench/robustness.py)
import write_results  # noqa: E402  (launch/write_results.py: the targets, NumPy-free)


def checkpoint_steps(run: str) -> List[int]:
    """The kept checkpoint steps of ``run`` (numeric dirs of <run>/checkpoints), oldest first."""
    from mcarl.run import checkpoint_steps_in

    ck = os.path.join(run, "checkpoints")
    if not os.path.isdir(ck):
        raise SystemExit(f"--run: {run!r} has no checkpoints/ directory")
    steps = checkpoint_steps_in(ck)
    if not steps:
        raise SystemExit(f"--run: {ck!r} holds no checkpoint step")
    return steps


def env_steps_of(run: str) -> Dict[int, float]:
    """iteration -> env steps, from the run's metrics.csv ({} without one)."""
    path = os.path.join(run, "metrics.csv")
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return {int(r["iteration"]): float(r["env_steps"]) for r in csv.DictReader(f)}


def _same_grid(path: str, want: dict) -> bool:
    if not os.path.isfile(path):
        return False
    with open(path) as f:
        g = json.load(f)
    return (list(g["cells"]) == want["cells"] and g["robots"] == want["robots"]
            and [float(v) for v in g["commands"]] == want["commands"]
            and all(g[k] == want[k] for k in ("num_envs", "seconds", "settle_seconds", "seed")))


def grid_counts(grid: dict) -> Dict[str, dict]:
    """Per robot: entries met, entries over the fall target, of how many (the target speeds of
    every cell: write_results.target_entries); the largest |heading change| (deg, any env) at
    a zero command over the cells (None without one)."""
    wr = write_results
    out = {}
    for rb in grid["robots"]:
        entries = [c for _, c in wr.target_entries(dict(grid, robots=[rb]))]
        zero = [h for cell in grid["cells"].values() for c in cell["robots"][rb]["commands"]
                if float(c["command"][0]) == 0.0 for h in c["per_env"]["heading_change_deg"]]
        out[rb] = dict(
            met=sum(wr.meets_target(c["speed_mean"], float(c["command"][0]), c["fall_rate"])
                    for c in entries),
            falls=sum(c["fall_rate"] > wr.MAX_FALL for c in entries), n=len(entries),
            heading=max(map(abs, zero)) if zero else None)
    return out


def series_markdown(command: str, rows: List[tuple], robots: List[str],
                    seconds: float) -> str:
    """``command``: the command line that made it; ``rows``: (step, env steps or None,
    grid_counts) per checkpoint; ``seconds``: the grid's episode length."""
    wr = write_results
    n = rows[0][2][robots[0]]["n"]
    fall = f"{wr.MAX_FALL:.0%}"
    head = ["step", "env steps"] + [f"{rb} met (of {n}) / > {fall} falls / max zero-cmd heading"
                                    for rb in robots]
    speeds = " / ".join(f"{v:g}" for v in wr.TARGET_SPEEDS)
    lines = [f"`{command}`", "",
             f"The robustness grid at each kept checkpoint (met: >= {wr.MIN_SPEED_RATIO:.0%} of "
             f"{speeds} m/s with <= {fall} falls, every cell; the heading change over "
             f"{seconds:g} s at a zero command, any env):",
             "", "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for step, env_steps, counts in rows:
        cells = []
        for rb in robots:
            c = counts[rb]
            h = "-" if c["heading"] is None else f"{c['heading']:.0f} deg"
            cells.append(f"{c['met']} / {c['falls']} / {h}")
        es = "-" if env_steps is None else f"{env_steps:,.0f}"
        lines.append(f"| {step} | {es} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="run dir (one seed; with checkpoints/)")
    ap.add_argument("--robots", default=",".join(robustness.ROBOTS))
    ap.add_argument("--cells", default=None, help="subset of cells (default all)")
    ap.add_argument("--commands", default=",".join(f"{v:g}" for v in robustness.COMMANDS))
    ap.add_argument("--num_envs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--settle_seconds", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial-state draws")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", default=None, help="comma separated checkpoint steps "
                    "(default: every kept one)")
    ap.add_argument("--out", default=None, help="markdown file (default "
                    "<run>/robustness_checkpoints/<robot+robot...>/series.md)")
    args = ap.parse_args(argv)
    all_cells = robustness.cells()
    cells = list(all_cells) if args.cells is None else [c.strip() for c in args.cells.split(",")]
    unknown = [c for c in cells if c not in all_cells]
    if unknown:
        ap.error(f"--cells: unknown {unknown}; available: {list(all_cells)}")
    robots = [r.strip() for r in args.robots.split(",")]
    bad = [r for r in robots if r not in robustness.ROBOTS]
    if bad:
        ap.error(f"--robots: unknown {bad}; available: {list(robustness.ROBOTS)}")
    kept = checkpoint_steps(args.run)
    steps = kept if args.steps is None else [int(s) for s in args.steps.split(",")]
    missing = [s for s in steps if s not in kept]
    if missing:
        ap.error(f"--steps: {missing} not kept in {args.run}/checkpoints (kept: {kept})")
    want = dict(cells=cells, robots=robots, num_envs=args.num_envs, seconds=args.seconds,
                settle_seconds=args.settle_seconds, seed=args.seed,
                commands=[float(v) for v in args.commands.split(",")])
    base = os.path.join(args.run, "robustness_checkpoints", "+".join(robots))
    env_steps = env_steps_of(args.run)
    rows = []
    for step in steps:
        out = os.path.join(base, str(step))
        if not _same_grid(os.path.join(out, "grid.json"), want):
            robustness.main([f"--run={os.path.join(args.run, 'checkpoints', str(step))}",
                             f"--robots={','.join(robots)}", f"--cells={','.join(cells)}",
                             f"--commands={args.commands}", f"--num_envs={args.num_envs}",
                             f"--seconds={args.seconds}", f"--threads={args.threads}",
                             f"--settle_seconds={args.settle_seconds}", f"--seed={args.seed}",
                             f"--out={out}"])
        with open(os.path.join(out, "grid.json")) as f:
            rows.append((step, env_steps.get(step), grid_counts(json.load(f))))
    argv = sys.argv[1:] if argv is None else list(argv)
    md = series_markdown(" ".join(["python bench/checkpoint_series.py"] + argv), rows, robots,
                         args.seconds)
    path = args.out or os.path.join(base, "series.md")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write(md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
