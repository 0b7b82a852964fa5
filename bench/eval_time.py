"""Wall time of the zero-shot evaluation (``mcarl.evaluate.evaluate``) of a trained run, with the
speed sweep in one call (``speeds_per_call=0``: every speed simulated) against calls of a few
speeds that stop once every robot has failed (the default, 3), side by side in one run.

    python bench/eval_time.py --run=runs/quickstart            # 0 vs 3, 3 repeats each
    python bench/eval_time.py --run=runs/quickstart --per_call 0 3 9 --repeats 1

Each (mode, repeat) runs in its own subprocess, so every repeat pays what a user's
``launch/evaluate.py`` pays: policy load, env build and compile (jax's persistent compile cache
is off here, so a repeat cannot reuse the previous one's program) plus the rollouts. Printed per
mode: the median wall time over the repeats, the median ratio to the first mode, the speeds
simulated and the Table 3 cells. Every env resets from the same key in both modes and the
early stop only drops speeds above every robot's first failing command, so the cells agree up
to float round-off of the different batch sizes, which an unstable gait can amplify. Nothing
is written into the run.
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
res = ev.evaluate(sys.argv[1], speeds_per_call=int(sys.argv[2]), write=False)
wall = time.perf_counter() - t0
print("RESULT " + json.dumps(dict(
    wall_s=wall, speeds=sorted({r["cmd_vx"] for r in res.sweep}),
    cells={r["robot"]: [round(r["speed_mean"], 4), r["at_cmd_vx"]] for r in res.table})))
"""


def run_once(run: str, per_call: int) -> dict:
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false",
               PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, run, str(per_call)], env=env,
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        sys.exit(f"eval_time: speeds_per_call={per_call} failed:\n{out.stderr[-3000:]}")
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT "):])
    res["process_s"] = time.perf_counter() - t0
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="a trained run dir")
    p.add_argument("--per_call", type=int, nargs="+", default=[0, 3],
                   help="speeds_per_call values (0 = all speeds in one call)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    res = {m: [] for m in a.per_call}
    for _ in range(a.repeats):  # interleaved, so drift in machine load hits every mode alike
        for m in a.per_call:
            res[m].append(run_once(a.run, m))
    base = statistics.median(r["process_s"] for r in res[a.per_call[0]])
    cells0 = res[a.per_call[0]][0]["cells"]
    print(f"evaluation of {a.run}, {a.repeats} repeats (median wall s, process incl. imports)")
    robots = list(cells0)
    print("| speeds_per_call | wall (s) | ratio to first | speeds simulated | Table 3 cells equal | "
          + " | ".join(f"{r} cell (m/s @ cmd)" for r in robots) + " |")
    print("|---|---|---|---|---|" + "---|" * len(robots))
    for m in a.per_call:
        wall = statistics.median(r["process_s"] for r in res[m])
        same = all(r["cells"] == cells0 for r in res[m])
        cells = res[m][0]["cells"]
        print(f"| {m} | {wall:.1f} | {wall / base:.2f} | {len(res[m][0]['speeds'])} "
              f"({min(res[m][0]['speeds']):g}-{max(res[m][0]['speeds']):g} m/s) | {same} | "
              + " | ".join(f"{cells[r][0]:.4f} @ {cells[r][1]}" for r in robots) + " |")


if __name__ == "__main__":
    main()
