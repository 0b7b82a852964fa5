"""Does the deploy bundle walk as the run it came from? The robustness grid (bench/robustness.py)
of a run's JAX student policy and of its exported bundle (its own NumPy controller.py), on one
robot, side by side in one run.

    python bench/bundle_grid.py --run=runs/quickstart --robot=go2          # all 28 cells
    python bench/bundle_grid.py --run=runs/quickstart --cells=nominal,push_1.0,hardware_deploy

The bundle is exported to a temporary directory and both grids are written there (nothing is
written into the run). Printed: per (cell, command) entry the speed and fall rate of both, the
largest and median |speed difference|, the entries whose fall rate differs, and the wall time
of each grid. The actions of the two paths differ by float32 round-off (~1e-6), which an 8 s
contact-rich rollout can amplify where an env is on the edge of falling: a few such entries are
expected, a systematic difference is a broken bundle.
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--seed", type=int, default=0, help="seed of a num_seeds > 1 run")
    p.add_argument("--robot", default="go2", choices=["go1", "go2", "a1", "mini_cheetah"])
    p.add_argument("--cells", default=None, help="subset of bench/robustness.py's cells")
    p.add_argument("--num_envs", type=int, default=4)
    a = p.parse_args()
    from mcarl._quiet import quiet_logs

    quiet_logs()
    import mcarl
    from mcarl import export

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import robustness

    if a.cells is not None:  # a bad name fails before the export
        unknown = sorted(set(a.cells.split(",")) - set(robustness.cells()))
        if unknown:
            p.error(f"--cells: unknown {unknown}; allowed {list(robustness.cells())}")
    policy = mcarl.load_policy(a.run, seed=a.seed)
    with tempfile.TemporaryDirectory() as tmp:
        bundle = os.path.join(tmp, a.robot)
        export.export_policy(policy, a.robot, bundle, source=dict(run=os.path.abspath(a.run)))
        common = [f"--num_envs={a.num_envs}"] + ([f"--cells={a.cells}"] if a.cells else [])
        wall, grids = {}, {}
        for name, args in (("jax", [f"--run={a.run}", f"--train_seed={a.seed}",
                                    f"--robots={a.robot}"]),
                           ("bundle", [f"--bundle={bundle}"])):
            out = os.path.join(tmp, f"grid_{name}")
            t0 = time.time()
            robustness.main(args + common + [f"--out={out}"])
            wall[name] = time.time() - t0
            with open(os.path.join(out, "grid.json")) as f:
                grids[name] = json.load(f)
    rows, dv, differ = [], [], []
    for cell, c in grids["jax"]["cells"].items():
        cj = c["robots"][a.robot]["commands"]
        cb = grids["bundle"]["cells"][cell]["robots"][a.robot]["commands"]
        for x, y in zip(cj, cb):
            vx = x["command"][0]
            d = abs(x["speed_mean"] - y["speed_mean"])
            dv.append(d)
            if x["fall_rate"] != y["fall_rate"]:
                differ.append(f"{cell}@{vx:g}")
            rows.append(f"| {cell} | {vx:g} | {x['speed_mean']:.3f} / {x['fall_rate']:.0%} | "
                        f"{y['speed_mean']:.3f} / {y['fall_rate']:.0%} | {d:.1e} |")
    print(f"\n{a.robot}, {a.run} (step {policy.step}): JAX student policy vs its deploy bundle "
          f"(NumPy controller), MuJoCo C grid, {a.num_envs} envs per entry\n")
    print("| cell | vx | JAX speed / falls | bundle speed / falls | abs speed diff |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"\n{len(dv)} entries: |speed difference| max {max(dv):.2e} m/s, median "
          f"{statistics.median(dv):.2e}; fall rate differs in {len(differ)}"
          + (f" ({', '.join(differ)})" if differ else "")
          + f"; wall time JAX {wall['jax']:.0f} s, bundle {wall['bundle']:.0f} s")


if __name__ == "__main__":
    main()
