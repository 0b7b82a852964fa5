"""Wall time of the zero-shot evaluation (``mcarl.evaluate.evaluate``) of a trained run in each
mode ``backend:speeds_per_call``, side by side in one run: MJX (the training env, one compiled
program) against MuJoCo C (``mcarl.sim2sim``, no physics compile), and within MJX the speed
sweep in one call (``speeds_per_call=0``) against calls of a few speeds that stop once every
robot has failed (the default, 3).

    python bench/eval_time.py --run=runs/quickstart            # mjx:3 vs mujoco:3, 3 repeats
    python bench/eval_time.py --run=runs/quickstart --modes mjx:0 mjx:3 mujoco:3 --repeats 1

Each (mode, repeat) runs in its own subprocess, so every repeat pays what a user's
``launch/evaluate.py`` pays: policy load, env / model build and compile (jax's persistent
compile cache is off here, so a repeat cannot reuse the previous one's program) plus the
rollouts. Printed per mode: the median wall time over the repeats, the median ratio to the
first mode, the speeds simulated, the Table 3 cells and the largest difference of any sweep
speed (robot x command, m/s) and fall rate from the first mode's. Within one backend every env
resets from the same key in every mode and the early stop only drops speeds above every
robot's first failing command, so the cells agree up to float round-off of the different batch
sizes; across backends they differ by the simulators' numerics (float32 MJX vs float64 C) and
initial states. Nothing is written into the run.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from mcarl import evaluate as ev
res = ev.evaluate(sys.argv[1], speeds_per_call=int(sys.argv[2]), backend=sys.argv[3],
                  write=False)
wall = time.perf_counter() - t0
print("RESULT " + json.dumps(dict(
    wall_s=wall, speeds=sorted({r["cmd_vx"] for r in res.sweep}),
    sweep={f"{r['robot']}@{r['cmd_vx']:g}": [r["speed_mean"], r["fall_rate"]] for r in res.sweep},
    cells={r["robot"]: [round(r["speed_mean"], 4), r["at_cmd_vx"]] for r in res.table})))
"""


def parse_mode(m: str):
    backend, _, per = m.partition(":")
    if backend not in ("mjx", "mujoco") or not per.isdigit():
        sys.exit(f"eval_time: --modes: {m!r}; want backend:speeds_per_call with backend mjx | "
                 "mujoco, e.g. mjx:3")
    return backend, int(per)


def run_once(run: str, mode: str) -> dict:
    backend, per_call = parse_mode(mode)
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false",
               PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, run, str(per_call), backend], env=env,
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        sys.exit(f"eval_time: {mode} failed:\n{out.stderr[-3000:]}")
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT "):])
    res["process_s"] = time.perf_counter() - t0
    return res


def max_diff(a: dict, b: dict, k: int) -> float:
    """Largest |a - b| of entry k (0: speed, 1: fall rate) over the sweep rows both have."""
    common = set(a) & set(b)
    return max((abs(a[r][k] - b[r][k]) for r in common), default=float("nan"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="a trained run dir")
    p.add_argument("--modes", nargs="+", default=["mjx:3", "mujoco:3"],
                   help="backend:speeds_per_call (0 = all speeds in one call)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    for m in a.modes:
        parse_mode(m)
    res = {m: [] for m in a.modes}
    for _ in range(a.repeats):  # interleaved, so drift in machine load hits every mode alike
        for m in a.modes:
            res[m].append(run_once(a.run, m))
    first = a.modes[0]
    base = statistics.median(r["process_s"] for r in res[first])
    cells0, sweep0 = res[first][0]["cells"], res[first][0]["sweep"]
    print(f"evaluation of {a.run}, {a.repeats} repeats (median wall s, process incl. imports)")
    robots = list(cells0)
    print("| mode (backend:speeds_per_call) | wall (s) | ratio to first | speeds simulated | "
          f"max sweep speed diff to {first} (m/s) | max fall-rate diff | "
          + " | ".join(f"{r} cell (m/s @ cmd)" for r in robots) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(robots))
    for m in a.modes:
        wall = statistics.median(r["process_s"] for r in res[m])
        r0 = res[m][0]
        cells = r0["cells"]
        print(f"| {m} | {wall:.1f} | {wall / base:.2f} | {len(r0['speeds'])} "
              f"({min(r0['speeds']):g}-{max(r0['speeds']):g} m/s) | "
              f"{max_diff(r0['sweep'], sweep0, 0):.3f} | {max_diff(r0['sweep'], sweep0, 1):.3f} | "
              + " | ".join(f"{cells[r][0]:.2f} @ {cells[r][1]}" for r in robots) + " |")


if __name__ == "__main__":
    main()
