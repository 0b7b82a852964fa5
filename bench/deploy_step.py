"""Time of one deployed policy step on the CPU: the NumPy controller of a deploy bundle
(mcarl/deploy.py ``step``: observation, history, normaliser, adaptation module, actor, PD target)
against the JAX student path on one env (sim2sim's jitted observation + ``Policy.apply``, the
result copied to NumPy as a robot loop needs it), side by side in one run.

    python bench/deploy_step.py --run=runs/quickstart            # go1, 2000 steps x 3 repeats
    python bench/deploy_step.py --run=runs/quickstart --robot=a1 --steps=5000

The bundle is exported to a temporary directory (nothing is written into the run). Both
paths get the same recorded sensor readings (the bundle's check.npz, cycled); printed per path:
the median over repeats of the median and 99th-percentile step time (ms), and the ratio of
the medians (JAX / NumPy). The policy step is 20 ms: either fits many times over; the
figure says what a robot's computer spends per step.
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robot", default="go1", choices=["go1", "go2", "a1", "mini_cheetah"])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    from mcarl._quiet import quiet_logs

    quiet_logs()
    import mcarl
    from mcarl import deploy, export, sim2sim

    policy = mcarl.load_policy(a.run, seed=a.seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "bundle")
        export.export_policy(policy, a.robot, out)
        b = deploy.load(out)
        with np.load(os.path.join(out, deploy.CHECK)) as c:
            rec = {k: np.asarray(c[k]).reshape((-1,) + c[k].shape[2:])
                   for k in deploy.SENSORS}
    n_rec = len(rec["q"])
    mm = sim2sim.prepare_model(a.robot)
    io = sim2sim._PolicyIO(policy)
    fixed = {k: v[None] for k, v in sim2sim.initial_obs(policy, mm).items()
             if k in ("morph", "ctrl", "robot_id")}
    zero = np.zeros((1, io.state_size), np.float32)
    q0 = mm.q_default.astype(np.float32)

    def numpy_loop():
        s, ts = deploy.reset(b), []
        for t in range(a.steps):
            i = t % n_rec
            t0 = time.perf_counter()
            s, _, _ = deploy.step(b, s, *(rec[k][i] for k in deploy.SENSORS))
            ts.append(time.perf_counter() - t0)
        return ts

    def jax_loop():
        hist = np.zeros((1, io.history_len, io.state_size), np.float32)
        phase, last, ts = np.zeros(1, np.float32), np.zeros((1, 12), np.float32), []
        for t in range(a.steps):
            i = t % n_rec
            t0 = time.perf_counter()
            raw = dict(w_base=rec["gyro"][i][None].astype(np.float32),
                       gravity=rec["gravity"][i][None].astype(np.float32),
                       command=rec["command"][i][None].astype(np.float32),
                       q_rel=rec["q"][i][None].astype(np.float32) - q0,
                       qdot=rec["qd"][i][None].astype(np.float32), last_action=last)
            obs, act = io.fn(policy, raw, hist, t == 0, phase, fixed, zero)
            last = np.clip(np.asarray(act), -io.clip_actions, io.clip_actions)
            hist = obs["history"]
            phase = np.mod(phase + np.float32(io.gait_frequency * io.dt), np.float32(1.0))
            ts.append(time.perf_counter() - t0)
        return ts

    jax_loop()  # compile
    res = {"numpy": [], "jax": []}
    for _ in range(a.repeats):  # alternated
        for name, fn in (("numpy", numpy_loop), ("jax", jax_loop)):
            ts = np.asarray(fn()) * 1e3
            res[name].append((float(np.median(ts)), float(np.percentile(ts, 99))))
    med = {k: statistics.median(m for m, _ in v) for k, v in res.items()}
    print(f"{a.robot}, policy of {a.run} (seed {a.seed}), {a.steps} steps x {a.repeats} "
          f"repeats, history {b.history_len}")
    print("| path | median ms / step | p99 ms / step |")
    print("|---|---|---|")
    for k, v in res.items():
        print(f"| {k} | {med[k]:.3f} | {statistics.median(p for _, p in v):.3f} |")
    print(f"ratio of the medians, JAX / NumPy: {med['jax'] / med['numpy']:.2f}")


if __name__ == "__main__":
    main()
