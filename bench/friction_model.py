"""Joint dry friction as MJX friction-loss rows vs as implicit damping, in MuJoCo C (not a test).

``env.frictionloss_model = "damping"`` (envs/config.py) drops MuJoCo's friction-loss constraint
rows and adds mu / max(|qdot|, delta) to each leg dof's damping before every physics step
(MuJoCo's Euler integrator applies damping implicitly). This script measures how far that law
moves the joints from the rows' trajectories, against leaving the friction out, on the same
PD-target sequences: per robot, a sinusoidal PD target around the default pose (random phase
per joint, amplitude ``--amps``, 2 Hz, 3 s) with the robot floating without gravity (legs
only) and standing on the floor; RMS over time and joints of the joint-angle difference to the
rows' run (rad), in float64 MuJoCo C with the project's MJCF and the env's 0.005 s timestep.

    python bench/friction_model.py [--robots go1 go2 a1 mini_cheetah] [--deltas 0.1 0.02]
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import mujoco  # noqa: E402

from mcarl import systems  # noqa: E402
from mcarl.envs import default_config  # noqa: E402


def run(m, q0, mu, law, delta, amp, floating, seconds=3.0, freq=2.0):
    """Joint angles [steps, 12] of a PD-target sine run; law: rows | none | damping (``mu``: the
    12 leg dofs' dry friction, N m)."""
    legs = np.arange(6, 18)
    damp0 = m.dof_damping[legs].copy()
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    gravity = m.opt.gravity.copy()
    if floating:
        d.qpos[2] += 0.5
        m.opt.gravity[:] = 0.0
    phase = np.random.default_rng(0).uniform(0.0, 2.0 * np.pi, 12)
    out = []
    for i in range(int(seconds / m.opt.timestep)):
        t = i * m.opt.timestep
        d.ctrl[:] = q0[7:19] + amp * np.sin(2 * np.pi * freq * t + phase) * (t > 0.2)
        if law == "damping":
            m.dof_damping[legs] = damp0 + mu / np.maximum(np.abs(d.qvel[legs]), delta)
        mujoco.mj_step(m, d)
        out.append(d.qpos[7:19].copy())
    m.dof_damping[legs] = damp0
    m.opt.gravity[:] = gravity
    return np.asarray(out)



def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=["go1", "go2", "a1", "mini_cheetah"])
    ap.add_argument("--deltas", type=float, nargs="+", default=[0.1, 0.02])
    ap.add_argument("--amps", type=float, nargs="+", default=[0.05, 0.3])
    a = ap.parse_args()
    cfg = default_config()
    print(f"mujoco {mujoco.__version__}, dt {cfg.sim_dt} s, collisions {cfg.collisions}; RMS "
          "joint-angle difference to the friction-loss rows' run (rad)\n")
    print("| robot | scene | amplitude (rad) | no friction | "
          + " | ".join(f"damping, delta {dl}" for dl in a.deltas) + " |")
    print("|---|---|---|---|" + "---|" * len(a.deltas))
    for robot in a.robots:
        rows = systems.load_mj_model(robot, collisions=cfg.collisions, frictionloss=True)
        nf = systems.load_mj_model(robot, collisions=cfg.collisions, frictionloss=False)
        for m in (rows, nf):
            m.opt.timestep = cfg.sim_dt
        mu = rows.dof_frictionloss[6:18].copy()
        q0 = rows.key_qpos[0].copy()
        for floating in (True, False):
            for amp in a.amps:
                ref = run(rows, q0, mu, "rows", 0.0, amp, floating)
                rms = lambda x: float(np.sqrt(np.mean((x - ref) ** 2)))  # noqa: E731
                cells = [rms(run(nf, q0, mu, "none", 0.0, amp, floating))]
                cells += [rms(run(nf, q0, mu, "damping", dl, amp, floating)) for dl in a.deltas]
                print(f"| {robot} | {'floating' if floating else 'standing'} | {amp} | "
                      + " | ".join(f"{c:.4f}" for c in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
