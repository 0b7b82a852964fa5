"""Time of one deployed policy step on the CPU: the NumPy controller of a deploy bundle
(mcarl/deploy.py ``step``: observation, history, normaliser, adaptation module, actor, PD target)
against the JAX student path on one env (sim2sim's jitted observation + ``Policy.apply``, the
result copied to NumPy as a robot loop needs it) and, with onnxruntime installed (the ``onnx``
extra), the bundle's ``policy.onnx`` (mcarl/deploy_onnx.py) in ONNX Runtime on one thread (the
carry -- state, history shift, clock -- in NumPy, as a robot's loop keeps it), side by side in
one run.

    python bench/deploy_step.py --run=runs/quickstart            # go1, 2000 steps x 3 repeats
    python bench/deploy_step.py --run=runs/quickstart --robot=a1 --steps=5000

The bundle is exported to a temporary directory (nothing is written into the run). Both
paths get the same recorded sensor readings (the bundle's check.npz, cycled); printed per path:
the median over repeats of the median and 99th-percentile step time (ms), and the ratio of
the medians (JAX / NumPy, ONNX / NumPy). The policy step is 20 ms: either fits many times over; the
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
        try:
            from mcarl import deploy_onnx
            deploy_onnx.require()
            with_onnx = True
        except ImportError as e:
            print(f"[bench] no ONNX row: {e}")
            with_onnx = False
        man = export.export_policy(policy, a.robot, out, onnx=with_onnx)
        b = deploy.load(out)
        sess = None
        if with_onnx:
            import onnxruntime as ort
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = opts.inter_op_num_threads = 1
            sess = ort.InferenceSession(os.path.join(out, deploy_onnx.ONNX_FILE), opts,
                                        providers=["CPUExecutionProvider"])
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
            last = io.applied(np.clip(np.asarray(act), -io.clip_actions, io.clip_actions), last)
            hist = obs["history"]
            phase = np.mod(phase + np.float32(io.gait_frequency * io.dt), np.float32(1.0))
            ts.append(time.perf_counter() - t0)
        return ts

    clock = b.manifest["observation"].get("clock")
    offsets = np.asarray(clock["offsets"], np.float32) if clock else None
    dphase = np.float32(float(clock["frequency"]) * b.dt) if clock else np.float32(0.0)
    ca = float(b.manifest["control"]["clip_actions"])

    def onnx_loop():
        hist = np.zeros((1, b.history_len, deploy.STATE_SIZE), np.float32)
        last, phase, ts = np.zeros(12, np.float32), np.float32(0.0), []
        for t in range(a.steps):
            i = t % n_rec
            t0 = time.perf_counter()
            st = deploy.state_obs(b, *(rec[k][i] for k in deploy.SENSORS), last)
            if t == 0:
                hist[0] = st
            else:
                hist[0, :-1] = hist[0, 1:]
                hist[0, -1] = st
            feed = dict(state=st[None], history=hist)
            if clock:
                ph = np.mod(phase + offsets, np.float32(1.0))
                feed["clock"] = np.sin(np.float32(2 * np.pi) * ph)[None].astype(np.float32)
            act, _ = sess.run(None, feed)
            last = np.clip(act[0], -ca, ca)
            phase = np.float32(np.mod(phase + dphase, np.float32(1.0)))
            ts.append(time.perf_counter() - t0)
        return ts

    jax_loop()  # compile
    paths = (("numpy", numpy_loop), ("jax", jax_loop)) + ((("onnx", onnx_loop),) if sess else ())
    res = {name: [] for name, _ in paths}
    for _ in range(a.repeats):  # alternated
        for name, fn in paths:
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
    if "onnx" in med:
        print(f"ratio of the medians, ONNX Runtime / NumPy: {med['onnx'] / med['numpy']:.2f} "
              f"(policy.onnx against the JAX policy on the export's check: max |difference| "
              f"{man['onnx']['check']['max_abs_error']:.1e})")


if __name__ == "__main__":
    main()
